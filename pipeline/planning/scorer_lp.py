"""Eq. (10) on fixed flights, fast: running sums and a warm-started dual simplex (issue 19).

The local search (:mod:`pipeline.planning.local_search`) scores many flights that differ
from a known one by a single UAV's route.  Each score is the allocation LP's max-min
value (eqs. 6-10 with the cover fixed), the same LP as
:func:`~pipeline.planning.allocation_lp.build_allocation_lp`, written here so that one
solve can start from the basis of another:

* columns: t (eq. 10), Y(e) for every *event* e = (a,k) with N(a,k) > 0 of an area that
  has a servable pair (a fixed set, whatever the flights), the shares s(a,k,z) of the
  covered cells (k,z) (T(a,z) > 0);
* rows (eqs. 9-10) ``maxmin``: (Y(last(a,k)) − Y(last(a,k−H))) / n(a,k) − t ≥ 0 for every
  servable (a,k), last(a,k) the area's last event at a step ≤ k, n the window's steps
  with vehicles (the contract's mean); (eq. 8, chained) ``chain``: Y(e) − Y(e⁻) −
  Σ_z T(a,z)·s(a,k,z)/N(a,k) = 0, e⁻ the area's previous event (so Y is the running sum
  of μ); (eqs. 6-7) ``shares``: Σ_a s(a,k,z) ≤ min(1, c(k,z)) per cell.

Rows and columns are scaled by ``unit`` (Y and t in units of ``unit`` Mbit/s per
vehicle), so HiGHS' absolute tolerances are relative to the max-min value.  The fixed
blocks (maxmin, chain; t, Y) come first and keep their indices across flights; only the
cells and their shares change.  Measured on the default city (benchmarks/bench_scorer.py,
docs/benchmarks.md "The scorer LP"): 3 nonzeros per max-min row instead of up to H
throughputs makes a cold dual simplex faster, and a re-routed UAV changes ~50-130 of
~1,000 covered cells, so the dual simplex from the known flights' basis needs a fraction
of a cold solve's iterations.

**Warm start.**  The LP of the new flights is built over the union of both flights'
cells; the cells only the old flights cover keep their row and columns with bound 0, so
the LP is the new flights' LP exactly (a share fixed at 0 and a row Σ ≤ 0 over such
shares change nothing).  The old basis maps onto it: the fixed blocks and the old cells'
rows and shares keep their status, the new cells' rows are basic and their shares
nonbasic at 0: as many basic variables as rows, a valid start for the dual simplex.

Unlike the window sums of :mod:`~pipeline.planning.allocation_lp`, the running sums
chain equalities over an area's events; that is why the leximin levels (which pin rows
at fixed values level after level) keep the compact form, and only eq. (10) is scored
here; its value is the same LP's (tested against build_allocation_lp's to 1e-7).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import highspy
import numpy as np
import scipy.sparse as sp

from pipeline.planning import highs
from pipeline.planning.instance import Instance, window_counts

#: HiGHS tolerances of the scorer: with the rows scaled to the max-min value, 1e-9 keeps
#: eq. (10) within ~1e-8 (relative) of the exact optimum
TOLERANCES = {"primal_feasibility_tolerance": 1e-9, "dual_feasibility_tolerance": 1e-9}
#: ``window``: the max-min row sums μ of the window's events (up to H terms), Y = μ;
#: ``running``: Y the running sum of μ, the max-min row a difference of two Y
FORMS = ("window", "running")
#: warm only when at most this share of the covered cells differ from the closest kept
#: flights (a move re-routing one UAV of 20 changes 5-13 % on the default city and saves
#: 2.5-4x the iterations; a far basis can cost more than a cold solve with presolve)
WARM_MAX_CHANGE = 0.3
#: bases kept for warm starts (the most recent flights solved)
KEEP_BASES = 6


@dataclass
class ScorerSolution:
    """One solve: ``t`` eq. (10) (Mbit/s per vehicle), ``pair_dual`` |dual| of the max-min
    rows (Σ = 1, the pair weights w), ``mubar`` μ̄ of every servable pair at the LP's
    shares, ``status``, ``seconds``, ``iterations`` (simplex), ``warm`` (started from a
    known basis)."""

    t: float
    pair_dual: np.ndarray | None
    mubar: np.ndarray | None
    status: str
    seconds: float
    iterations: int
    warm: bool
    cells: int = 0


@dataclass
class _Base:
    cells: np.ndarray  # int64 cell codes k*Z + z of the LP (sorted)
    cap: np.ndarray  # (K, Z) capacity the basis was found for
    share_key: np.ndarray  # int64 keys of the share columns (in LP order)
    col_status: np.ndarray
    row_status: np.ndarray


class WarmScorer:
    """The running-sum allocation LP of one instance, solved per flights (module docstring).

    ``solve(cap)``: eq. (10) for the capacity min(1, c(k,z)) (float (K, Z)), warm from the
    basis of the kept flights closest to ``cap`` (fewest cells with a different capacity)."""

    def __init__(self, inst: Instance, *, threads: int | None = None, unit: float | None = None,
                 form: str = "window") -> None:
        self.inst, self.threads = inst, threads
        A_, K, Z, H = inst.n_areas, inst.steps, inst.n_zones, inst.window_steps
        self.K, self.Z = K, Z
        srv = inst.servable()
        self.pair_a, self.pair_k = np.nonzero(srv)
        area_ok = np.asarray(srv.any(axis=1), dtype=bool)
        has = (inst.N > 0) & area_ok[:, None]
        self.ev_a, self.ev_k = np.nonzero(has)  # sorted by area, then step
        nE = len(self.ev_a)
        self.ev_id = np.full((A_, K), -1, dtype=np.int64)
        self.ev_id[self.ev_a, self.ev_k] = np.arange(nE)
        last = np.maximum.accumulate(np.where(has, self.ev_id, -1), axis=1)
        pa, pk = self.pair_a, self.pair_k
        self.hi_e = last[pa, pk]
        self.lo_e = np.where(pk - H >= 0, last[pa, np.maximum(pk - H, 0)], -1)
        self.n_win = window_counts(inst.N, H)[pa, pk].astype(float)
        if form not in FORMS:
            raise ValueError(f"unknown form {form!r}; expected one of {FORMS}")
        self.form = form
        # window form: (pair, event) for every event h in [k−H+1, k] of each pair (a,k)
        ps, es = [], []
        for j in range(H if form == "window" else 0):  # H vectorised passes
            h = pk - j
            ok = h >= 0
            e = np.full(len(pa), -1, dtype=np.int64)
            e[ok] = self.ev_id[pa[ok], h[ok]]
            hit = np.flatnonzero(e >= 0)
            ps.append(hit)
            es.append(e[hit])
        self.win_p = np.concatenate(ps) if ps else np.zeros(0, np.int64)
        self.win_e = np.concatenate(es) if es else np.zeros(0, np.int64)
        # the zones that can serve each area (T > 0), areas with a servable pair only
        Tpos = sp.csc_matrix((inst.T_mbps > 0) & area_ok[:, None])
        self._zone_ptr, self._zone_area = Tpos.indptr, Tpos.indices.astype(np.int64)
        self.unit = unit
        self._bases: list[_Base] = []
        self.solves = 0
        self.warm_solves = 0
        self.warm_max_change = WARM_MAX_CHANGE

    @property
    def n_pairs(self) -> int:
        return int(len(self.pair_a))

    # ------------------------------------------------------------------ the LP
    def _shares(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s_a, s_k, s_z) of the cells (codes k*Z + z): T(a,z) > 0, N(a,k) > 0."""
        k, z = cells // self.Z, cells % self.Z
        deg = self._zone_ptr[z + 1] - self._zone_ptr[z]
        rep = np.repeat(np.arange(len(cells)), deg)
        start = np.repeat(self._zone_ptr[z], deg)
        off = np.arange(len(rep)) - np.repeat(np.cumsum(deg) - deg, deg)
        a = self._zone_area[start + off]
        kk, zz = k[rep], z[rep]
        ok = self.inst.N[a, kk] > 0
        a, kk, zz = a[ok], kk[ok], zz[ok]
        order = np.argsort((a * self.K + kk) * self.Z + zz, kind="stable")  # by share key
        return a[order], kk[order], zz[order]

    def _default_unit(self, s_a: np.ndarray, s_k: np.ndarray, s_z: np.ndarray, cap: np.ndarray) -> float:
        """The smallest positive μ̄ of the equal split (a feasible allocation): ≤ eq. (10)'s
        value at these flights when it is positive; 1 when there is none."""
        if not len(s_a):
            return 1.0
        key = s_k * self.Z + s_z
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        s = cap[s_k, s_z] / cnt[inv]
        mu = np.zeros(len(self.ev_a))
        np.add.at(mu, self.ev_id[s_a, s_k], self.inst.T_mbps[s_a, s_z] * s / self.inst.N[s_a, s_k])
        mub = self._mubar_of(self._running(mu) if self.form == "running" else mu)
        pos = mub[mub > 0]
        return float(pos.min()) if len(pos) else 1.0

    def _running(self, mu: np.ndarray) -> np.ndarray:
        """Y: the running sums of ``mu`` over each area's events."""
        c = np.cumsum(mu)
        first = np.ones(len(mu), dtype=bool)
        first[1:] = self.ev_a[1:] != self.ev_a[:-1]
        base = np.maximum.accumulate(np.where(first, np.arange(len(mu)), 0)) if len(mu) else np.zeros(0, np.int64)
        return c - (c[base] - mu[base])

    def _mubar_of(self, Y: np.ndarray) -> np.ndarray:
        """μ̄ of every servable pair from the Y columns of the form."""
        if self.form == "window":
            out = np.zeros(self.n_pairs)
            np.add.at(out, self.win_p, Y[self.win_e] / self.n_win[self.win_p])
            return out
        hi = np.where(self.hi_e >= 0, Y[np.maximum(self.hi_e, 0)], 0.0) if len(Y) else np.zeros(self.n_pairs)
        lo = np.where(self.lo_e >= 0, Y[np.maximum(self.lo_e, 0)], 0.0) if len(Y) else np.zeros(self.n_pairs)
        return np.divide(hi - lo, self.n_win, out=np.zeros(self.n_pairs), where=self.n_win > 0)

    def _matrix(self, s_a: np.ndarray, s_k: np.ndarray, s_z: np.ndarray, cells: np.ndarray
                ) -> tuple[sp.csc_matrix, int, int]:
        """The scaled constraint matrix: rows maxmin | chain | shares, columns t | Y | s."""
        u = float(self.unit or 1.0)
        nP, nE, nS, nC = self.n_pairs, len(self.ev_a), len(s_a), len(cells)
        y0, s0 = 1, 1 + nE
        rows, cols, vals = [], [], []
        p = np.arange(nP)
        # (9)-(10): (Y(hi) − Y(lo))/n − t ≥ 0 (structural zero: hi = lo, only −t)
        rows.append(p)
        cols.append(np.zeros(nP, np.int64))
        vals.append(-np.ones(nP))
        e = np.arange(nE)
        if self.form == "running":
            m_hi = (self.hi_e >= 0) & (self.hi_e != self.lo_e)
            m_lo = (self.lo_e >= 0) & (self.hi_e != self.lo_e)
            rows += [p[m_hi], p[m_lo]]
            cols += [y0 + self.hi_e[m_hi], y0 + self.lo_e[m_lo]]
            vals += [1.0 / self.n_win[m_hi], -1.0 / self.n_win[m_lo]]
            # (8) chained: Y(e) − Y(e⁻) − Σ_z T·s/N = 0
            not_first = np.zeros(nE, dtype=bool)
            not_first[1:] = self.ev_a[1:] == self.ev_a[:-1]
        else:  # Σ_{events h of the window} μ(h)/n − t ≥ 0; (8): Y(e) = μ(e)
            rows.append(self.win_p)
            cols.append(y0 + self.win_e)
            vals.append(1.0 / self.n_win[self.win_p])
            not_first = np.zeros(nE, bool)
        rows += [nP + e, nP + e[not_first], nP + self.ev_id[s_a, s_k]]
        cols += [y0 + e, y0 + e[not_first] - 1, s0 + np.arange(nS)]
        vals += [np.ones(nE), -np.ones(int(not_first.sum())),
                 -self.inst.T_mbps[s_a, s_z] / (self.inst.N[s_a, s_k] * u)]
        # (6)-(7): Σ_a s(a,k,z) ≤ min(1, c(k,z))
        rows += [nP + nE + np.searchsorted(cells, s_k * self.Z + s_z)]
        cols += [s0 + np.arange(nS)]
        vals += [np.ones(nS)]
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(nP + nE + nC, 1 + nE + nS))
        return A, y0, s0

    # ------------------------------------------------------------------ solving
    def _closest(self, cap: np.ndarray) -> _Base | None:
        """The kept basis whose flights' capacity differs from ``cap`` in the fewest cells,
        if at most ``warm_max_change`` (default :data:`WARM_MAX_CHANGE`) of the cells covered now differ (else None)."""
        if not self._bases:
            return None
        diff = [int(np.count_nonzero(b.cap != cap)) for b in self._bases]
        i = int(np.argmin(diff))
        if diff[i] > self.warm_max_change * max(int(np.count_nonzero(cap)), 1):
            return None
        return self._bases[i]

    def solve(self, cap: np.ndarray, *, time_limit_s: float | None = None, warm: bool = True) -> ScorerSolution:
        """Eq. (10) at capacity ``cap`` (module docstring); ``warm=False``: a cold solve."""
        cap = np.asarray(cap, dtype=float)
        t0 = time.perf_counter()
        base = self._closest(cap) if warm else None
        now = np.flatnonzero(cap.ravel() > 0)
        cells = now if base is None else np.union1d(now, base.cells)
        s_a, s_k, s_z = self._shares(cells)
        if self.unit is None:
            self.unit = self._default_unit(s_a, s_k, s_z, cap)
        A, y0, s0 = self._matrix(s_a, s_k, s_z, cells)
        nP, nE = self.n_pairs, len(self.ev_a)
        m, n = A.shape
        cost = np.zeros(n)
        cost[0] = 1.0
        col_lo, col_hi = np.zeros(n), np.full(n, np.inf)
        cell_cap = cap.ravel()[cells]
        col_hi[s0:] = np.where(cap[s_k, s_z] > 0, 1.0, 0.0)
        if nP == 0:
            col_hi[0] = 0.0
        row_lo = np.r_[np.zeros(nP + nE), np.full(len(cells), -np.inf)]
        row_hi = np.r_[np.full(nP, np.inf), np.zeros(nE), cell_cap]
        h = self._new_highs()
        highs.set_time_limit(h, time_limit_s)
        h.passModel(highs.highs_lp(cost, A, row_lo, row_hi, col_lo, col_hi))
        key = (s_a * self.K + s_k) * self.Z + s_z
        used_warm = False
        if base is not None:
            used_warm = self._set_basis(h, base, key, cells, m, n, s0)
        r = highs.run(h, is_mip=False)
        if r.status not in ("Optimal", "Time limit reached"):
            # numerical trouble at TOLERANCES (the leximin levels met "Unknown" there):
            # HiGHS' defaults, cold, in the time left
            for name in TOLERANCES:
                h.setOptionValue(name, 1e-7)
            h.clearSolver()
            h.setOptionValue("presolve", "choose")
            left = None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - t0), 0.01)
            highs.set_time_limit(h, left)
            r = highs.run(h, is_mip=False)
        self.solves += 1
        self.warm_solves += int(used_warm)
        sol = ScorerSolution(t=float("nan"), pair_dual=None, mubar=None, status=r.status,
                             seconds=0.0, iterations=int(r.iterations.get("simplex", 0)), warm=used_warm,
                             cells=int(len(now)))
        if r.x is not None and r.status == "Optimal":
            u = float(self.unit)
            sol.t = max(0.0, float(r.x[0]) * u)
            sol.mubar = self._mubar_of(r.x[y0:s0] * u)
            if r.row_dual is not None:
                sol.pair_dual = np.abs(r.row_dual[:nP])
            self._keep(h, cells, cap, key)
        sol.seconds = time.perf_counter() - t0
        return sol

    def _new_highs(self) -> highspy.Highs:
        h = highs.new_highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("solver", "simplex")
        h.setOptionValue("simplex_strategy", 1)
        if self.threads is not None:
            h.setOptionValue("threads", int(self.threads))
        for name, value in TOLERANCES.items():
            h.setOptionValue(name, value)
        return h

    def _set_basis(self, h: highspy.Highs, base: _Base, key: np.ndarray, cells: np.ndarray,
                   m: int, n: int, s0: int) -> bool:
        """Map ``base``'s basis onto the LP loaded in ``h`` (module docstring, warm start)."""
        lower, basic = highspy.HighsBasisStatus.kLower, highspy.HighsBasisStatus.kBasic
        fixed_rows = m - len(cells)
        col = np.full(n, lower, dtype=object)
        col[:s0] = base.col_status[:s0]
        found, pos = _lookup(base.share_key, key)
        col[s0:][found] = base.col_status[s0:][pos[found]]
        row = np.full(m, basic, dtype=object)
        row[:fixed_rows] = base.row_status[:fixed_rows]
        cfound, cpos = _lookup(base.cells, cells)
        row[fixed_rows:][cfound] = base.row_status[fixed_rows:][cpos[cfound]]
        if int(np.sum(col == basic) + np.sum(row == basic)) != m:
            return False  # not a square basis (should not happen): solve cold
        b = highspy.HighsBasis()
        b.col_status = list(col)
        b.row_status = list(row)
        b.valid = True
        h.setOptionValue("presolve", "off")
        return h.setBasis(b) == highspy.HighsStatus.kOk

    def _keep(self, h: highspy.Highs, cells: np.ndarray, cap: np.ndarray, key: np.ndarray) -> None:
        b = h.getBasis()
        self._bases.append(_Base(cells=cells, cap=cap.copy(), share_key=key,
                                 col_status=np.array(b.col_status, dtype=object),
                                 row_status=np.array(b.row_status, dtype=object)))
        del self._bases[:-KEEP_BASES]


def _lookup(sorted_keys: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(found, position): where each of ``keys`` sits in ``sorted_keys`` (found: present)."""
    if not len(sorted_keys):
        return np.zeros(len(keys), dtype=bool), np.zeros(len(keys), dtype=np.int64)
    pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[pos] == keys, pos


__all__ = ["ScorerSolution", "WarmScorer"]
