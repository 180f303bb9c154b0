"""The whole problem's MILP from the integer phase's plan, where it is small (issue 19).

On small instances the LP relaxation is far from the integer optimum: on seeded wave
instances of 20 areas, 9 zones, 12 steps, 3 UAVs (B = 4, H = 4) the exact MILP proves
optima 11-23 % below the LP (docs/benchmarks.md "The integrality gap, measured"), so no
bound of the column generation (Lagrangian or LP: both at most the LP's value) can
certify such a plan within 5 %.  Only branch and bound over the integer flights closes
that gap.  Where the flow MILP of :mod:`pipeline.planning.flow_model` is small enough
(:data:`MAX_COLUMNS`), ``optimized`` therefore hands it the time its local search leaves:

* the MIP start is the best plan found (its arc flows; HiGHS completes the shares by an
  LP), so the MILP's incumbent is never below it;
* its dual bound (HiGHS' best bound at the end) is valid for the whole problem (eqs.
  1-10 over every flight, not over generated columns), so the planner's bound is the
  smaller of it and the column generation's.

The flow formulation aggregates the identical UAVs of a site (no symmetry), and any
integral flow decomposes into the D flights (:func:`~pipeline.planning.network.decompose_flow`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.planning import highs
from pipeline.planning.flow_model import _window_form, build_model
from pipeline.planning.instance import COVER, Instance
from pipeline.planning.network import FlightNetwork, decompose_flow, plan_arcs

#: the flow MILP is tried only up to this many columns (arcs + u + shares + window sums):
#: measured on this machine (docs/benchmarks.md "The integrality gap, measured"), 20 areas,
#: 9 zones, 12 steps: 1.5-2k columns, optimal in 3-23 s; 40 areas, 12 zones, 24 steps:
#: 8-9k columns, no proof in 60 s but better incumbents than its start on 3 of 5; 120 areas,
#: 25 zones, 48 steps: 64-66k columns, no root LP in 12 s; the paper's size (``waves:1``:
#: 1.3M columns) is far beyond it
MAX_COLUMNS = 60_000
#: the MILP's relative gap target (HiGHS' mip_rel_gap)
MIP_GAP = 1e-6


def model_columns(inst: Instance, net: FlightNetwork) -> int:
    """The flow MILP's column count (:func:`~pipeline.planning.flow_model.build_model`) for
    ``inst`` on ``net``, without building it: the arcs, u(k,z) per coverable cell,
    s(a,k,z) per (a,k) with N > 0 of a servable area and z coverable at k with T(a,z) > 0,
    the window's μ(a,k) (one per such (a,k)) or running sums S(a,k) (one per step of such
    an area), and t."""
    cov = net.coverable()  # (K, Z)
    area_ok = np.asarray(inst.servable().any(axis=1), dtype=bool)
    has = (inst.N > 0) & area_ok[:, None]  # (A, K)
    shares = int(((has.astype(np.int64) @ cov.astype(np.int64)) * (inst.T_mbps > 0)).sum())
    window = int(has.sum()) if _window_form("auto", inst.window_steps) == "direct" else int(area_ok.sum()) * inst.steps
    return int(net.n_arcs + cov.sum() + shares + window + 1)


def fits(inst: Instance, net: FlightNetwork, max_columns: int | None = None) -> bool:
    """Whether the flow MILP has at most ``max_columns`` columns (default :data:`MAX_COLUMNS`)."""
    return model_columns(inst, net) <= (MAX_COLUMNS if max_columns is None else max_columns)


@dataclass
class FullMilp:
    """One run: ``arcs`` (int (D, K)) the MILP's incumbent (None: it found none),
    ``objective`` its eq. (10), ``dual_bound`` HiGHS' bound on eq. (10) over every plan
    (nan: none), ``status``, ``seconds``, ``size`` (rows, cols, cover arcs), ``started`` whether
    HiGHS took the MIP start."""

    arcs: np.ndarray | None
    objective: float
    dual_bound: float
    status: str
    seconds: float
    size: dict[str, Any] = field(default_factory=dict)
    started: bool = False

    def as_dict(self) -> dict[str, Any]:
        return {"objective": self.objective, "dual_bound": self.dual_bound, "status": self.status,
                "seconds": self.seconds, "started": self.started, **self.size}


def solve_full_milp(inst: Instance, net: FlightNetwork, start_arcs: np.ndarray | None, *, time_limit_s: float,
                    threads: int | None = None, verbose: bool = False) -> FullMilp:
    """The flow MILP (eqs. 1-10, integral arc flows) of ``inst`` on ``net`` for at most
    ``time_limit_s`` seconds, from the flights ``start_arcs`` (int (D, K) arcs of ``net``)."""
    t0 = time.perf_counter()
    model = build_model(inst, network=net, integral=True)
    lp = highs.highs_lp(model.c, model.A, model.row_lo, model.row_hi, model.col_lo, model.col_hi,
                        integrality=model.integrality, maximize=True)
    h = highs.new_highs(verbose)
    highs._set_options(h, verbose=verbose, presolve=True, mip_gap=MIP_GAP, threads=threads)
    h.passModel(lp)
    highs.set_time_limit(h, max(1.0, time_limit_s - (time.perf_counter() - t0)))
    started = False
    if start_arcs is not None:
        lo, hi = model.cols["arc"]
        flow = np.bincount(np.asarray(start_arcs).ravel(), minlength=hi - lo).astype(np.float64)
        idx = np.arange(lo, hi, dtype=np.int32)
        started = h.setSolution(len(idx), idx, flow) == highs.highspy.HighsStatus.kOk
    r = highs.run(h, is_mip=True, size=(int(lp.num_row_), int(lp.num_col_), len(lp.a_matrix_.value_)))
    arcs = None
    if r.x is not None:
        plan = decompose_flow(net, model.block(r.x, "arc"), inst.drones)
        arcs = plan_arcs(net, plan)
    return FullMilp(
        arcs=arcs, objective=float(r.objective), dual_bound=float(r.dual_bound), status=r.status,
        seconds=time.perf_counter() - t0, started=started,
        size={"rows": int(lp.num_row_), "cols": int(lp.num_col_), "cover_arcs": int((net.arc_kind == COVER).sum())},
    )
