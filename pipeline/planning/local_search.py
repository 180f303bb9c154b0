"""The integer phase's last steps (issue 19): score fixed flights, repair cover, re-plan
one UAV against the others.

Every function here works on per-UAV arc sequences ``arcs`` (int (D, K)) of a flight
network (:mod:`pipeline.planning.network`): any such array is a feasible plan
(eqs. 1-5), so every move keeps the plan feasible by construction.

* **Score** (:class:`PlanScorer`): flights are compared by (1) the number of servable
  pairs no covered zone can serve within their window (structural zeros: μ̄(a,k) = 0
  whatever the shares, so eq. (10) = 0), fewer first; (2) eq. (10), the max-min μ̄ of
  the allocation LP on the flights (eqs. 6-10, :func:`~pipeline.planning.allocation_lp.build_allocation_lp`);
  (3) on a tie, the build's next criterion: ``"leximin"``: the first
  :data:`LEX_LEVELS` leximin levels of each plan (warm progressive filling,
  :func:`~pipeline.planning.leximin.leximin_shares_warm`), compared in the leximin order
  over the ranks both certify (a tie is broken only where the leximin vector is higher);
  ``"worst-share"``: the mean μ̄ of the worst 10 % of the servable pairs with t kept at
  its value (Ogryczak's LP, a proxy of the next levels in one LP); ``"throughput"``
  (``paper``): Σ T(a,z)·s(a,k,z).
* **Covering repair** (:func:`repair_cover`): while some pair is a structural zero,
  re-route one UAV at a time (the others fixed) on the longest path whose cover arcs are
  worth the zero pairs (given the others) they would serve; a move is kept when the
  number of structural zeros falls.  No LP: the count is a few array products.
* **Local search** (:func:`local_search`): re-route UAV d, the others fixed, by one
  longest-path pass over the weights m_w(k,z) = max_a T(a,z)·Wsum_w(a,k)/N(a,k)
  (:func:`~pipeline.planning.lagrangian.capacity_value`: what one unit of spectrum at
  (k,z) is worth at the current allocation's pair duals w of the eq. (9)-(10) rows),
  zero where another UAV already covers (k,z) (u ≤ 1: a second UAV adds no spectrum);
  the move is kept when the score improves.  UAVs are tried in index order, the weights
  in a fixed schedule (the duals, then the worst 10 % and 30 % of pairs by μ̄, then the
  duals again with a guard: the re-route keeps the cells it alone covers whose spectrum
  some area needs, :func:`critical_cells`, a first-order test on the plan's shares: the
  pairs the duals do not see are those a plain move starves), so the search is
  deterministic; it ends at its deadline or after a pass of every weighting without a change.
  When one LP takes long (the default city: ~16 s per evaluation on this machine),
  every UAV's re-route is priced in the weights first and the moves are evaluated best
  gain first (``ranked``).
* **No LP for a move that cannot win** (:meth:`PlanScorer.screen`): more structural
  zeros than the plan to beat, or none and a dual ceiling (:meth:`PlanScorer.ceiling`:
  Σ over the covered (k,z) of m_w at the beaten plan's duals, an upper bound on eq. (10)
  by weak duality) below its eq. (10).  Such moves are judged without an LP, and the
  batches of :meth:`PlanScorer.score_batch` are filled with moves that need one.
* **Restarts** (:func:`restart_search`): from a local optimum of one-UAV moves, kick the
  best plan (half its UAVs re-routed on random values, its unserved pairs covered again)
  and search again; the better plan is kept (an iterated local search).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from pipeline.planning import highs
from pipeline.planning.allocation import SIMPLEX_MAX_SHARES
from pipeline.planning.allocation_lp import AllocationLp, LpStart, build_allocation_lp
from pipeline.planning.flow_model import ROW_MAXMIN
from pipeline.planning.instance import COVER, Instance, window_counts
from pipeline.planning.lagrangian import capacity_value, normalise_weights, path_cover
from pipeline.planning.leximin import leximin_shares_warm
from pipeline.planning.network import FlightNetwork
from pipeline.planning.scorer_lp import WarmScorer
from pipeline.planning.workers import resolve_workers

#: relative tolerance of "better" on eq. (10) and on the secondary criterion
REL_TOL = 1e-6
#: the share of servable pairs whose mean μ̄ is the ``worst-share`` criterion (as in relaxation)
WORST_SHARE = 0.1
SECONDARY = ("none", "worst-share", "throughput", "leximin")
#: ``leximin`` secondary: the leximin levels of each plan computed to compare ties (the
#: first is eq. (10) itself, so 2 tell tied plans apart; more cost a warm LP each)
LEX_LEVELS = 3
#: the scorer's eq. (10) LP by the interior point (no crossover) from this many servable
#: pairs (its max-min rows) on, whatever the shares: the max-min LP is highly degenerate.
#: Measured (one thread, load 4-5, session 7): the default city's repaired largest-remainder
#: flights (47,806 shares, 4,673 pairs) 15.5 s by ipm vs 49.2 s by dual simplex, same t to
#: 1e-6; waves:0's repaired paper rounding (39,348 shares, 19,871 pairs) 18.3 s vs > 298 s
SCORER_IPM_MIN_PAIRS = 2_000
# ---------------------------------------------------------------------------------------
# cover of fixed flights
# ---------------------------------------------------------------------------------------
def cover_of(net: FlightNetwork, arcs: np.ndarray) -> np.ndarray:
    """c(k,z): UAVs of ``arcs`` (int (D, K) or (K,)) covering zone z at step k, int (K, Z)."""
    a = np.asarray(arcs).ravel()
    a = a[net.arc_kind[a] == COVER]
    out = np.zeros((net.steps, net.n_zones), dtype=np.int64)
    np.add.at(out, (net.arc_k[a], net.arc_z[a]), 1)
    return out


def _window_any(x: np.ndarray, H: int) -> np.ndarray:
    """bool (A, K): some h in [k−H+1, k] with x(a,h) (running counts)."""
    c = np.cumsum(x.astype(np.int64), axis=1)
    sh = np.zeros_like(c)
    sh[:, H:] = c[:, :-H]
    return (c - sh) > 0


def structural_zeros(inst: Instance, covered: np.ndarray) -> np.ndarray:
    """bool (A, K): servable pairs (a,k) with no step h of their window where N(a,h) > 0
    and a covered zone z has T(a,z) > 0: μ̄(a,k) = 0 for every allocation (eqs. 8-9)."""
    served = ((inst.T_mbps > 0).astype(float) @ (covered > 0).T.astype(float) > 0) & (inst.N > 0)  # (A, K)
    return inst.servable() & ~_window_any(served, inst.window_steps)


def window_cover_steps(inst: Instance, covered: np.ndarray) -> np.ndarray:
    """int (A, K): the steps h of pair (a,k)'s window with N(a,h) > 0 and some covered zone
    z with T(a,z) > 0 (0 on a servable pair: a structural zero)."""
    served = ((inst.T_mbps > 0).astype(float) @ (covered > 0).T.astype(float) > 0) & (inst.N > 0)
    c = np.cumsum(served.astype(np.int64), axis=1)
    sh = np.zeros_like(c)
    H = inst.window_steps
    sh[:, H:] = c[:, :-H]
    return c - sh


def thin_pairs(inst: Instance, covered: np.ndarray, m: int) -> np.ndarray:
    """bool (A, K): servable pairs served on fewer than ``m`` steps of their window
    (:func:`window_cover_steps`; m = 1: the structural zeros)."""
    return inst.servable() & (window_cover_steps(inst, covered) < m)


# ---------------------------------------------------------------------------------------
# the score of fixed flights
# ---------------------------------------------------------------------------------------
@dataclass
class Score:
    """How good fixed flights are (module docstring): ``zeros`` structural zeros, ``t``
    eq. (10), ``second`` the secondary criterion (nan: not computed), ``w`` (A, K) the
    pair weights for the next move, ``mubar`` μ̄ per servable pair at the LP's shares."""

    zeros: int
    t: float
    second: float = float("nan")
    w: np.ndarray | None = field(default=None, repr=False)
    mubar: np.ndarray | None = field(default=None, repr=False)
    seconds: float = 0.0
    lp: object = field(default=None, repr=False)  # the allocation LP, kept for a later secondary
    cap: np.ndarray | None = field(default=None, repr=False)  # min(1, c(k,z)): the LP is built from it when needed
    lex: np.ndarray | None = field(default=None, repr=False)  # ``leximin``: the certified sorted μ̄ prefix
    x: np.ndarray | None = field(default=None, repr=False)  # the eq. (10) LP's solution (of ``lp``)
    row_dual: np.ndarray | None = field(default=None, repr=False)  # and its duals (HiGHS', unscaled)
    col_dual: np.ndarray | None = field(default=None, repr=False)
    #: ``t`` is only an upper bound, no LP solved (:meth:`PlanScorer.ceiling`: below the score to beat)
    ceiling: bool = False
    #: m_w(k,z) at this score's pair duals ``w`` (the ceiling's weights, computed once)
    m_kz: np.ndarray | None = field(default=None, repr=False)

    def start(self) -> LpStart | None:
        """The eq. (10) LP's optimum as a start for the allocation stage (None without one)."""
        if not isinstance(self.lp, AllocationLp) or self.x is None or self.row_dual is None or self.col_dual is None:
            return None
        return LpStart(lp=self.lp, x=self.x, row_dual=self.row_dual, col_dual=self.col_dual,
                       source="the scorer's eq. (10) LP of these flights", seconds=self.seconds)

    def ties(self, other: Score) -> bool:
        """Same structural zeros and eq. (10) equal within :data:`REL_TOL`."""
        return self.zeros == other.zeros and abs(self.t - other.t) <= REL_TOL * max(abs(self.t), abs(other.t), 1e-12)


