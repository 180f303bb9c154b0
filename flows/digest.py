"""The code a stage really runs, read off the source: its function, what that calls, what it imports.

:func:`code_digest` is the code part of a stage's cache key.  It is derived, not listed:

1. from the stage function's definition in its module (``flows.stages``), every
   top-level name of that module it uses (helper functions such as ``traffic_input`` and
   ``run_engine``, result dataclasses, constants), transitively: the source of each such
   definition enters the digest;
2. every project module (``pipeline``, ``flows``, ``schemas``) those definitions import,
   in the function body or through the module's top-level imports they use;
3. every project module those modules import, anywhere in their files (at the top or
   inside a function, as ``tests/test_architecture.py`` counts them), transitively, with
   the ``__init__.py`` of each package on the way: the bytes of each such file enter the
   digest.

So editing ``run_engine`` changes the traffic key (it is called by ``stage_traffic``) and
not the hazard key; editing ``pipeline/coverage/radio.py`` changes the radio key and the
keys downstream of it (through their upstream keys), not the areas key.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import inspect
from collections.abc import Callable, Iterable
from functools import cache, lru_cache
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: the project's packages: only their modules enter a digest (third-party code is
#: covered by the versions in the key)
PACKAGES = ("pipeline", "flows", "schemas")


@cache
def _known_modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for p in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def module_path(name: str) -> Path | None:
    """The source file of project module ``name`` (``None`` for any other module).

    A module that is not under the project root (e.g. a test's temporary module) is
    found through :mod:`importlib` when it has been imported.
    """
    known = _known_modules()
    if name in known:
        return known[name]
    try:
        mod = importlib.import_module(name)
        return Path(inspect.getfile(mod))
    except (ImportError, TypeError, OSError):
        return None


@lru_cache(maxsize=256)
def _parse(path: Path, mtime_ns: int) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _tree(path: Path) -> ast.Module:
    return _parse(path, path.stat().st_mtime_ns)


def _resolve(mod: str, known: Iterable[str]) -> str | None:
    """The most specific project module that ``mod`` names (``a.b.c`` -> ``a.b`` if ``c`` is a name)."""
    names = set(known)
    parts = mod.split(".")
    while parts:
        cand = ".".join(parts)
        if cand in names:
            return cand
        parts.pop()
    return None


def _import_targets(node: ast.Import | ast.ImportFrom, module: str, is_pkg: bool) -> list[str]:
    """Every dotted name an import statement may bind (``from a import b`` -> ``a.b`` and ``a``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = module.split(".") if is_pkg else module.split(".")[:-1]
        pkg = pkg[: len(pkg) - (node.level - 1)]
        base = ".".join([*pkg, base] if base else pkg)
    return [f"{base}.{a.name}" for a in node.names] + [base]


def _imports_in(tree: ast.AST, module: str, is_pkg: bool, known: dict[str, Any]) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            for target in _import_targets(node, module, is_pkg):
                r = _resolve(target, known)
                if r:
                    out.add(r)
                    if isinstance(node, ast.ImportFrom):
                        break  # the most specific name bound, not also its package
    return out


@lru_cache(maxsize=256)
def _file_imports(path: Path, mtime_ns: int, module: str) -> frozenset[str]:
    """The project modules a whole file imports (cached per file version)."""
    known: dict[str, Any] = dict(_known_modules())
    known.setdefault(module, None)
    return frozenset(_imports_in(_parse(path, mtime_ns), module, path.name == "__init__.py", known))


def _packages_of(module: str, known: dict[str, Any]) -> set[str]:
    """The packages whose ``__init__`` runs when ``module`` is imported."""
    parts = module.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]) in known}


def module_closure(modules: Iterable[str]) -> set[str]:
    """``modules`` and every project module they import, transitively (with their packages)."""
    known: dict[str, Any] = dict(_known_modules())
    todo = list(modules)
    for m in todo:
        known.setdefault(m, None)
    seen: set[str] = set()
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        path = module_path(m)
        if path is None:
            continue
        deps = set(_file_imports(path, path.stat().st_mtime_ns, m)) | _packages_of(m, known)
        todo.extend(d for d in deps if d not in seen)
    return seen


def _top_level(tree: ast.Module) -> tuple[dict[str, ast.stmt], dict[str, list[str]]]:
    """A module's top-level definitions by name, and the modules each top-level import binds."""
    defs: dict[str, ast.stmt] = {}
    binds: dict[str, list[str]] = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            defs[node.name] = node
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                for n in ast.walk(t):
                    if isinstance(n, ast.Name):
                        defs[n.id] = node
        elif isinstance(node, ast.Import | ast.ImportFrom):
            for a in node.names:
                local = a.asname or a.name.split(".")[0]
                if isinstance(node, ast.Import):
                    binds.setdefault(local, []).append(a.name)
                else:
                    binds.setdefault(local, []).append(f"{node.module or ''}.{a.name}")
                    binds[local].append(node.module or "")
    return defs, binds


def function_closure(fn: Callable[..., Any]) -> tuple[list[str], set[str]]:
    """The sources of ``fn`` and of every top-level definition of its module it uses
    (transitively), and the project modules those import.

    Returns ``(sources, modules)``: ``sources`` in a stable order (by name).
    """
    module = fn.__module__
    path = module_path(module)
    if path is None:
        raise ValueError(f"no source for module {module!r} of {fn!r}")
    tree = _tree(path)
    lines = path.read_text(encoding="utf-8").splitlines()
    defs, binds = _top_level(tree)
    known: dict[str, Any] = dict(_known_modules())
    known.setdefault(module, None)
    is_pkg = path.name == "__init__.py"
    seen: dict[str, str] = {}
    modules: set[str] = {module} if module not in _known_modules() else set()
    todo = [fn.__name__]
    while todo:
        name = todo.pop()
        if name in seen or name not in defs:
            continue
        node = defs[name]
        seen[name] = "\n".join(lines[node.lineno - 1: node.end_lineno])
        modules |= _imports_in(node, module, is_pkg, known)
        for n in ast.walk(node):
            if isinstance(n, ast.Name):
                if n.id in defs and n.id not in seen:
                    todo.append(n.id)
                for target in binds.get(n.id, ()):
                    r = _resolve(target, known)
                    if r and r != module:
                        modules.add(r)
    modules |= _packages_of(module, known)
    return [seen[k] for k in sorted(seen)], modules


def code_digest(fn: Callable[..., Any]) -> str:
    """sha256 of the code ``fn`` runs: its definitions (see :func:`function_closure`) and
    the bytes of every project module they import, transitively."""
    sources, modules = function_closure(fn)
    h = hashlib.sha256()
    for src in sources:
        h.update(src.encode())
        h.update(b"\0")
    for m in sorted(module_closure(modules)):
        path = module_path(m)
        if path is None or m == fn.__module__:
            continue  # the stage's own module enters by its definitions only
        h.update(m.encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()


def modules_of(fn: Callable[..., Any]) -> list[str]:
    """The project modules whose source enters :func:`code_digest` of ``fn`` (sorted)."""
    _, modules = function_closure(fn)
    return sorted(m for m in module_closure(modules) if m != fn.__module__)
