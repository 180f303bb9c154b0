"""A sweep's grid of variants, checked before anything runs, and its table and figure.

Pure helpers of :mod:`flows.sweep` (the command) and :mod:`flows.sweep_flow` (the Prefect
flow): no Prefect here, so that ``--set`` is checked in about a second.
"""

from __future__ import annotations

import itertools
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from flows.variants import variant_name
from pipeline.config import ScenarioFile, load_scenario
from pipeline.errors import ConfigError

#: the metrics drawn against the swept value (when the planner reports them), by contract name
FIGURE_METRICS = ("min_avg_per_vehicle_mbps", "jain_index")
MUBAR_PREFIX = "mubar_p"


# --------------------------------------------------------------------------- the grid
def parse_values(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["fleet.drones=2,3"]`` -> ``{"fleet.drones": [2, 3]}`` (TOML values; text when not TOML)."""
    out: dict[str, list[Any]] = {}
    for item in items:
        key, _, vals = item.partition("=")
        key = key.strip()
        if "." not in key or not vals.strip():
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=V1,V2,...", field="--set")
        values = []
        for v in vals.split(","):
            try:
                values.append(tomllib.loads(f"v = {v.strip()}")["v"])
            except tomllib.TOMLDecodeError:
                values.append(v.strip())
        if key in out:
            raise ConfigError(f"--set {key} given twice; give its values once: {key}=V1,V2,...", field="--set")
        out[key] = values
    return out


def grid(values: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """The cartesian product of ``{"fleet.drones": [2, 4], ...}`` as nested override dicts (sorted keys)."""
    keys = sorted(values)
    out = []
    for combo in itertools.product(*(values[k] for k in keys)):
        ov: dict[str, Any] = {}
        for key, v in zip(keys, combo, strict=True):
            node = ov
            *sections, leaf = key.split(".")
            for s in sections:
                node = node.setdefault(s, {})
            node[leaf] = v
        out.append(ov)
    return out


def check_variants(
    scenario: str | Path, variants: Sequence[Mapping[str, Any]], *, output_root: str | Path | None = None,
    data_dir: str | Path | None = None,
) -> list[ScenarioFile]:
    """Load every variant as its build will (ConfigError in one line on the first bad one)."""
    base = load_scenario(scenario, data_dir=data_dir, output_root=output_root)
    out = []
    for ov in variants:
        name = variant_name(base.scenario.name, ov)
        out.append(load_scenario(scenario, data_dir=data_dir, output_root=output_root,
                                 overrides={**ov, "name": name}))
    names = [sf.scenario.name for sf in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"variants share dataset names {dup}", field="--set")
    return out


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# --------------------------------------------------------------------------- the table
def variant_rows(label: str, overrides: Mapping[str, Any], dataset: str | Path, cached: int = 0) -> list[dict]:
    """One row per strategy of a published variant: the swept values, then every metric by name."""
    from pipeline.dataset.publish import read_table

    flat = _flat(overrides)
    metrics = read_table(dataset, "metrics")
    rows = []
    for strategy, m in metrics.groupby("strategy", sort=True):
        row: dict[str, Any] = {"variant": label, **flat, "strategy": str(strategy)}
        row.update({str(k): float(v) for k, v in zip(m["metric"], m["value"])})
        row.update(stages_cached=int(cached), path=str(dataset))
        rows.append(row)
    return rows


def sweep_table(rows: Sequence[Mapping[str, Any]], keys: Sequence[str]) -> pd.DataFrame:
    """The sweep's rows as a table: swept keys first (numeric where every value is), sorted by them."""
    table = pd.DataFrame(list(rows))
    if table.empty:
        return table
    for k in keys:
        num = pd.to_numeric(table[k], errors="coerce")
        if num.notna().all() and not table[k].map(lambda v: isinstance(v, bool)).any():
            table[k] = num
    front = ["variant", *keys, "strategy"]
    back = ["stages_cached", "path"]
    metrics = [c for c in table.columns if c not in front and c not in back]
    table = table[front + metrics + back]
    return table.sort_values([*keys, "strategy"], kind="stable").reset_index(drop=True)


def figure_metrics(table: pd.DataFrame) -> list[str]:
    """The metrics the figure draws: the objective and Jain, then every μ̄ percentile present."""
    mubar = sorted(c for c in table.columns if c.startswith(MUBAR_PREFIX) and c.endswith("_mbps"))
    return [m for m in FIGURE_METRICS if m in table.columns] + mubar


def sweep_figure(table: pd.DataFrame, keys: Sequence[str], path: str | Path) -> Path | None:
    """PNG of each figure metric against the swept value (the key with the most values), one line per
    strategy (and per combination of the other swept keys); ``None`` if nothing numeric was swept."""
    numeric = [k for k in keys if pd.api.types.is_numeric_dtype(table[k])]
    if table.empty or not numeric:
        return None
    x = max(numeric, key=lambda k: table[k].nunique())
    others = [k for k in keys if k != x]
    metrics = figure_metrics(table)
    if not metrics:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.6), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        for group, part in table.groupby(["strategy", *others], sort=True):
            g = group if isinstance(group, tuple) else (group,)
            label = g[0] + "".join(f", {k}={v}" for k, v in zip(others, g[1:]))
            part = part.sort_values(x)
            ax.plot(part[x], part[metric], marker="o", label=label)
        ax.set_xlabel(x)
        ax.set_ylabel(metric)
        ax.set_title(metric.replace("_mbps", " (Mbit/s)").replace("_", " "), fontsize=10)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def write_outputs(table: pd.DataFrame, keys: Sequence[str], root: Path, name: str) -> dict[str, Path]:
    """``sweep-<name>.parquet``, ``.csv`` and ``.png`` under ``root``; return their paths."""
    root.mkdir(parents=True, exist_ok=True)
    out = {"parquet": root / f"sweep-{name}.parquet", "csv": root / f"sweep-{name}.csv"}
    table.to_parquet(out["parquet"], index=False)
    table.to_csv(out["csv"], index=False)
    png = sweep_figure(table, keys, root / f"sweep-{name}.png")
    if png is not None:
        out["png"] = png
    return out
