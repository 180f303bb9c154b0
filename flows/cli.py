"""``uavcover``: the command line (thin: parse, call, report).

Every user mistake is one line on stderr (``uavcover: <kind>: <file>: <field>: <what>``)
and exit status 2, a mistyped command line included (``uavcover: usage error: ...``);
``--verbose`` adds the traceback and every detail of the build's log.  An unexpected
failure is one ``internal error`` line and exit status 1.
"""

from __future__ import annotations

import argparse
import difflib
import json
import math
import re
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from pipeline.errors import ConfigError, InputError, UavcoverError

EXIT_USER_ERROR = 2
EXIT_INTERNAL = 1

EPILOG = """examples:
  uavcover build scenarios/default.toml                      # the paper's settings -> out/default/
  uavcover build scenarios/default.toml --set fleet.drones=10 --quiet
  uavcover validate out/default
  uavcover report out/default                                # figures + summary.md -> out/default-report/
  uavcover plan out/default --strategy baseline --drones 5 --battery-steps 20 --window-steps 30 --out out/five
"""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose mistakes are one line (``uavcover: usage error: ...``), exit status 2."""

    def error(self, message: str) -> NoReturn:
        message = " ".join(message.split())
        wrong = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if wrong:
            choices = re.findall(r"'([^']*)'", wrong.group(2))
            close = difflib.get_close_matches(wrong.group(1), choices, n=1, cutoff=0.6)
            if close:
                message += f"; did you mean {close[0]!r}?"
        print(f"uavcover: usage error: {message} (see '{self.prog} --help')", file=sys.stderr)
        sys.exit(EXIT_USER_ERROR)


#: contract 2's strategies and objectives (tests keep them equal to pipeline.planning's)
STRATEGY_CHOICES = ("exact", "relaxed", "baseline", "optimized", "stay")
OBJECTIVE_CHOICES = ("leximin", "paper", "alpha-fair")


def _non_negative(text: str) -> float:
    """``--alpha``: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value == value and value >= 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number >= 0, e.g. 1")
    return value


def _positive_seconds(text: str) -> float:
    """``--time-limit``: a positive, finite number of seconds."""
    return _positive(text, "a positive number of seconds, e.g. 600")


def _workers(text: str) -> int | str:
    """``--workers``: ``auto`` or an integer from 1 to 64."""
    from pipeline.config import WORKERS_CAP, valid_workers

    value: int | str = int(text) if text.strip().isdigit() else text.strip()
    if not valid_workers(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not 'auto' or an integer from 1 to {WORKERS_CAP}, e.g. 1")
    return value


def _positive_minutes(text: str) -> float:
    return _positive(text, "a positive number of minutes, e.g. 10")


def _positive(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what} (got {text!r})") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected {what} (got {text!r})")
    return v


def _scale(text: str) -> float:
    v = _positive(text, "a scale in (0, 4], e.g. 0.5")
    if v > 4:
        raise argparse.ArgumentTypeError(f"expected a scale in (0, 4], e.g. 0.5 (got {text!r})")
    return v


def _whole(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum} (got {text!r})") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum} (got {text!r})")
        return v

    return parse


