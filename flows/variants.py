"""Variants never overwrite: a build with overrides publishes under a name of its own.

``uavcover build scenarios/default.toml --set fleet.drones=10`` publishes
``out/default-drones-10``, never ``out/default`` (the paper-settings build), and says so;
``--name NAME`` publishes under ``NAME`` instead (``--name default`` replaces the base
build on purpose).  A deployment run with overrides and a sweep's variants follow the same
rule (:func:`resolve_variant`).  Overrides that change nothing (``--set fleet.drones=20``
when the file says 20), or only how the build publishes (``[publish]``), are no variant:
the build publishes under the scenario's name.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.config import ScenarioFile, load_scenario

#: the longest dataset name (pipeline.config.Scenario.name)
MAX_NAME = 64


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flat(v, key + "."))
        else:
            out[key] = v
    return out


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, list | tuple):
        return "+".join(_text(x) for x in v)
    return str(v)


def _short_keys(overrides: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(key, value text) in sorted order, each key by its last part unless two sections share it."""
    flat = {k: v for k, v in _flat(overrides).items() if k != "name"}
    leaves = [k.rsplit(".", 1)[-1] for k in flat]
    out = []
    for k in sorted(flat):
        leaf = k.rsplit(".", 1)[-1]
        out.append((leaf if leaves.count(leaf) == 1 else k, _text(flat[k])))
    return out


def variant_label(overrides: Mapping[str, Any]) -> str:
    """A dataset-name suffix for a variant: ``{"fleet": {"drones": 4}}`` -> ``drones-4``.

    Keys in sorted order, each by its last part unless two sections share it (then
    ``section.key``); longer than 40 characters: cut, with 8 hex digits of the full label's
    hash, so that two variants never share a name.
    """
    label = re.sub(r"[^A-Za-z0-9_.-]+", "_", "-".join(f"{k}-{v}" for k, v in _short_keys(overrides))) or "base"
    if len(label) > 40:
        digest = hashlib.sha256(label.encode()).hexdigest()[:8]
        label = f"{label[:31]}-{digest}"
    return label


def variant_name(base: str, overrides: Mapping[str, Any]) -> str:
    """``<base>-<label>``, cut to a valid dataset name (at most 64 characters)."""
    label = variant_label(overrides)
    name = f"{base}-{label}"
    if len(name) > MAX_NAME:
        digest = hashlib.sha256(name.encode()).hexdigest()[:8]
        name = f"{name[: MAX_NAME - 9]}-{digest}"
    return name


def changed_settings(base: ScenarioFile, variant: ScenarioFile) -> dict[str, Any]:
    """The settings ``variant`` changes against ``base``, nested (``{"fleet": {"drones": 10}}``)."""
    a = _flat(base.scenario.model_dump(mode="json"))
    b = _flat(variant.scenario.model_dump(mode="json"))
    out: dict[str, Any] = {}
    for key in sorted(b):
        if key == "name" or key.startswith("publish.") or a.get(key) == b[key]:
            continue
        node = out
        *sections, leaf = key.split(".")
        for s in sections:
            node = node.setdefault(s, {})
        node[leaf] = b[key]
    return out


@dataclass(frozen=True)
class Variant:
    """The scenario a build runs and why it publishes under its name."""

    sf: ScenarioFile
    base_name: str
    changed: dict[str, Any]
    how: str  # "base", "derived" or "named"

    def note(self) -> str:
        """One line saying where the build publishes and why."""
        root = self.sf.output_root
        name = self.sf.scenario.name
        if self.how == "base":
            return f"publishing {root / name}"
        changes = ", ".join(f"{k}={_text(v)}" for k, v in _flat(self.changed).items()) or "no setting changed"
        if self.how == "named":
            return f"publishing {root / name} (named by --name; overrides: {changes})"
        return (f"variant of {self.base_name!r} ({changes}): publishing {root / name}; "
                f"{root / self.base_name} is left as it is (--name NAME to choose the name)")


def resolve_variant(
    scenario: str | Path,
    *,
    data_dir: str | Path | None = None,
    output_root: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    name: str | None = None,
) -> Variant:
    """Load ``scenario`` with ``overrides`` and choose the dataset name.

    No override that changes a setting: the scenario's own name (or ``name``).  Otherwise
    ``name`` when given, else :func:`variant_name` of the changed settings.  ``overrides``
    may not rename the dataset themselves (``{"name": ...}``): use ``name``.
    """
    ov = dict(overrides or {})
    if "name" in ov:
        from pipeline.errors import ConfigError

        raise ConfigError("the dataset name is not a setting to override; use --name NAME", field="name")
    base = load_scenario(scenario, data_dir=data_dir, output_root=output_root)
    sf = load_scenario(scenario, data_dir=data_dir, output_root=output_root, overrides=ov) if ov else base
    changed = changed_settings(base, sf)
    base_name = base.scenario.name
    if name is not None:
        how = "named" if name != base_name or changed else "base"
        final = name
    elif changed:
        how, final = "derived", variant_name(base_name, changed)
    else:
        how, final = "base", base_name
    if final != sf.scenario.name:
        sf = load_scenario(scenario, data_dir=data_dir, output_root=output_root, overrides={**ov, "name": final})
    return Variant(sf=sf, base_name=base_name, changed=changed, how=how)


def overrides_text(overrides: Mapping[str, Any]) -> str:
    """``drones=20, seed=3`` (keys shortened as in :func:`variant_label`): for flow-run names."""
    return ", ".join(f"{k}={v}" for k, v in _short_keys(overrides))
