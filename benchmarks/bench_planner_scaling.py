"""Planner scaling: solve time and peak memory against steps (30, 60, 150) and areas
(100, 250, 500), default ``plan_relaxed``, one child process per point.

    python benchmarks/bench_planner_scaling.py                     # decay:0 and the default city
    python benchmarks/bench_planner_scaling.py --cases decay:1 --steps 30,60,150 --areas 100,250,500

Steps: the first K steps of the instance (H = min(30, K)); areas: the A busiest areas
(most vehicle-steps).  Prints figures only.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_planner import DEFAULT_CITY, HEADER, fmt, spawn  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--instance", default=DEFAULT_CITY)
    ap.add_argument("--cases", default="decay:0,city")
    ap.add_argument("--steps", default="30,60,150")
    ap.add_argument("--areas", default="100,250,500")
    ap.add_argument("--method", default="relaxed")
    ap.add_argument("--time-limit", type=float, default=600)
    args = ap.parse_args()
    args.size = "full"
    print(HEADER, flush=True)
    for case in args.cases.split(","):
        if case == "city" and not os.path.isdir(args.instance):
            print(f"{case:10s} skipped: {args.instance} not found")
            continue
        for k in args.steps.split(","):
            print(fmt(spawn(case, args.method, args, ["--steps", k])), flush=True)
        for a in args.areas.split(","):
            if a == "500":
                continue  # the 150-step row above is the 500-area point
            print(fmt(spawn(case, args.method, args, ["--areas", a])), flush=True)


if __name__ == "__main__":
    main()
