"""Spread pair duals for the in-run bound: the path master with more shares open (issue 19).

The certified bound U*(w) = min_α U(α, w) (:func:`~pipeline.planning.coverage_dual.alpha_for_weights`)
is valid for ANY w ≥ 0, but it is only near the LP optimum at a w near the full LP's
optimal pair duals.  With the share pool (:mod:`pipeline.planning.share_pool`) the
stage-1 master passes HiGHS only the shares it has priced so far, so its max-min rows
(eq. 10: μ̄(a,k) ≥ t, duals w(a,k)) are bound by the few pairs whose good shares are still
closed: w_M sits on 1-3 pairs, moves from round to round, and U* there is 2-4× the LP
value.  The same path columns with every share open (or the q best covered zones of every pair)
give an LP whose bottleneck is the paths, not the pool: its interior-point duals (no
crossover: near the centre of the optimal face [1]) are spread over many pairs.

:func:`spread_weights` solves that LP once, then closes the shares it opened again (the
rest of the column generation and the integer phase see the pool as it was).

References
----------
[1] Rousseau, Gendreau, Feillet, "Interior point stabilization for column generation",
    Oper. Res. Lett. 35 (2007).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from pipeline.planning.coverage_dual import effective_support
from pipeline.planning.phase1 import covered_kz
from pipeline.planning.relaxation import PathMaster
from pipeline.planning.share_pool import open_covered

#: :func:`spread_weights` opens, per pair (a,k), the shares of this many best zones among
#: those the master's paths cover at k; None: every share.  Measured on the default city
#: (a 600 s run's 347 columns, docs/benchmarks.md "A spread w (session 7, branch
#: ``bound3``)"): every share 165 s (load 3), U* 0.3632; 8 zones 102 s (load 6), U* ≤ 0.386;
#: 3 zones 34 s, U* ≤ 0.680 (the pooled master's own w: ≤ 0.681); in a 600 s run (load
#: 5-6) every share did not solve in 122 s
SPREAD_ZONES: int | None = 8


@dataclass
class SpreadDuals:
    """One :func:`spread_weights` solve: the pair duals ``w`` (A, K) (None when the LP
    did not solve in time), the LP's value, its status, the shares it had open, seconds,
    and the effective support of w (:func:`~pipeline.planning.coverage_dual.effective_support`)."""

    w: np.ndarray | None
    lp_value: float
    status: str
    open_shares: int
    seconds: float
    support: float


def covered_cells(master: PathMaster) -> np.ndarray:
    """(K, Z) bool: the (k,z) some path column of the master covers (:func:`~pipeline.planning.phase1.covered_kz`)."""
    return covered_kz(master.net, list(master.path_arcs), master.instance.steps, master.instance.n_zones)


def spread_weights(master: PathMaster, time_limit_s: float, *, zones: int | None = SPREAD_ZONES) -> SpreadDuals:
    """The pair duals w of the path master (stage 1's objective, eq. 10) with, per (a,k),
    the shares of the ``zones`` best zones its paths cover open (None: every share), by HiGHS' interior point
    without crossover within ``time_limit_s`` (module docstring).  The shares opened here
    are closed again afterwards and the master's solver setting is restored; without a
    pool the master is solved as it is.  Any w ≥ 0 gives a valid U(α, w): this only
    chooses where to evaluate it."""
    t0 = time.perf_counter()
    pool = master.pool
    was_open = None if pool is None else pool.open.copy()
    solver = master.solver
    try:
        if pool is not None:
            if zones is None:
                pool.add(np.arange(pool.n_shares))
            else:
                open_covered(pool, master.model, covered_cells(master) & master.useful, int(zones))
        n_open = len(master.model.s_a) if pool is None else pool.n_open
        master.use_solver("ipm")
        r = master.solve(time_limit_s, cold=True)
    finally:
        if pool is not None and was_open is not None:
            _close(master, was_open)
        master.use_solver(solver)
    ok = r.optimal and r.row_dual is not None
    w = master.duals(r.row_dual).w if ok and r.row_dual is not None else None
    return SpreadDuals(w=w, lp_value=float(r.objective) if ok else float("nan"), status=r.status,
                       open_shares=int(n_open), seconds=time.perf_counter() - t0,
                       support=effective_support(w) if w is not None else 0.0)


def _close(master: PathMaster, was_open: np.ndarray) -> None:
    """Close again the pool's shares that were closed before (upper bound 0)."""
    pool = master.pool
    assert pool is not None
    j = np.flatnonzero(pool.open & ~was_open)
    if len(j):
        master.h.changeColsBounds(len(j), (pool.col0 + j).astype(np.int32), np.zeros(len(j)), np.zeros(len(j)))
        pool.open[j] = False


__all__ = ["SPREAD_ZONES", "SpreadDuals", "covered_cells", "spread_weights"]