def better(a: Score, b: Score) -> bool:
    """``a`` strictly better than ``b``: fewer zeros, else eq. (10) higher by more than
    :data:`REL_TOL`, else (eq. (10) tied within it) a higher secondary criterion; for
    ``leximin`` the certified leximin prefixes (:func:`lex_better`: a tie is broken only
    where the leximin vector itself is higher)."""
    if a.zeros != b.zeros:
        return a.zeros < b.zeros
    tol = REL_TOL * max(abs(a.t), abs(b.t), 1e-12)
    if a.t > b.t + tol:
        return True
    if a.t < b.t - tol:
        return False
    if a.lex is not None and b.lex is not None:
        return lex_better(a.lex, b.lex)
    if not (np.isfinite(a.second) and np.isfinite(b.second)):
        return False
    return a.second > b.second + REL_TOL * max(abs(a.second), abs(b.second), 1e-12)


def lex_better(x: np.ndarray, y: np.ndarray) -> bool:
    """Sorted ``x`` above sorted ``y`` in the leximin order over their common length: at the
    first rank where they differ by more than :data:`REL_TOL` (relative), x is higher.
    Equal over the common length: not better (what lies beyond is not certified)."""
    n = min(len(x), len(y))
    xs, ys = x[:n], y[:n]
    diff = np.abs(xs - ys) > REL_TOL * np.maximum(np.maximum(np.abs(xs), np.abs(ys)), 1e-12)
    if not diff.any():
        return False
    i = int(np.argmax(diff))
    return bool(xs[i] > ys[i])


def lex_prefix(levels: list[dict]) -> np.ndarray:
    """The sorted μ̄ prefix that leximin ``levels`` certify: each level's value once per
    pair fixed at it (every pair of a complete level; a level cut short by the time
    limit certifies the pairs it fixed)."""
    parts = [np.full(int(lv["pairs"] or 0), float(lv["value"])) for lv in levels]
    return np.concatenate(parts) if parts else np.zeros(0)


