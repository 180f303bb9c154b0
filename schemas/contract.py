"""The contract's text, its version, and what a manifest must hold.

``schemas/CONTRACT.md`` is the plain statement of the contract this package implements,
shipped with the code (and copied into every published build) so that a plain clone, a
wheel and a dataset each carry the definitions of share, μ and μ̄.  Its sha256 is pinned
here: editing the text without revisiting the code (and :data:`CONTRACT_VERSION`) fails
``tests/test_contract_file.py``, and so does a copy that drifts from the project's shared
``CONTRACT.md``.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from schemas.errors import SchemaError
from schemas.tables import CONTRACT_VERSION, OLDEST_READABLE_VERSION

#: the contract's text, shipped with the code
CONTRACT_FILE = Path(__file__).with_name("CONTRACT.md")
#: sha256 of the CONTRACT.md this code implements
CONTRACT_SHA256 = "1cf4901f559ee51db6215245bff746b600fa3873a6994b1eb397c3dc902598de"

_V1_PARAMETERS = (
    "steps", "step_minutes", "drones", "battery_steps", "window_steps", "zone_link_max_m",
    "uav_altitude_m", "ue_height_m", "frequency_ghz", "tx_power_dbm", "noise_dbm", "resource_blocks",
)
#: ``manifest.json: parameters`` keys each contract major version requires ("Contract 2
#: additions": the objective, its alpha, each UAV's start site, the radio model)
REQUIRED_PARAMETERS: dict[int, tuple[str, ...]] = {
    1: _V1_PARAMETERS,
    2: (*_V1_PARAMETERS, "objective", "alpha", "start_sites", "radio_model"),
}
#: the objectives of contract 2 (``parameters.objective``)
OBJECTIVES = ("leximin", "paper", "alpha-fair")


def contract_text() -> bytes:
    """The bytes of ``schemas/CONTRACT.md``."""
    return CONTRACT_FILE.read_bytes()


def contract_sha256() -> str:
    """sha256 of the shipped ``CONTRACT.md`` (equals :data:`CONTRACT_SHA256` when in step)."""
    return hashlib.sha256(contract_text()).hexdigest()


def contract_major(version: object) -> int:
    """The major number of a contract version string (``"1.0.0"`` -> 1, ``"2"`` -> 2)."""
    if isinstance(version, bool) or not isinstance(version, str | int):
        raise SchemaError(f"contract_version must be a version string such as {CONTRACT_VERSION!r}, "
                          f"got {version!r}", field="contract_version")
    head = str(version).split(".", 1)[0]
    if not head.isdigit():
        raise SchemaError(f"contract_version {version!r} is not a version such as {CONTRACT_VERSION!r}",
                          field="contract_version")
    return int(head)


def _numbers(version: object) -> tuple[int, ...]:
    """``"1.1.0"`` -> (1, 1, 0); a part that is not a number counts as 0."""
    return tuple(int(p) if p.isdigit() else 0 for p in str(version).split("."))


def validate_manifest(manifest: object) -> None:
    """Check the parts of ``manifest.json`` every reader relies on; SchemaError naming the key.

    ``contract_version`` of this code's major version; ``tables`` an object keyed by table
    name, each entry holding the table's content ``sha256`` (and ``file_sha256``);
    ``parameters`` an object with the keys the contract requires (:data:`REQUIRED_PARAMETERS`);
    ``files``, when present, an object of file name -> sha256.
    """
    if not isinstance(manifest, Mapping):
        raise SchemaError(f"manifest.json must be a JSON object, got {type(manifest).__name__}")
    for key in ("contract_version", "tables", "parameters"):
        if key not in manifest:
            raise SchemaError(f"manifest.json lacks {key!r}", field=key)
    major = contract_major(manifest["contract_version"])
    ours = contract_major(CONTRACT_VERSION)
    if major != ours:
        raise SchemaError(f"built for contract {manifest['contract_version']}; this code reads contract "
                          f"{CONTRACT_VERSION} (major {ours})", field="contract_version")
    if _numbers(manifest["contract_version"]) < _numbers(OLDEST_READABLE_VERSION):
        raise SchemaError(f"built for contract {manifest['contract_version']}, before {OLDEST_READABLE_VERSION} "
                          "(the oldest this code reads): rebuild it", field="contract_version")
    _check_tables_entry(manifest["tables"])
    params = manifest["parameters"]
    if not isinstance(params, Mapping):
        raise SchemaError(f"expected an object of parameters, got {type(params).__name__}", field="parameters")
    missing = [k for k in REQUIRED_PARAMETERS.get(major, _V1_PARAMETERS) if k not in params]
    if missing:
        raise SchemaError(f"parameters {missing} missing (contract {major} requires them)", field="parameters")
    if major >= 2:
        _check_v2_parameters(params)
    files = manifest.get("files", {})
    if not isinstance(files, Mapping) or not all(isinstance(v, str) for v in files.values()):
        raise SchemaError("expected an object of file name -> sha256", field="files")


def _check_tables_entry(tables: Any) -> None:
    if not isinstance(tables, Mapping):
        raise SchemaError(f"expected an object keyed by table name, got a JSON {_json_kind(tables)}",
                          field="tables")
    for name, meta in tables.items():
        if not isinstance(meta, Mapping) or not isinstance(meta.get("sha256"), str):
            raise SchemaError("expected an object holding the table's content 'sha256'", field=f"tables.{name}")


def _check_v2_parameters(params: Mapping[str, Any]) -> None:
    """Contract 2's ``parameters``: objective in :data:`OBJECTIVES`, alpha a number, start sites a list."""
    if params["objective"] not in OBJECTIVES:
        raise SchemaError(f"{params['objective']!r} is not one of {list(OBJECTIVES)}", field="parameters.objective")
    alpha = params["alpha"]
    if isinstance(alpha, bool) or not isinstance(alpha, int | float) or alpha != alpha or alpha < 0:
        raise SchemaError(f"expected a number >= 0, got {alpha!r}", field="parameters.alpha")
    sites = params["start_sites"]
    if not isinstance(sites, list) or not all(isinstance(z, int) and not isinstance(z, bool) for z in sites):
        raise SchemaError("expected a list of zone ids, one per UAV", field="parameters.start_sites")
    if len(sites) != params["drones"]:
        raise SchemaError(f"{len(sites)} start sites for {params['drones']} UAVs", field="parameters.start_sites")
    if not isinstance(params["radio_model"], str):
        raise SchemaError("expected the radio model's name", field="parameters.radio_model")


def _json_kind(v: Any) -> str:
    return {list: "array", str: "string", int: "number", float: "number", bool: "boolean",
            type(None): "null"}.get(type(v), type(v).__name__)