def _version() -> str:
    from pipeline import __version__
    from schemas import CONTRACT_VERSION

    return f"uavcover {__version__} (dataset contract {CONTRACT_VERSION})"


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="uavcover",
        description="Build UAV-coverage scenario datasets for a disaster area and plan the UAVs' flights.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=_version(), help="print the version and exit")
    verbose = _Parser(add_help=False)
    verbose.add_argument("--verbose", "-v", action="store_true", default=argparse.SUPPRESS,
                         help="show tracebacks and every detail of the log, e.g. uavcover -v build x.toml")
    p.add_argument("--verbose", "-v", action="store_true", default=False,
                   help="show tracebacks and every detail of the log, e.g. uavcover -v build x.toml")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    def command(name: str, help_: str, example: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help_, description=f"{help_}.", parents=[verbose],
                              epilog=f"example:\n  {example}", formatter_class=argparse.RawDescriptionHelpFormatter)

    g = command("generate", "write the embedded synthetic city's input files",
                "uavcover generate --out data/synthetic --seed 0 --scale 0.5")
    g.add_argument("--out", type=Path, default=Path("data/synthetic"),
                   help="folder to write into, e.g. --out data/synthetic (the default)")
    g.add_argument("--seed", type=_whole(0), default=0, help="random seed of the city, e.g. --seed 3 (default 0)")
    g.add_argument("--scale", type=_scale, default=1.0,
                   help="shrink (<1) or grow (>1, up to 4) the city, e.g. --scale 0.25 (default 1)")

    b = command("build", "run the stages and publish ROOT/<scenario name>/",
                "uavcover build scenarios/default.toml --set fleet.drones=10 --out /tmp/out")
    b.add_argument("scenario", type=Path, help="scenario TOML file, e.g. scenarios/default.toml")
    b.add_argument("--out", type=Path, default=None,
                   help="output root, e.g. --out /tmp/out (default: the scenario's output_root)")
    b.add_argument("--data-dir", type=Path, default=None,
                   help="existing input data folder, e.g. --data-dir data/synthetic (default: the scenario's "
                        "data_dir); write a synthetic city with 'uavcover generate --out DIR' first")
    b.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one setting (TOML value syntax), repeatable, e.g. --set fleet.drones=10 "
                        "--set planning.strategies='[\"baseline\"]'")
    b.add_argument("--quiet", "-q", action="store_true",
                   help="print warnings and errors only (no stage lines, no live display), e.g. --quiet")
    b.add_argument("--name", default=None,
                   help="dataset name to publish under, e.g. --name ten-uavs (default: the scenario's; with "
                        "--set overrides a derived name such as default-drones-10, so that a variant never "
                        "replaces the base build)")
    b.add_argument("--no-prefect", action="store_true", help=argparse.SUPPRESS)

    v = command("validate", "check a published build against the contract and its hashes",
                "uavcover validate out/default")
    v.add_argument("dataset", type=Path, help="a published build folder, e.g. out/default")

    pl = command("plan", "re-plan a published build with other fleet settings and publish the result",
                 "uavcover plan out/default --strategy relaxed --strategy baseline --drones 10 "
                 "--battery-steps 20 --window-steps 30 --out out/ten")
    pl.add_argument("instance", type=Path,
                    help="a published build (its zones, zone_links, throughput, vehicles), e.g. out/default")
    pl.add_argument("--strategy", action="append", choices=list(STRATEGY_CHOICES), required=True,
                    help="strategy to run, repeatable, e.g. --strategy optimized --strategy stay")
    pl.add_argument("--objective", choices=list(OBJECTIVE_CHOICES), default="leximin",
                    help="what the allocation maximises: leximin (default: the sorted mu-bar vector), "
                         "paper (eq. 10 alone) or alpha-fair (with --alpha), e.g. --objective paper")
    pl.add_argument("--alpha", type=_non_negative, default=1.0,
                    help="alpha of --objective alpha-fair, >= 0 (1: sum of log mu-bar; default 1), e.g. --alpha 2")
    pl.add_argument("--drones", type=int, required=True, help="number of UAVs D, e.g. --drones 20")
    pl.add_argument("--battery-steps", type=int, required=True,
                    help="battery B in steps of flight, e.g. --battery-steps 20")
    pl.add_argument("--window-steps", type=int, required=True,
                    help="window H of the average per-vehicle throughput, in steps, e.g. --window-steps 30")
    pl.add_argument("--time-limit", type=_positive_seconds, default=600.0,
                    help="seconds per strategy, e.g. --time-limit 120 (default 600)")
    pl.add_argument("--workers", type=_workers, default="auto",
                    help="LPs the optimized planner solves side by side (threads): auto (default: 2 on a "
                         "machine with 2 cores or more) or a number, e.g. --workers 1 beside other jobs")
    pl.add_argument("--out", type=Path, required=True,
                    help="output build folder (new, or a previous build to replace), e.g. --out out/ten")

    m = command("matsim-counts", "vehicles per link per step from MATSim events",
                "uavcover matsim-counts network.xml.gz events.xml.gz --step-minutes 10 --out counts.parquet")
    m.add_argument("network", type=Path, help="MATSim network file, e.g. output_network.xml.gz")
    m.add_argument("events", type=Path, help="MATSim events file, e.g. output_events.xml.gz")
    m.add_argument("--step-minutes", type=_positive_minutes, default=10.0,
                   help="step length in minutes, e.g. --step-minutes 10 (the default)")
    m.add_argument("--out", type=Path, required=True, help="counts table to write, e.g. --out counts.parquet")

    r = command("report", "render the figures and a Markdown summary beside a build", "uavcover report out/default")
    r.add_argument("dataset", type=Path, help="a published build folder, e.g. out/default")
    r.add_argument("--out", type=Path, default=None,
                   help="folder for the figures, e.g. --out /tmp/rep (default: <dataset parent>/<name>-report)")
    return p


def _parse_set(items: Sequence[str]) -> dict[str, Any]:
    import tomllib

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. --set fleet.drones=10",
                              field="--set")
        key, value = item.split("=", 1)
        try:
            parsed = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value
        except RecursionError:
            raise ConfigError(f"--set {key}: value nested too deeply", field="--set") from None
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

    if args.data_dir is not None and not args.data_dir.is_dir():
        raise InputError("data folder not found (--data-dir); for a synthetic city write it first with "
                         f"'uavcover generate --out {args.data_dir}'", path=args.data_dir, field="--data-dir")
    result = run_build(
        args.scenario,
        output_root=args.out,
        data_dir=args.data_dir,
        overrides=_parse_set(args.set),
        name=args.name,
        live=not args.quiet and sys.stderr.isatty(),
        quiet=args.quiet,
        use_prefect=not args.no_prefect,
        verbose=args.verbose,
    )
    print(f"published {result['path']}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from pipeline.dataset.read import validate_build

    summary = validate_build(args.dataset)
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
        objective=args.objective,
        alpha=args.alpha,
        workers=args.workers,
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
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error (already one line on stderr)
        return exc.code if isinstance(exc.code, int) else EXIT_USER_ERROR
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