class PlanScorer:
    """Scores flights of one (cut) instance and network (module docstring).  The LPs are
    built per plan (their share columns are the plan's covered (k,z)); dual simplex up to
    :data:`~pipeline.planning.allocation.SIMPLEX_MAX_SHARES` shares and below
    :data:`SCORER_IPM_MIN_PAIRS` servable pairs, IPM otherwise.  ``workers``: how many
    flights :meth:`score_batch` scores at once, each LP in its own thread (1 with
    ``warm``: one warm HiGHS object); :meth:`score` itself is one LP."""

    def __init__(self, inst: Instance, net: FlightNetwork, *, secondary: str = "worst-share",
                 threads: int | None = None, warm: bool = False, workers: int | str | None = 1) -> None:
        self.inst, self.net, self.secondary, self.threads = inst, net, secondary, threads
        # ``warm=True`` (opt-in): eq. (10) by the warm-started scorer LP (same optimum; each
        # move starts from the basis of the closest flights solved; 2-3x faster per move on
        # the default city, no gain measured at 600 s: docs/benchmarks.md "The scorer LP");
        # default: a cold LP per flights
        self.warm = WarmScorer(inst, threads=threads) if warm else None
        self.srv = inst.servable()
        self.evaluations = 0
        self.lp_seconds = 0.0
        self.max_lp_seconds = 0.0  # the longest eq. (10) evaluation: what one allocation LP costs here
        self._cache: dict[bytes, Score] = {}  # scores by flights: a candidate met twice costs nothing
        self.skipped = 0  # flights not solved: more structural zeros than the score to beat
        self.bounded = 0  # flights not solved: their dual ceiling below the score to beat
        self.workers = 1 if self.warm is not None else resolve_workers(workers)
        self.batches = 0  # score_batch calls that ran LPs side by side
        self._lock = threading.Lock()  # the counters above, updated from the batch's threads

    def _count(self, seconds: float, *, solved: bool) -> None:
        with self._lock:
            self.evaluations += 1
            self.lp_seconds += seconds
            if solved:
                self.max_lp_seconds = max(self.max_lp_seconds, seconds)

    def score_batch(self, trials: list[np.ndarray], *, beat: Score | None = None,
                    time_limit_s: float | None = None) -> list[Score]:
        """The :meth:`score` of every flights in ``trials`` (same order), up to
        :attr:`workers` LPs at once in threads; the scores are cached as :meth:`score`'s,
        so a later :meth:`score` of the same flights costs nothing."""
        todo = [a for a in trials if self.known(a) is None]
        if beat is not None:
            self._ceiling_weights(beat)  # once, before the threads
        if self.workers > 1 and len(todo) > 1:
            with ThreadPoolExecutor(max_workers=min(self.workers, len(todo))) as pool:
                done = list(pool.map(lambda a: self.score(a, beat=beat, time_limit_s=time_limit_s), todo))
            with self._lock:
                self.batches += 1
            fresh = {np.ascontiguousarray(a, dtype=np.int64).tobytes(): sc for a, sc in zip(todo, done, strict=True)}
            return [self.known(a) or fresh[np.ascontiguousarray(a, dtype=np.int64).tobytes()] for a in trials]
        return [self.score(a, beat=beat, time_limit_s=time_limit_s) for a in trials]

    def known(self, arcs: np.ndarray) -> Score | None:
        """The score of flights scored before (None if not)."""
        return self._cache.get(np.ascontiguousarray(arcs, dtype=np.int64).tobytes())

    def adopt(self, arcs: np.ndarray, sc: Score) -> None:
        """Cache ``sc`` (scored by another scorer of the same instance and network) as the
        score of ``arcs``."""
        if np.isfinite(sc.t):
            self._cache[np.ascontiguousarray(arcs, dtype=np.int64).tobytes()] = sc

    def zeros(self, arcs: np.ndarray) -> int:
        return int(structural_zeros(self.inst, cover_of(self.net, arcs)).sum())

    def _solver(self, lp) -> tuple[str, dict]:
        if len(lp.s_a) <= SIMPLEX_MAX_SHARES and len(lp.pair_a) < SCORER_IPM_MIN_PAIRS:
            return "simplex", {}
        return "ipm", {"run_crossover": False}

    def score(self, arcs: np.ndarray, *, with_second: bool = False, time_limit_s: float | None = None,
              beat: Score | None = None) -> Score:
        """The :class:`Score` of ``arcs``: eq. (10) by the allocation LP, then (when
        ``with_second``) the secondary LP (else later, by :meth:`second`, on a tie).
        Flights scored before are not solved again.  ``beat``: flights with more
        structural zeros than it cannot beat it (:func:`better` counts zeros first), and
        their eq. (10) is 0 whatever the shares: no LP, a :class:`Score` with ``t`` = 0
        and no shares or duals (``lp`` None; not cached).  Nor can flights with as many
        zeros (none) whose :meth:`ceiling` at ``beat``'s duals is below ``beat.t`` (by more
        than :data:`REL_TOL`): no LP, a :class:`Score` with ``t`` = that ceiling and
        ``ceiling`` True (not cached)."""
        key = np.ascontiguousarray(arcs, dtype=np.int64).tobytes()
        if beat is not None and key not in self._cache:
            cheap = self.screen(arcs, beat)
            if cheap is not None:
                return cheap
        if key in self._cache:
            sc = self._cache[key]
            if with_second:
                self.second(sc, time_limit_s=time_limit_s)
            return sc
        sc = self._score(arcs, time_limit_s=time_limit_s)
        if np.isfinite(sc.t):
            self._cache[key] = sc
        if with_second:
            self.second(sc, time_limit_s=time_limit_s)
        return sc

    def screen(self, arcs: np.ndarray, beat: Score) -> Score | None:
        """A :class:`Score` without LP when ``arcs`` cannot beat ``beat`` (:meth:`score`'s
        ``beat``: more structural zeros, or none and a :meth:`ceiling` below ``beat.t``);
        None when only the LP can tell (or ``arcs`` were scored already)."""
        if self.known(arcs) is not None:
            return None
        t0 = time.perf_counter()
        zeros = self.zeros(arcs)
        if zeros > beat.zeros:
            with self._lock:
                self.skipped += 1
            return Score(zeros=zeros, t=0.0, seconds=time.perf_counter() - t0)
        if zeros == 0 == beat.zeros and beat.w is not None and beat.t > 0:
            ub = self.ceiling(arcs, beat)
            if ub < beat.t - REL_TOL * abs(beat.t):
                with self._lock:
                    self.bounded += 1
                return Score(zeros=0, t=ub, ceiling=True, seconds=time.perf_counter() - t0)
        return None

    def _ceiling_weights(self, sc: Score) -> np.ndarray | None:
        """m_w(k,z) at ``sc``'s pair duals (normalised over the servable pairs), once per score."""
        if sc.m_kz is None and sc.w is not None and sc.w[self.srv].sum() > 0:
            sc.m_kz, _ = capacity_value(self.inst, normalise_weights(self.inst, sc.w, self.srv), self.net.coverable())
        return sc.m_kz

    def ceiling(self, arcs: np.ndarray, sc: Score) -> float:
        """An upper bound on eq. (10) of ``arcs`` from the pair duals w of another score
        ``sc``: Σ over the (k,z) that ``arcs`` cover of m_w(k,z) (inf without duals).

        Weak duality, for any w ≥ 0 with Σ w = 1 over the servable pairs: t ≤ min μ̄ ≤
        Σ w(a,k)·μ̄(a,k) (eqs. 9-10), and over every share split with Σ_a s(a,k,z) ≤ u(k,z)
        ≤ 1 (eq. 6-7) that sum is at most Σ_{covered (k,z)} m_w(k,z), m_w of
        :func:`~pipeline.planning.lagrangian.capacity_value` (the bound U(α, w) of
        :mod:`pipeline.planning.lagrangian` for these flights alone).  At ``sc``'s own
        flights and optimal duals it equals ``sc.t``; a move that gives up spectrum the
        binding pairs use falls below it, and its LP cannot beat ``sc``."""
        m = self._ceiling_weights(sc)
        if m is None:
            return float("inf")
        return float(m[cover_of(self.net, arcs) > 0].sum())

    def _score(self, arcs: np.ndarray, *, time_limit_s: float | None) -> Score:
        t0 = time.perf_counter()
        zeros = self.zeros(arcs)
        if not self.srv.any():
            return Score(zeros=0, t=0.0, second=0.0, seconds=time.perf_counter() - t0)
        cap = np.minimum(1.0, cover_of(self.net, arcs).astype(float))
        if self.warm is not None:
            return self._score_warm(cap, zeros, t0, time_limit_s)
        lp = build_allocation_lp(self.inst, cap)
        solver, kw = self._solver(lp)
        r = highs.solve(lp.c, lp.A, lp.row_lo, lp.row_hi, lp.col_lo, lp.col_hi, solver=solver,
                        time_limit_s=time_limit_s, threads=self.threads, **kw)
        if r.x is None or not r.optimal:
            self._count(time.perf_counter() - t0, solved=False)
            return Score(zeros=zeros, t=-np.inf, seconds=time.perf_counter() - t0)
        t = max(0.0, float(r.x[lp.t_col])) if zeros == 0 else 0.0
        w = np.zeros(self.inst.N.shape)
        if r.row_dual is not None:
            w[lp.pair_a, lp.pair_k] = np.abs(lp.row_block(r.row_dual, ROW_MAXMIN))
        sc = Score(zeros=zeros, t=t, w=w, mubar=lp.pair_mubar(r.x), lp=lp, x=r.x, row_dual=r.row_dual,
                   col_dual=r.col_dual)
        sc.seconds = time.perf_counter() - t0
        self._count(sc.seconds, solved=True)
        return sc

    def _score_warm(self, cap: np.ndarray, zeros: int, t0: float, time_limit_s: float | None) -> Score:
        """Eq. (10) by :class:`~pipeline.planning.scorer_lp.WarmScorer` (the allocation LP
        of :meth:`second` is built only when a tie needs it)."""
        assert self.warm is not None
        sol = self.warm.solve(cap, time_limit_s=time_limit_s, warm=True)
        if sol.mubar is None or sol.status != "Optimal":
            self._count(time.perf_counter() - t0, solved=False)
            return Score(zeros=zeros, t=-np.inf, seconds=time.perf_counter() - t0)
        w = np.zeros(self.inst.N.shape)
        if sol.pair_dual is not None:
            w[self.warm.pair_a, self.warm.pair_k] = sol.pair_dual
        sc = Score(zeros=zeros, t=sol.t if zeros == 0 else 0.0, w=w, mubar=sol.mubar, cap=cap)
        sc.seconds = time.perf_counter() - t0
        self._count(sc.seconds, solved=True)
        return sc

    def second(self, sc: Score, *, time_limit_s: float | None = None) -> None:
        """Fill ``sc.second`` (once) by the secondary LP of its allocation LP."""
        if sc.lp is None and sc.cap is not None:
            sc.lp = build_allocation_lp(self.inst, sc.cap)
        if np.isfinite(sc.second) or sc.lp is None or self.secondary == "none" or not np.isfinite(sc.t):
            return
        t0 = time.perf_counter()
        lp = sc.lp
        if self.secondary == "leximin":
            run = leximin_shares_warm(lp, time_limit_s=time_limit_s, max_levels=LEX_LEVELS,  # type: ignore[arg-type]
                                      tie_break=False, start=sc.start())
            sc.lex = lex_prefix(run.levels)
            sc.second = float(sc.lex.mean()) if len(sc.lex) else float("nan")
        else:
            solver, kw = self._solver(lp)
            self._second_lp(lp, sc, solver, kw, time_limit_s)
        self.evaluations += 1
        self.lp_seconds += time.perf_counter() - t0

    def _second_lp(self, lp, sc: Score, solver: str, kw: dict, time_limit_s: float | None) -> None:
        """Secondary LP with t ≥ t·(1 − 1e-6) (eq. 10 kept): ``throughput`` max Σ T·s;
        ``worst-share`` max m·r − Σ_i d_i, d_i ≥ r − μ̄_i, d_i ≥ 0 (Ogryczak: the sum of
        the m smallest μ̄), reported as the mean of the worst m.  Its μ̄-row duals (worst
        share) join ``sc.w``."""
        col_lo = lp.col_lo.copy()
        col_lo[lp.t_col] = max(0.0, sc.t * (1 - REL_TOL))
        if self.secondary == "throughput":
            c = np.zeros(len(lp.c))
            lo, hi = lp.cols["s"]
            c[lo:hi] = lp.s_T
            r = highs.solve(c, lp.A, lp.row_lo, lp.row_hi, col_lo, lp.col_hi, solver=solver,
                            time_limit_s=time_limit_s, threads=self.threads, **kw)
            if r.optimal and r.x is not None:
                sc.second = float(r.objective)
            return
        A, c, row_lo, row_hi, col_lo2, col_hi, m = _worst_share_lp(lp, col_lo)
        r = highs.solve(c, A, row_lo, row_hi, col_lo2, col_hi, solver=solver, time_limit_s=time_limit_s,
                        threads=self.threads, **kw)
        if r.optimal and r.x is not None:
            sc.second = float(r.objective) / m
            n_rows = lp.A.shape[0]
            if r.row_dual is not None and sc.w is not None:
                extra = np.zeros_like(sc.w)
                extra[lp.pair_a, lp.pair_k] = np.abs(r.row_dual[n_rows:])
                sc.w = sc.w / max(sc.w.sum(), 1e-300) + extra / max(extra.sum(), 1e-300)


