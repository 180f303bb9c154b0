"""``uavcover``: the command line (thin: parse, call, report).

Every user mistake is one line on stderr (``uavcover: <kind>: <file>: <field>: <what>``)
and exit status 2; ``--verbose`` adds the traceback.  An unexpected failure exits 1.
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from pipeline.errors import UavcoverError

EXIT_USER_ERROR = 2
EXIT_INTERNAL = 1


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="uavcover",
        description="Build UAV-coverage scenario datasets for a disaster area and plan the UAVs' flights.",
    )
    p.add_argument("--verbose", "-v", action="store_true", help="show tracebacks and debug logs")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    g = sub.add_parser("generate", help="write the embedded synthetic city's input files")
    g.add_argument("--out", type=Path, default=Path("data/synthetic"), help="folder (default data/synthetic)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--scale", type=float, default=1.0, help="shrink (<1) or grow the city")

    b = sub.add_parser("build", help="run the stages and publish ROOT/<scenario name>/")
    b.add_argument("scenario", type=Path, help="scenario TOML file")
    b.add_argument("--out", type=Path, default=None, help="output root (default: the scenario's output_root)")
    b.add_argument("--data-dir", type=Path, default=None, help="input data folder (default: the scenario's data_dir)")
    b.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one setting, e.g. --set fleet.drones=10 (TOML value syntax)",
    )
    b.add_argument("--quiet", action="store_true", help="plain log lines, no live display")
    b.add_argument("--no-prefect", action="store_true", help=argparse.SUPPRESS)

    v = sub.add_parser("validate", help="check a published build against the contract and its hashes")
    v.add_argument("dataset", type=Path)

    pl = sub.add_parser("plan", help="plan an instance (zones, zone_links, throughput, vehicles)")
    pl.add_argument("instance", type=Path, help="dataset folder holding the four instance tables")
    pl.add_argument("--strategy", action="append", choices=["exact", "relaxed", "baseline", "optimized"], required=True)
    pl.add_argument("--drones", type=int, required=True)
    pl.add_argument("--battery-steps", type=int, required=True)
    pl.add_argument("--window-steps", type=int, required=True)
    pl.add_argument("--time-limit", type=float, default=600.0, help="seconds per strategy")
    pl.add_argument("--out", type=Path, required=True, help="output dataset folder")

    m = sub.add_parser("matsim-counts", help="vehicles per link per step from MATSim events")
    m.add_argument("network", type=Path)
    m.add_argument("events", type=Path)
    m.add_argument("--step-minutes", type=float, default=10.0)
    m.add_argument("--out", type=Path, required=True)

    r = sub.add_parser("report", help="render the figures and a Markdown summary beside a build")
    r.add_argument("dataset", type=Path)
    r.add_argument("--out", type=Path, default=None, help="folder (default: <dataset parent>/<name>-report)")
    return p


def _parse_set(items: Sequence[str]) -> dict:
    import tomllib

    from pipeline.errors import ConfigError

    out: dict = {}
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE", field="--set")
        key, value = item.split("=", 1)
        try:
            parsed = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = parsed
    return out


def _cmd_generate(args: argparse.Namespace) -> int:
    from pipeline.ingest.synthetic import generate_city

    files = generate_city(args.out, seed=args.seed, scale=args.scale)
    print(json.dumps(files.summary(), indent=2, default=str))
    return 0


def _cmd_build(args: argparse.Namespace) -> int:
    from flows.run import run_build

    result = run_build(
        args.scenario,
        output_root=args.out,
        data_dir=args.data_dir,
        overrides=_parse_set(args.set),
        quiet=args.quiet or not sys.stderr.isatty(),
        use_prefect=not args.no_prefect,
        verbose=args.verbose,
    )
    print(f"published {result['path']}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from pipeline.dataset.publish import validate_dataset

    summary = validate_dataset(args.dataset)
    rows = ", ".join(f"{k} {v}" for k, v in summary["tables"].items())
    print(f"valid: {args.dataset} (contract {summary['contract_version']}; rows: {rows})")
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from flows.plan import plan_instance_dir

    out = plan_instance_dir(
        args.instance,
        strategies=args.strategy,
        drones=args.drones,
        battery_steps=args.battery_steps,
        window_steps=args.window_steps,
        time_limit_s=args.time_limit,
        out=args.out,
    )
    print(f"wrote {out}")
    return 0


def _cmd_matsim_counts(args: argparse.Namespace) -> int:
    from pipeline.traffic.matsim import matsim_counts

    summary = matsim_counts(args.network, args.events, step_minutes=args.step_minutes, out_path=args.out)
    print(json.dumps(summary, indent=2, default=str))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from pipeline.report import render_report

    out = render_report(args.dataset, args.out)
    print(f"wrote {out}")
    return 0


COMMANDS = {
    "generate": _cmd_generate,
    "build": _cmd_build,
    "validate": _cmd_validate,
    "plan": _cmd_plan,
    "matsim-counts": _cmd_matsim_counts,
    "report": _cmd_report,
}


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except UavcoverError as exc:
        if args.verbose:
            traceback.print_exc()
        print(f"uavcover: {exc.kind}: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("uavcover: interrupted; nothing was published", file=sys.stderr)
        return 130
    except MemoryError:
        print("uavcover: out of memory; nothing was published", file=sys.stderr)
        return EXIT_INTERNAL
    except OSError as exc:
        if args.verbose:
            traceback.print_exc()
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"uavcover: error: {where}{exc.strerror or exc}; nothing was published", file=sys.stderr)
        return EXIT_USER_ERROR
    except Exception as exc:  # noqa: BLE001 - last resort: one line, not a traceback
        if args.verbose:
            traceback.print_exc()
        msg = " ".join(str(exc).split()) or exc.__class__.__name__
        print(
            f"uavcover: internal error: {exc.__class__.__name__}: {msg} (run with --verbose for the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
