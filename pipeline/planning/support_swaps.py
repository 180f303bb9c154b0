"""The integer phase's LP-guided moves (issue 19): move one UAV onto a path the LP wants
more of.

An integer plan rounded from the path master's LP (:mod:`pipeline.planning.primal`: the
dive's largest remainder) puts λ_p-count UAVs where the LP put fractions: on a path p
with count_p > λ_p the LP wanted fewer UAVs, on a path q of the same site with
λ_q > count_q more.  A **support swap** (p → q) moves one UAV of site r from p to q; its
weight is min(count_p − λ_p, λ_q − count_q), the share of the LP's flow that says so.
The swaps are tried heaviest first, each scored by
:class:`~pipeline.planning.local_search.PlanScorer` (one allocation LP, eq. (10)) and kept
when it is better (:func:`~pipeline.planning.local_search.try_move`: fewer zeros, a
higher eq. (10); first improvement); after a kept swap the weights are those of the new
counts.  A tie in eq. (10) is no improvement here: the build's next criterion is not
computed (measured on the default city, session 14: a tie's two leximin prefixes took
85.6 s, 14 swaps' LPs, to keep a swap whose prefix mean differed by 8e-9 relative); the
local search after the swaps still breaks ties by it.  Every swap keeps the plan feasible
(eqs. 1-5): q is a column of the master, a feasible flight from the same site.

Measured on the default city (session 13, 600 s, one thread): from the dive's plan at
0.3157, twelve swaps scored one by one from that plan gave six improvements (best
0.3259, +3.2 %), where the local search's dual-weight re-routes
(:func:`~pipeline.planning.local_search.local_search`) kept 0 of 17 moves on the same
instance and 1 of 3 in another run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.planning.local_search import PlanScorer, Score, try_moves

#: a path's excess or deficit (λ − count) below this is the LP's tolerance, no swap
SWAP_MIN_WEIGHT = 1e-3


@dataclass
class SwapReport:
    tried: int = 0
    accepted: int = 0
    history: list[dict[str, Any]] = field(default_factory=list)

    def as_dict(self) -> dict[str, int]:
        return {"tried": self.tried, "accepted": self.accepted}


def column_of_uavs(path_arcs: list[np.ndarray], arcs: np.ndarray) -> np.ndarray:
    """int (D,): the master column UAV d flies (-1: a flight that is no column)."""
    index = {np.ascontiguousarray(a, dtype=np.int64).tobytes(): j for j, a in enumerate(path_arcs)}
    return np.asarray([index.get(np.ascontiguousarray(row, dtype=np.int64).tobytes(), -1) for row in arcs],
                      dtype=np.int64)


def ranked_swaps(lam: np.ndarray, path_site: np.ndarray, column: np.ndarray) -> list[tuple[float, int, int]]:
    """The support swaps (weight, p, q) of a plan whose UAV d flies column ``column[d]``
    (-1: no column, never moved), heaviest first (ties: lower p, then lower q): p flown by a UAV
    with count_p − λ_p ≥ :data:`SWAP_MIN_WEIGHT`, q of the same site with λ_q − count_q ≥ it."""
    n = len(lam)
    flown = column[column >= 0]
    count = np.bincount(flown, minlength=n)[:n].astype(float)
    excess = lam - count  # > 0: the LP wants more UAVs on the path
    out: list[tuple[float, int, int]] = []
    for p in np.unique(flown):
        if p >= n or -excess[p] < SWAP_MIN_WEIGHT:
            continue
        site = int(path_site[p])
        qs = np.flatnonzero((path_site[:n] == site) & (excess >= SWAP_MIN_WEIGHT))
        out.extend((float(min(-excess[p], excess[q])), int(p), int(q)) for q in qs if q != p)
    out.sort(key=lambda m: (-m[0], m[1], m[2]))
    return out


def _swap_row(d: int, p: int, q: int, weight: float, sc: Score, ok: bool) -> dict[str, Any]:
    """A support swap in the history (``ceiling``: judged by its ceiling, no LP)."""
    return {"stage": "support-swap", "uav": d, "from": p, "to": q, "weight": weight, "zeros": sc.zeros, "t": sc.t,
            "accepted": ok, "seconds": sc.seconds, "ceiling": sc.ceiling}


def support_swap_search(scorer: PlanScorer, arcs: np.ndarray, *, lam: np.ndarray, path_arcs: list[np.ndarray],
                        path_site: np.ndarray, deadline: float, start: Score
                        ) -> tuple[np.ndarray, Score, SwapReport]:
    """First-improvement support swaps (module docstring) from ``arcs`` (scored ``start``)
    until none is left untried or the next LP would pass ``deadline``.  ``lam``: the LP's
    λ per master column (``path_arcs``, from site ``path_site``).  The swaps are scored
    ``scorer.workers`` at a time (:func:`~pipeline.planning.local_search.try_moves`), each
    from the same plan; of a batch the best improving one is kept.  The result is never
    worse than ``start``."""
    best_arcs, best = np.array(arcs, copy=True), start
    rep = SwapReport()
    lam = np.asarray(lam, dtype=float)
    path_site = np.asarray(path_site, dtype=np.int64)
    tried: set[tuple[int, int, bytes]] = set()
    while True:
        column = column_of_uavs(path_arcs, best_arcs)
        key = np.sort(column).tobytes()  # the counts per column: the same plan up to UAV order
        moves = [m for m in ranked_swaps(lam, path_site, column) if (m[1], m[2], key) not in tried]
        kept = False
        i = 0
        while i < len(moves):
            if time.perf_counter() + max(best.seconds, 0.1) > deadline:
                return best_arcs, best, rep
            # scored side by side, all from the same plan
            batch: list[tuple[float, int, int]] = []
            trials: list[np.ndarray] = []
            uavs: list[int] = []
            while i < len(moves) and len(batch) < scorer.workers:
                weight, p, q = moves[i]
                i += 1
                tried.add((p, q, key))
                d = int(np.flatnonzero(column == p)[0])
                trial = best_arcs.copy()
                trial[d] = path_arcs[q]
                cheap = scorer.screen(trial, best)
                if cheap is not None:  # cannot beat best (zeros, ceiling): no LP, the slot goes to the next swap
                    rep.tried += 1
                    rep.history.append(_swap_row(d, p, q, weight, cheap, False))
                    continue
                batch.append((weight, p, q))
                trials.append(trial)
                uavs.append(d)
            if not trials:
                continue
            out, pick = try_moves(scorer, best, trials, deadline, secondary=False, screened=True)
            rep.tried += len(batch)
            for (weight, p, q), d, (sc, ok) in zip(batch, uavs, out, strict=True):
                rep.history.append(_swap_row(d, p, q, weight, sc, ok))
            if pick is not None:
                best_arcs, best, kept = trials[pick], out[pick][0], True
                rep.accepted += 1
                break  # the weights are those of the new counts
        if not kept:
            return best_arcs, best, rep


__all__ = ["SwapReport", "column_of_uavs", "ranked_swaps", "support_swap_search"]