def _worst_share_lp(lp, col_lo: np.ndarray):
    """The allocation LP plus Ogryczak's rows for the sum of the m smallest μ̄ (m =
    ⌈:data:`WORST_SHARE` · pairs⌉): columns r (free), d_i ≥ 0; rows μ̄_i + d_i − r ≥ 0."""
    lo, hi = lp.rows[ROW_MAXMIN]
    n_pairs = hi - lo
    n = lp.A.shape[1]
    M = sp.csr_matrix(lp.A)[lo:hi].tolil()
    M[:, lp.t_col] = 0.0
    block = sp.hstack([sp.csr_matrix(M), sp.eye(n_pairs, format="csr"), -np.ones((n_pairs, 1))], format="csr")
    A = sp.vstack([sp.hstack([lp.A, sp.csr_matrix((lp.A.shape[0], n_pairs + 1))]), block], format="csc")
    m = max(1, int(np.ceil(WORST_SHARE * n_pairs)))
    c = np.r_[np.zeros(n), -np.ones(n_pairs), float(m)]
    row_lo = np.r_[lp.row_lo, np.zeros(n_pairs)]
    row_hi = np.r_[lp.row_hi, np.full(n_pairs, np.inf)]
    col_lo2 = np.r_[col_lo, np.zeros(n_pairs), -np.inf]
    col_hi = np.r_[lp.col_hi, np.full(n_pairs, np.inf), np.inf]
    return A, c, row_lo, row_hi, col_lo2, col_hi, m


