"""Stage 1 of ``optimized``'s path master round by round, with and without phase 1.

Prints, per round: the master's LP (eq. 10), the best bound U(α, w) so far, the columns,
the servable pairs no column covers (:func:`pipeline.planning.phase1.uncovered_pairs`),
the master's seconds.  ``--no-phase1`` builds the master with the greedy first columns
only (main before branch ``phase1``)::

    python benchmarks/bench_phase1.py --case late-decay:0 --seconds 200
    python benchmarks/bench_phase1.py --case waves:0 --seconds 150 --no-phase1

Instances: ``waves:<seed>`` / ``waves60:<seed>`` (:func:`~pipeline.planning.random_instance.evacuation_waves`)
or any ``bench_planner.load_case`` name with ``--instance``.  HiGHS 1 thread, the
share pool of ``plan_optimized`` ("auto").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))


def load(case: str, instance_dir: str):
    from pipeline.planning.random_instance import evacuation_waves

    if case.startswith("waves"):
        kind, seed = case.split(":")
        return evacuation_waves(seed=int(seed), first_step=60 if kind == "waves60" else 0)
    from bench_planner import load_case

    return load_case(case, instance_dir=instance_dir, size="full")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", default="late-decay:0")
    p.add_argument("--instance", default="")
    p.add_argument("--seconds", type=float, default=200.0)
    p.add_argument("--no-phase1", action="store_true")
    args = p.parse_args()

    from pipeline.planning import optimized, phase1, relaxation
    from pipeline.planning.network import build_network
    from pipeline.planning.start import start_sites

    inst = load(args.case, args.instance)
    cut, _ = relaxation.cut_horizon(inst)
    net = build_network(cut, start_zone=start_sites(inst), horizon_steps=inst.steps)
    if args.no_phase1:
        def no_cover(master, paths, *, max_paths=0):  # main: the greedy first columns only
            return []

        relaxation.covering_paths = no_cover
    t = time.perf_counter()
    mst, initial = relaxation.build_master(cut, net, "path", share_pool="auto")
    assert isinstance(mst, relaxation.PathMaster)
    mst.h.setOptionValue("threads", 1)
    srv = cut.servable()
    not_coverable = int((srv & ~phase1.coverable_pairs(cut, net)).sum())
    print(f"{args.case}: servable pairs {int(srv.sum())}, not coverable {not_coverable}, "
          f"uncovered by the greedy {int(phase1.uncovered_pairs(cut, net, [a for _, a in initial]).sum())}; "
          f"first columns {mst.n_columns} (build {time.perf_counter() - t:.1f} s)", flush=True)
    st = optimized._State(t0=time.perf_counter(), budget=args.seconds)
    fleet = optimized._fleet_columns

    def columns(m, d):  # one line per priced round (after its history row)
        h = st.history[-1]
        print(f"  t={time.perf_counter() - st.t0:6.1f} s  LP {h['objective']:.5g}  bound {h['bound']:.5g}  "
              f"columns {h['columns']}  uncovered {int(phase1.uncovered_pairs(cut, net, list(m.path_arcs)).sum())}  "
              f"master {h['master_seconds']:.1f} s", flush=True)
        return fleet(m, d)

    optimized._fleet_columns = columns
    mst.use_solver("auto")
    r, bound, conv = optimized._column_generation(mst, st, stage=1, deadline=st.t0 + args.seconds, rc_tol=1e-9,
                                                  best_bound=float("inf"))
    print(f"end: LP {None if r is None else r.objective}, bound {bound}, converged {conv}, "
          f"{time.perf_counter() - st.t0:.1f} s", flush=True)


if __name__ == "__main__":
    main()
