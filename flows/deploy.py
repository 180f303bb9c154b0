"""Serve the ``build-scenario`` deployments: ``build-scenario/default`` and ``build-scenario/san-francisco``.

Against a running Prefect server (``PREFECT_API_URL``)::

    python -m flows.deploy serve                 # serves both deployments until stopped
    prefect deployment run 'build-scenario/default' --watch

Each deployment's parameters carry the scenario file and the output root, so a run
publishes ``<output_root>/<scenario name>/`` (a run with overrides publishes a variant
``<name>-<label>`` unless its ``name`` parameter says otherwise).  The stage cache is the
flow's: ``<output_root>/.stage-cache`` of the scenario a run loads, or ``--cache-dir``
(carried as the ``cache_dir`` parameter), never the runner's environment; a served run, a
worker run (``prefect.yaml``) and ``uavcover build`` share it.
``PREFECT_RUNNER_POLL_FREQUENCY`` defaults to 1 s (a run starts in ~8 s instead of
~15 s).  Stop the runner with SIGINT (Ctrl-C) or SIGTERM to its process group.

The same deployments for a work pool: ``prefect.yaml`` at the project root
(``prefect deploy --all``; ``prefect worker start --pool uavcover``).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

PROJECT_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIOS = {
    "default": PROJECT_ROOT / "scenarios" / "default.toml",
    "san-francisco": PROJECT_ROOT / "scenarios" / "san-francisco.toml",
}


def deployment_parameters(
    scenario: str | Path, output_root: str | Path | None, cache_dir: str | Path | None = None
) -> dict[str, object]:
    """The parameters a deployment run passes to ``build-scenario`` (absolute paths)."""
    params: dict[str, object] = {"scenario": str(Path(scenario).resolve()), "quiet": True}
    if output_root is not None:
        params["output_root"] = str(Path(output_root).resolve())
    if cache_dir is not None:
        params["cache_dir"] = str(Path(cache_dir).resolve())
    return params


def build_deployments(
    scenarios: dict[str, str | Path], *, output_root: str | Path | None = None, cache_dir: str | Path | None = None
) -> list[Any]:
    """One ``RunnerDeployment`` of ``build-scenario`` per (deployment name, scenario file)."""
    from flows.prefect_flows import build_scenario

    return [
        build_scenario.to_deployment(
            name=name,
            parameters=deployment_parameters(path, output_root, cache_dir),
            description=f"Build scenario {Path(path).name} and publish the dataset",
            tags=["uavcover"],
        )
        for name, path in scenarios.items()
    ]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m flows.deploy", description=(__doc__ or "").split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="serve the build-scenario deployments (blocks; Ctrl-C stops)")
    s.add_argument("--default-scenario", type=Path, default=DEFAULT_SCENARIOS["default"],
                   help="scenario of build-scenario/default (default scenarios/default.toml)")
    s.add_argument("--sf-scenario", type=Path, default=DEFAULT_SCENARIOS["san-francisco"],
                   help="scenario of build-scenario/san-francisco (default scenarios/san-francisco.toml)")
    s.add_argument("--output-root", type=Path, default=None,
                   help="output root for both deployments, e.g. out (default: each scenario's output_root)")
    s.add_argument("--cache-dir", type=Path, default=None,
                   help="stage cache folder, e.g. out/.stage-cache (default: <output root>/.stage-cache)")
    s.add_argument("--limit", type=int, default=2, help="concurrent flow runs (default 2)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    scenarios: dict[str, str | Path] = {"default": args.default_scenario, "san-francisco": args.sf_scenario}
    missing = {k: str(v) for k, v in scenarios.items() if not Path(v).is_file()}
    if missing:
        print(f"flows.deploy: scenario file(s) not found: {missing}", file=sys.stderr)
        return 2
    os.environ.setdefault("PREFECT_RUNNER_POLL_FREQUENCY", "1")
    if not os.environ.get("PREFECT_API_URL"):
        print("flows.deploy: PREFECT_API_URL is not set: start a server (prefect server start) "
              "and export PREFECT_API_URL=http://127.0.0.1:4200/api", file=sys.stderr)
        return 2
    from prefect import serve

    serve(*build_deployments(scenarios, output_root=args.output_root, cache_dir=args.cache_dir), limit=args.limit)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