# ---------------------------------------------------------------------------------------
# one UAV against the others
# ---------------------------------------------------------------------------------------
def critical_cells(inst: Instance, sc: Score) -> np.ndarray | None:
    """bool (K, Z): the cells whose spectrum some area needs at ``sc``'s LP shares, None
    without them: a share s(a,k,z) whose μ contribution T(a,z)·s/N(a,k) (eq. 8) exceeds,
    over the windows (eq. 9) it enters, the least n(a,k')·(μ̄(a,k') − t) of the area's
    servable pairs (a,k') with k in their window.  Losing such a cell pushes a pair below
    eq. (10) unless the allocation finds the spectrum elsewhere (a first-order test)."""
    lp = sc.lp
    if not isinstance(lp, AllocationLp) or sc.x is None or sc.mubar is None or not len(lp.s_a):
        return None
    H = inst.window_steps
    pa, pk = np.nonzero(inst.servable())
    if len(pa) != len(sc.mubar):
        return None
    room = np.full(inst.N.shape, np.inf)
    room[pa, pk] = window_counts(inst.N, H)[pa, pk] * np.maximum(sc.mubar - sc.t, 0.0)
    least = room.copy()  # least[a,k] = min over k' in [k, k+H-1] of room[a,k']
    for j in range(1, H):
        least[:, : -j] = np.minimum(least[:, : -j], room[:, j:])
    lo, hi = lp.cols["s"]
    mu = lp.s_T * sc.x[lo:hi] / inst.N[lp.s_a, lp.s_k]
    hit = mu > least[lp.s_a, lp.s_k] * (1.0 + 1e-9) + 1e-15
    out = np.zeros((inst.steps, inst.n_zones), dtype=bool)
    out[lp.s_k[hit], lp.s_z[hit]] = True
    return out


def reroute(net: FlightNetwork, arcs: np.ndarray, d: int, value_kz: np.ndarray,
            keep: np.ndarray | None = None) -> np.ndarray:
    """UAV d's best path from its site (one longest-path pass) when covering (k,z) is
    worth ``value_kz`` unless another UAV of ``arcs`` covers it (then 0).  ``keep`` (bool
    (K, Z), :func:`critical_cells`): the cells among them that d alone covers now are worth
    more than all the others together, so the new path keeps as many as it can."""
    others = cover_of(net, np.delete(arcs, d, axis=0)) > 0
    v = np.where(others, 0.0, np.maximum(value_kz, 0.0))
    if keep is not None:
        mine = keep & ~others & (cover_of(net, arcs[d]) > 0)
        if mine.any():
            v = v + np.where(mine, float(v.sum()) + 1.0, 0.0)
    weight = np.where(net.arc_kind == COVER, v[net.arc_k, net.arc_z], 0.0)
    _, path = path_cover(net, weight, start_zone=int(net.start_zone[d]))
    return path


