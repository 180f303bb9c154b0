"""Sweeps: one build per variant (fleet size, battery, H, flood elevation, seeds) fanned out on Dask.

    python -m flows.sweep SCENARIO --set fleet.drones=5,10,15,20 [--set fleet.battery_steps=15,20]
                          [--workers 2 | --dask-address tcp://host:8786] [--out ROOT]

Every ``--set`` is checked before anything starts (a typo is one line and exit status 2,
in about a second: no Prefect, no Dask).  The grid of the values is then built by the
Prefect flow ``sweep`` (:mod:`flows.sweep_flow`) on ``prefect-dask``'s ``DaskTaskRunner``:
one task per variant, each publishing ``<output_root>/<name>-<label>/`` (``default-drones-10``:
a variant never replaces the base build), the stages inside being the same cached stage
tasks as ``build-scenario``, so variants that differ only in the fleet share every stage
up to radio (the first variant runs alone to fill the cache).

Ready for analysis, beside the datasets:

* ``sweep-<name>.parquet`` and ``.csv``: one row per (variant, strategy); one column per
  swept key holding its value (numeric where the values are: ``fleet.drones`` sorts 5
  before 10), then every metric of the variant's published ``metrics`` table by its
  contract name (``min_avg_per_vehicle_mbps``, ``jain_index``, ``mubar_p10_mbps``, ...),
  the stages taken from the cache and the dataset's path;
* ``sweep-<name>.png``: the objective, Jain's index and the μ̄ percentiles (those the
  planner reports) against the swept value, one line per strategy;
* a table artifact and a markdown artifact (the figure's path and the table) in Prefect.

Dask workers are separate processes: without a real server each would start its own
ephemeral Prefect API (measured: 47 s for 8 small tasks instead of 1.5 s), so a sweep on
Dask needs ``PREFECT_API_URL`` pointing at a running server; :func:`main` refuses
otherwise.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from flows.sweep_table import FIGURE_METRICS, check_variants, grid, parse_values
from flows.variants import variant_label, variant_name
from pipeline.errors import UavcoverError

__all__ = ["grid", "parse_values", "check_variants", "variant_label", "variant_name", "run_sweep", "main"]


# --------------------------------------------------------------------------- running
def run_sweep(
    scenario: str | Path,
    variants: list[dict[str, Any]],
    *,
    output_root: str | Path | None = None,
    data_dir: str | Path | None = None,
    dask_address: str | None = None,
    n_workers: int = 2,
) -> pd.DataFrame:
    """Check the variants, then run the ``sweep`` flow on Dask (local cluster, or ``dask_address``)."""
    check_variants(scenario, variants, output_root=output_root, data_dir=data_dir)
    from flows.sweep_flow import dask_task_runner, sweep

    runner = dask_task_runner(address=dask_address, n_workers=n_workers)
    rows = sweep.with_options(task_runner=runner)(
        str(Path(scenario).resolve()), variants,
        output_root=None if output_root is None else str(Path(output_root).resolve()),
        data_dir=None if data_dir is None else str(Path(data_dir).resolve()),
    )
    return pd.DataFrame(rows)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m flows.sweep", description="Build a grid of scenario variants on Dask.")
    p.add_argument("scenario", type=Path, help="scenario TOML file, e.g. scenarios/default.toml")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=V1,V2",
                   help="values to sweep, e.g. --set fleet.drones=2,3,4,5 (several --set: their grid)")
    p.add_argument("--out", type=Path, default=None, help="output root (default: the scenario's output_root)")
    p.add_argument("--data-dir", type=Path, default=None, help="input data folder (default: the scenario's)")
    p.add_argument("--workers", type=int, default=2, help="local Dask worker processes (default 2)")
    p.add_argument("--dask-address", default=os.environ.get("UAVCOVER_DASK_ADDRESS"),
                   help="an existing Dask scheduler, e.g. tcp://127.0.0.1:8786 (default: a local cluster)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        values = parse_values(args.set)
        variants = grid(values) or [{}]
        check_variants(args.scenario, variants, output_root=args.out, data_dir=args.data_dir)
        if not os.environ.get("PREFECT_API_URL"):
            print("flows.sweep: set PREFECT_API_URL to a running Prefect server (Dask workers would each start "
                  "their own ephemeral API otherwise)", file=sys.stderr)
            return 2
        table = run_sweep(args.scenario, variants, output_root=args.out, data_dir=args.data_dir,
                          dask_address=args.dask_address, n_workers=args.workers)
    except UavcoverError as exc:
        print(f"flows.sweep: {exc.kind}: {exc}", file=sys.stderr)
        return 2
    keys = sorted(values)
    cols = [c for c in ["variant", *keys, "strategy", *FIGURE_METRICS, "stages_cached"] if c in table.columns]
    print(table[cols].to_string(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
