"""Serve the ``build-scenario`` deployments: ``build-scenario/default`` and ``build-scenario/san-francisco``.

Against a running Prefect server (``PREFECT_API_URL``)::

    python -m flows.deploy serve                 # serves both deployments until stopped
    prefect deployment run 'build-scenario/default' --watch

Each deployment's parameters carry the scenario file and the output root, so a run
publishes ``<output_root>/<scenario name>/``; stage results are cached under
``PREFECT_RESULTS_LOCAL_STORAGE_PATH`` (set here, before Prefect is imported, to
``<output_root>/.prefect-results`` unless given; the runner's flow-run subprocesses
inherit it).  ``PREFECT_RUNNER_POLL_FREQUENCY`` defaults to 1 s (a run starts in ~8 s
instead of ~15 s).  Stop with SIGINT (Ctrl-C) or SIGTERM to the process group.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIOS = {
    "default": PROJECT_ROOT / "scenarios" / "default.toml",
    "san-francisco": PROJECT_ROOT / "scenarios" / "san-francisco.toml",
}


def deployment_parameters(scenario: str | Path, output_root: str | Path | None) -> dict[str, object]:
    """The parameters a deployment run passes to ``build-scenario`` (absolute paths)."""
    params: dict[str, object] = {"scenario": str(Path(scenario).resolve()), "quiet": True}
    if output_root is not None:
        params["output_root"] = str(Path(output_root).resolve())
    return params


def build_deployments(
    scenarios: dict[str, str | Path], *, output_root: str | Path | None = None
) -> list[object]:
    """One ``RunnerDeployment`` of ``build-scenario`` per (deployment name, scenario file)."""
    from flows.prefect_flows import build_scenario

    return [
        build_scenario.to_deployment(
            name=name,
            parameters=deployment_parameters(path, output_root),
            description=f"Build scenario {Path(path).name} and publish the dataset",
            tags=["uavcover"],
        )
        for name, path in scenarios.items()
    ]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m flows.deploy", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("serve", help="serve the build-scenario deployments (blocks)")
    s.add_argument("--default-scenario", type=Path, default=DEFAULT_SCENARIOS["default"])
    s.add_argument("--sf-scenario", type=Path, default=DEFAULT_SCENARIOS["san-francisco"])
    s.add_argument("--output-root", type=Path, default=None,
                   help="output root for both deployments (default: each scenario's output_root)")
    s.add_argument("--results-dir", type=Path, default=None,
                   help="where stage results are cached (default <output-root>/.prefect-results)")
    s.add_argument("--limit", type=int, default=2, help="concurrent flow runs")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from pipeline.config import load_scenario

    scenarios = {"default": args.default_scenario, "san-francisco": args.sf_scenario}
    missing = {k: str(v) for k, v in scenarios.items() if not Path(v).is_file()}
    if missing:
        print(f"flows.deploy: scenario file(s) not found: {missing}", file=sys.stderr)
        return 2
    root = args.output_root or load_scenario(args.default_scenario).output_root
    results = args.results_dir or Path(root) / ".prefect-results"
    os.environ.setdefault("PREFECT_RESULTS_LOCAL_STORAGE_PATH", str(Path(results).resolve()))
    os.environ.setdefault("PREFECT_RUNNER_POLL_FREQUENCY", "1")
    if not os.environ.get("PREFECT_API_URL"):
        print("flows.deploy: PREFECT_API_URL is not set: start a server (prefect server start) "
              "and export PREFECT_API_URL=http://127.0.0.1:4200/api", file=sys.stderr)
        return 2
    from prefect import serve

    serve(*build_deployments(scenarios, output_root=args.output_root), limit=args.limit)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