def zero_pair_value(inst: Instance, net: FlightNetwork, zero: np.ndarray) -> np.ndarray:
    """v(h,z) = Σ over the structural-zero pairs (a,k) that covering z at h would serve
    (h in the window of k, N(a,h) > 0, T(a,z) > 0) of 1/(cells that could serve the
    pair): a pair with few ways to be served counts more.  float (K, Z)."""
    H = inst.window_steps
    Tpos = (inst.T_mbps > 0).astype(float)
    has = (inst.N > 0).astype(float)
    cov = net.coverable().astype(float)
    cells = (Tpos @ cov.T) * has  # (A, K): cells at step h able to serve area a
    c = np.cumsum(cells, axis=1)
    sh = np.zeros_like(c)
    sh[:, H:] = c[:, :-H]
    n_cells = c - sh  # (A, K): over the window of k
    q = np.divide(zero.astype(float), n_cells, out=np.zeros_like(n_cells), where=n_cells > 0)
    # step h receives from every pair (a,k) with k in [h, h+H−1]: reverse running sums
    rc = np.cumsum(q[:, ::-1], axis=1)[:, ::-1]
    recv = rc.copy()
    if H < rc.shape[1]:
        recv[:, :-H] -= rc[:, H:]
    recv *= has
    return (recv.T @ Tpos) * cov


def _thin_counts(inst: Instance, net: FlightNetwork, arcs: np.ndarray, m: int) -> list[int]:
    """(pairs served on < 1 step of their window, ..., on < m steps): compared in this
    order (lexicographically), fewer first."""
    steps = window_cover_steps(inst, cover_of(net, arcs))[inst.servable()]
    return [int((steps < j).sum()) for j in range(1, m + 1)]


def _repair_level(inst: Instance, net: FlightNetwork, arcs: np.ndarray, m: int, deadline: float,
                  max_passes: int) -> tuple[np.ndarray, int]:
    """One level of the repair: re-route one UAV at a time for the pairs served on fewer
    than ``m`` steps (given the others); a move is kept when :func:`_thin_counts` falls
    (lexicographically: a level's gain never costs a lower level).  Returns (arcs, moves)."""
    moves = 0
    counts = _thin_counts(inst, net, arcs, m)
    for _ in range(max_passes):
        changed = False
        for d in range(arcs.shape[0]):
            if not counts[-1] or time.perf_counter() >= deadline:
                break
            # the pairs left thin without UAV d: d's current service counts too
            thin_wo = thin_pairs(inst, cover_of(net, np.delete(arcs, d, axis=0)), m)
            path = reroute(net, arcs, d, zero_pair_value(inst, net, thin_wo))
            if np.array_equal(path, arcs[d]):
                continue
            trial = arcs.copy()
            trial[d] = path
            c_new = _thin_counts(inst, net, trial, m)
            if c_new < counts:
                arcs, counts, moves, changed = trial, c_new, moves + 1, True
        if not changed or not counts[-1]:
            break
    return arcs, moves


def repair_cover(inst: Instance, net: FlightNetwork, arcs: np.ndarray, *, deadline: float,
                 max_passes: int = 5, thin_steps: int = 1) -> tuple[np.ndarray, dict]:
    """Covering repair (module docstring); ``thin_steps`` > 1: then, level by level
    m = 2..``thin_steps``, the same repair for the pairs served on fewer than m steps of
    their window (:func:`thin_pairs`; μ̄ is a window average: a pair served on one step
    of 30 is at ~1/30 of its rate; measured on waves:0, the repaired roundings' minimum
    pair had 1 such step, as had 232 servable pairs).  No LP.  Returns (arcs, report:
    zeros before/after, moves, thin pairs per level after)."""
    arcs = arcs.copy()
    before = int(structural_zeros(inst, cover_of(net, arcs)).sum())
    moves = 0
    for m in range(1, max(int(thin_steps), 1) + 1):
        if time.perf_counter() >= deadline:
            break
        arcs, k = _repair_level(inst, net, arcs, m, deadline, max_passes)
        moves += k
    after = int(structural_zeros(inst, cover_of(net, arcs)).sum())
    rep: dict[str, Any] = {"zeros_before": before, "zeros_after": after, "moves": moves}
    if thin_steps > 1:
        rep["thin_after"] = _thin_counts(inst, net, arcs, int(thin_steps))
    return arcs, rep


# ---------------------------------------------------------------------------------------
# the local search
# ---------------------------------------------------------------------------------------
def _weights(scorer: PlanScorer, sc: Score, kind: str) -> np.ndarray:
    """m_w(k,z) for the pair weights of ``kind``: ``duals`` or ``guarded`` (the score's w), ``worstX``
    (uniform over the X % of servable pairs with the lowest μ̄ at the LP's shares)."""
    inst, srv = scorer.inst, scorer.srv
    w = np.zeros(inst.N.shape)
    if kind in ("duals", "guarded") and sc.w is not None and sc.w[srv].sum() > 0:
        w = sc.w
    elif kind.startswith("worst") and sc.mubar is not None and len(sc.mubar):
        share = float(kind[5:]) / 100.0
        pa, pk = np.nonzero(srv)
        m = max(1, int(np.ceil(share * len(pa))))
        pick = np.argsort(sc.mubar, kind="stable")[:m]
        w[pa[pick], pk[pick]] = 1.0
    m_kz, _ = capacity_value(inst, normalise_weights(inst, w, srv), scorer.net.coverable())
    return m_kz


@dataclass
class SearchReport:
    start: Score
    best: Score
    tried: int = 0
    accepted: int = 0
    passes: int = 0
    ranked: bool = False
    history: list[dict] = field(default_factory=list)
    #: ended at a local optimum: a pass of every weighting in :data:`SCHEDULE` changed nothing
    stale: bool = False

    def as_dict(self) -> dict:
        return {"start_t": self.start.t, "start_zeros": self.start.zeros, "best_t": self.best.t,
                "best_zeros": self.best.zeros, "best_second": self.best.second, "tried": self.tried,
                "accepted": self.accepted, "passes": self.passes, "ranked": self.ranked, "stale": self.stale}


#: the weightings of the passes, in turn.  The guarded one comes last: its moves keep the
#: cells an area needs, so the cheap screen rarely rejects them and nearly each costs an LP
#: (``waves:1``, session 20: the guard on the first pass instead, 14 moves in the time of
#: ~50, plan 0.1430 against 0.1570)
SCHEDULE = ("duals", "worst10", "worst30", "guarded")
#: the weight kinds whose re-routes keep the cells an area needs (:func:`critical_cells`)
GUARDED: tuple[str, ...] = ("guarded",)


def _path_value(net: FlightNetwork, path: np.ndarray, v: np.ndarray) -> float:
    c = path[net.arc_kind[path] == COVER]
    return float(v[net.arc_k[c], net.arc_z[c]].sum())


def _ranked_moves(net: FlightNetwork, arcs: np.ndarray, value_kz: np.ndarray,
                  keep: np.ndarray | None = None) -> list[tuple[float, int, np.ndarray]]:
    """Every UAV's re-route for ``value_kz`` (the others fixed; ``keep``: :func:`reroute`'s)
    with its gain in those weights over its current path, best gain first (ties: lower
    UAV index); only changed paths with a positive gain."""
    out = []
    for d in range(arcs.shape[0]):
        path = reroute(net, arcs, d, value_kz, keep)
        if np.array_equal(path, arcs[d]):
            continue
        v = np.where(cover_of(net, np.delete(arcs, d, axis=0)) > 0, 0.0, np.maximum(value_kz, 0.0))
        gain = _path_value(net, path, v) - _path_value(net, arcs[d], v)
        if gain > 0:
            out.append((gain, d, path))
    out.sort(key=lambda g: (-g[0], g[1]))
    return out


def try_move(scorer: PlanScorer, best: Score, trial: np.ndarray, deadline: float, *,
             secondary: bool = True, scored: Score | None = None, screened: bool = False) -> tuple[Score, bool]:
    """Score ``trial`` (``scored``: its score, known already) and say whether it beats
    ``best`` (secondary LPs on a tie, unless ``secondary`` is False: then a tie in eq. (10)
    is no improvement, unless secondary values known already decide it).  ``screened``:
    :meth:`PlanScorer.screen` passed it already (not asked again)."""
    sc = scored if scored is not None else \
        scorer.score(trial, time_limit_s=max(1.0, deadline - time.perf_counter()), beat=None if screened else best)
    ok = better(sc, best)
    if secondary and not ok and sc.ties(best) and scorer.secondary != "none":
        scorer.second(best, time_limit_s=max(1.0, deadline - time.perf_counter()))
        scorer.second(sc, time_limit_s=max(1.0, deadline - time.perf_counter()))
        ok = better(sc, best)
    return sc, ok


def try_moves(scorer: PlanScorer, best: Score, trials: list[np.ndarray], deadline: float, *,
              secondary: bool = True, screened: bool = False) -> tuple[list[tuple[Score, bool]], int | None]:
    """:func:`try_move` for a batch of moves from the same ``best``: their eq. (10) LPs side
    by side (:meth:`PlanScorer.score_batch`, ``scorer.workers`` at once), then each judged
    in order (a tie's secondary LPs one after the other).  Returns every (score, beats
    ``best``) and the index of the best move that beats it (the earliest of equals; None
    if none does).  ``screened``: every trial passed :meth:`PlanScorer.screen` already."""
    scored: list[Score | None] = [None] * len(trials)  # one worker: try_move scores each in turn
    if scorer.workers > 1:
        scored = list(scorer.score_batch(trials, beat=None if screened else best,
                                         time_limit_s=max(1.0, deadline - time.perf_counter())))
    out = [try_move(scorer, best, trial, deadline, secondary=secondary, scored=sc, screened=screened)
           for trial, sc in zip(trials, scored, strict=True)]
    pick: int | None = None
    for i, (sc, ok) in enumerate(out):
        if ok and (pick is None or better(sc, out[pick][0])):
            pick = i
    return out, pick


def _move_row(kind: str, d: int, sc: Score, ok: bool) -> dict[str, Any]:
    """A local-search move in the history (``ceiling``: judged by its ceiling, no LP)."""
    return {"stage": "local-search", "weights": kind, "uav": d, "zeros": sc.zeros, "t": sc.t, "second": sc.second,
            "accepted": ok, "seconds": sc.seconds, "ceiling": sc.ceiling}


def local_search(scorer: PlanScorer, arcs: np.ndarray, *, deadline: float, start: Score | None = None,
                 ranked: bool | None = None, stop: Callable[[], bool] | None = None,
                 guard: bool = True) -> tuple[np.ndarray, SearchReport]:
    """Re-plan one UAV against the others until ``deadline`` (module docstring).  The
    result's score is never below ``start``'s (only strictly better moves are kept).
    ``ranked``: when evaluations are dear (default: fewer than 3·D fit before the
    deadline), each pass re-routes every UAV for the same weights and evaluates the moves
    in the order of their gain in those weights (a pass restarts after a kept move);
    else UAVs are tried in index order.  The moves are scored ``scorer.workers`` at a time
    (:func:`try_moves`), all from the same plan; of a batch the best improving one is kept.
    ``stop``: asked before each batch; True ends the search (its best so far returned).
    ``guard``: the :data:`GUARDED` weights' re-routes keep the cells an area needs
    (:func:`critical_cells`); False: those passes are left out of the schedule."""
    net = scorer.net
    D = arcs.shape[0]
    best_arcs = arcs.copy()
    best = scorer.score(best_arcs, time_limit_s=max(1.0, deadline - time.perf_counter())) if start is None else start
    rep = SearchReport(start=best, best=best)
    if ranked is None:
        ranked = (deadline - time.perf_counter()) / max(best.seconds, 1e-3) < 3 * D
    rep.ranked = bool(ranked)
    schedule = SCHEDULE if guard else tuple(k for k in SCHEDULE if k not in GUARDED)
    stale = 0  # weight kinds in a row that changed nothing

    def stopped() -> bool:
        return stop is not None and stop()

    while time.perf_counter() < deadline and stale < len(schedule) and not stopped():
        kind = schedule[rep.passes % len(schedule)]
        rep.passes += 1
        improved = False
        keep = critical_cells(scorer.inst, best) if kind in GUARDED else None
        if ranked:
            moves = [(d, path) for _, d, path in _ranked_moves(net, best_arcs, _weights(scorer, best, kind), keep)]
        else:
            value = _weights(scorer, best, kind)
            moves = [(d, reroute(net, best_arcs, d, value, keep)) for d in range(D)]
        moves = [(d, path) for d, path in moves if not np.array_equal(path, best_arcs[d])]
        i = 0
        while i < len(moves):
            if time.perf_counter() + best.seconds > deadline or stopped():
                break
            batch: list[tuple[int, np.ndarray]] = []
            trials: list[np.ndarray] = []
            while i < len(moves) and len(batch) < scorer.workers:  # moves that need their LP
                d, path = moves[i]
                i += 1
                trial = best_arcs.copy()
                trial[d] = path
                cheap = scorer.screen(trial, best)
                if cheap is not None:  # cannot beat best: no LP, its slot in the batch goes to the next move
                    rep.tried += 1
                    rep.history.append(_move_row(kind, d, cheap, False))
                    continue
                batch.append((d, path))
                trials.append(trial)
            if not trials:
                continue
            out, pick = try_moves(scorer, best, trials, deadline, screened=True)
            rep.tried += len(batch)
            for (d, _), (sc, ok) in zip(batch, out, strict=True):
                rep.history.append(_move_row(kind, d, sc, ok))
            if pick is not None:
                best_arcs, best, improved = trials[pick], out[pick][0], True
                rep.accepted += 1
                if ranked:  # the gains were for the old plan
                    rep.passes -= 1  # the same weight kind again
                    break
                # in index order the next UAVs' re-routes are for the new plan
                value = _weights(scorer, best, kind)
                keep = critical_cells(scorer.inst, best) if kind in GUARDED else None
                rest = [(d, reroute(net, best_arcs, d, value, keep)) for d, _ in moves[i:]]
                moves = moves[:i] + [(d, path) for d, path in rest if not np.array_equal(path, best_arcs[d])]
        stale = 0 if improved else stale + 1
    rep.best = best
    rep.stale = stale >= len(schedule)
    return best_arcs, rep


#: :func:`restart_search` re-routes this share of the UAVs (at least one) on random cell values.
#: Measured on six mid-size wave instances (docs/benchmarks.md, session 19; 30 s each): kicks
#: of 25 % / 5 fruitless restarts raised 1 plan of 6, 50 % / 5 3 of 6, 50 % / 10 5 of 6
KICK_SHARE = 0.5


def _kick(scorer: PlanScorer, arcs: np.ndarray, rng: np.random.Generator, deadline: float) -> np.ndarray:
    """``arcs`` with :data:`KICK_SHARE` of the UAVs (drawn by ``rng``) re-routed, one after
    the other, on uniform random values of the coverable cells (the others fixed), then
    the pairs this leaves unserved covered again (:func:`repair_cover`; no LP)."""
    D = arcs.shape[0]
    out = arcs.copy()
    coverable = scorer.net.coverable()
    for d in rng.choice(D, size=max(1, int(round(KICK_SHARE * D))), replace=False):
        out[d] = reroute(scorer.net, out, int(d), rng.random(coverable.shape) * coverable)
    fixed, _ = repair_cover(scorer.inst, scorer.net, out, deadline=deadline)
    return fixed


#: :func:`restart_search` ends after this many restarts in a row that found nothing better
RESTARTS_FRUITLESS = 10


def restart_search(scorer: PlanScorer, arcs: np.ndarray, best: Score, *, deadline: float, seed: int = 0,
                   stop: Callable[[], bool] | None = None) -> tuple[np.ndarray, Score, dict[str, Any]]:
    """Iterated local search from a local optimum ``arcs`` (score ``best``) of
    :func:`local_search`: kick the best plan (:func:`_kick`), search from the kicked
    flights, keep the result when it beats ``best``; until ``deadline``, ``stop()``, or
    :data:`RESTARTS_FRUITLESS` restarts in a row without a better plan.
    One-UAV moves stop at a local optimum long before the limit on mid-size instances
    (docs/benchmarks.md, session 19: 15-18 s of 30, where the exact MILP's incumbent was
    17-39 % higher).  Deterministic for a ``seed``.  Returns (flights, their score, a
    report: restarts, kept, moves tried)."""
    rng = np.random.default_rng(seed)
    info: dict[str, Any] = {"restarts": 0, "kept": 0, "tried": 0}
    fruitless = 0
    while time.perf_counter() + 2.0 * max(best.seconds, 0.01) < deadline and fruitless < RESTARTS_FRUITLESS \
            and not (stop is not None and stop()):
        kicked = _kick(scorer, arcs, rng, deadline)
        start = scorer.score(kicked, time_limit_s=max(1.0, deadline - time.perf_counter()))
        if not np.isfinite(start.t):
            break  # its LP was cut by the deadline
        found, rep = local_search(scorer, kicked, deadline=deadline, start=start, stop=stop)
        info["restarts"] += 1
        info["tried"] += rep.tried + 1
        if better(rep.best, best):
            arcs, best = found, rep.best
            info["kept"] += 1
            fruitless = 0
        else:
            fruitless += 1
    return arcs, best, info


__all__ = ["PlanScorer", "Score", "better", "cover_of", "local_search", "repair_cover", "restart_search",
           "structural_zeros", "try_move", "try_moves", "thin_pairs", "window_cover_steps"]
