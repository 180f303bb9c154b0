"""The spectrum-allocation LP on fixed flights, compact and well conditioned.

With the flights fixed, zone z hands out min(1, c(k,z)) of spectrum at step k (eqs. 6-7
summed over the UAVs) and the shares s(a,k,z) ≥ 0 determine μ(a,k) (eq. 8) and μ̄(a,k)
(eq. 9).  This builder writes the same LP as
:func:`~pipeline.planning.flow_model.build_model` with ``fixed_capacity``, in a form
made for the allocation stages that solve it many times
(:mod:`~pipeline.planning.leximin`):

* columns ``s`` (one per (a,k,z) with N(a,k) > 0, T(a,z) > 0, z covered at k, a in the
  objective; sorted by area, step, zone), ``y`` (the area's throughput Σ_z T·s at each
  *event*, an (a,k) that carries a share column), ``t``;
* rows :data:`~pipeline.planning.flow_model.ROW_SHARES` (Σ_a s(a,k,z) ≤ min(1, c(k,z)),
  eqs. 6-7), :data:`~pipeline.planning.flow_model.ROW_MU` (y(a,k) − Σ_z T(a,z)·s(a,k,z)
  = 0: μ(a,k) = y(a,k)/N(a,k), eq. 8) and :data:`~pipeline.planning.flow_model.ROW_MAXMIN`
  (Σ_{events h of the window} y(a,h) / (N(a,h)·n(a,k)) − t ≥ 0 on every servable (a,k):
  eqs. 9-10, n the window's steps with vehicles, the contract's mean; at most H terms).

Why not running sums: chained over an area's steps, their equality residuals add up, and
after a few leximin levels the fixed rows were infeasible by more than HiGHS' tolerance
(measured on the default city's baseline flights); here each μ̄ row reads at most H
throughputs.  Size there: 7.1k rows, 17k columns, 58k nonzeros, against 25.9k rows and
35.8k columns for running sums over every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from pipeline.errors import InstanceError
from pipeline.planning.flow_model import ROW_MAXMIN, ROW_MU, ROW_SHARES, RowBlocks
from pipeline.planning.instance import Allocation, Instance, Plan, window_counts


@dataclass
class AllocationLp:
    """``max c·x, row_lo ≤ A x ≤ row_hi, col_lo ≤ x ≤ col_hi`` (module docstring).

    ``cols``/``rows``: block name → (first, stop); ``s_a, s_k, s_z, s_T`` the share
    columns; ``pair_a, pair_k`` the servable pairs in the order of the max-min rows;
    ``capacity`` min(1, c(k,z)), float (K, Z)."""

    A: sp.csc_matrix
    c: np.ndarray
    row_lo: np.ndarray
    row_hi: np.ndarray
    col_lo: np.ndarray
    col_hi: np.ndarray
    cols: dict[str, tuple[int, int]]
    rows: dict[str, tuple[int, int]]
    s_a: np.ndarray
    s_k: np.ndarray
    s_z: np.ndarray
    s_T: np.ndarray
    pair_a: np.ndarray
    pair_k: np.ndarray
    capacity: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def t_col(self) -> int:
        return self.cols["t"][0]

    @property
    def n_pairs(self) -> int:
        return int(len(self.pair_a))

    @property
    def size(self) -> dict[str, int]:
        return {"rows": int(self.A.shape[0]), "cols": int(self.A.shape[1]), "nnz": int(self.A.nnz),
                "share_vars": int(len(self.s_a)), "servable_pairs": self.n_pairs}

    def block(self, x: np.ndarray, name: str) -> np.ndarray:
        lo, hi = self.cols[name]
        return x[lo:hi]

    def row_block(self, y: np.ndarray, name: str) -> np.ndarray:
        lo, hi = self.rows[name]
        return y[lo:hi]

    # ---------------------------------------------------------------- solutions
    def shares(self, x: np.ndarray) -> Allocation:
        """The allocation of a solution: shares > 1e-9, scaled down where a (k,z) sum
        exceeds its capacity by solver tolerance."""
        s = self.feasible_shares(x)
        keep = s > 1e-9
        return Allocation(step=self.s_k[keep].astype(np.int32), zone=self.s_z[keep].astype(np.int32),
                          area=self.s_a[keep].astype(np.int32), share=s[keep].astype(np.float64))

    def feasible_shares(self, x: np.ndarray) -> np.ndarray:
        """The share block of ``x`` clipped to [0, 1] and scaled so that every (k,z) sum
        is within its capacity (one value per share column)."""
        s = np.clip(self.block(x, "s"), 0.0, 1.0)
        if len(s):
            tot = np.zeros(self.capacity.shape)
            np.add.at(tot, (self.s_k, self.s_z), s)
            scale = np.where(tot > self.capacity, self.capacity / np.maximum(tot, 1e-300), 1.0)
            s = s * scale[self.s_k, self.s_z]
        return s

    def exact_point(self, s: np.ndarray) -> np.ndarray:
        """The column values of shares ``s`` with y recomputed exactly (eq. 8), t = 0."""
        x = np.zeros(self.A.shape[1])
        x[: len(s)] = s
        y = np.zeros(self.info["events"])
        np.add.at(y, self.info["share_event"], self.s_T * s)
        lo, hi = self.cols["y"]
        x[lo:hi] = y
        return x

    def pair_mubar(self, x: np.ndarray) -> np.ndarray:
        """μ̄ of every servable pair (max-min row order) at the column values ``x``."""
        lo, hi = self.rows[ROW_MAXMIN]
        xs = np.array(x, dtype=float)
        xs[self.t_col] = 0.0
        return np.asarray(self.A[lo:hi] @ xs)

    def equal_split_shares(self) -> np.ndarray:
        """Each covered (k,z)'s spectrum split equally over its share columns (feasible)."""
        if not len(self.s_a):
            return np.zeros(0)
        key = self.s_k * self.capacity.shape[1] + self.s_z
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        return self.capacity[self.s_k, self.s_z] / cnt[inv]

    def equal_split(self) -> Allocation:
        """:meth:`equal_split_shares` as an allocation (the fallback when no LP finished)."""
        return self.shares(self.exact_point(self.equal_split_shares()))

    def structural_zeros(self) -> np.ndarray:
        """bool per servable pair: no share column in its window (μ̄ = 0 on these flights)."""
        return self.info["no_share_in_window"]


def plan_capacity(instance: Instance, plan: Plan) -> np.ndarray:
    """min(1, c(k,z)) of ``plan`` (float (K, Z)); raises :class:`InstanceError` when the
    plan's steps or zones do not match the instance."""
    K, Z = instance.steps, instance.n_zones
    if plan.steps != K:
        raise InstanceError(f"plan has {plan.steps} steps, instance K = {K}", field="plan.action")
    if plan.action.size and (plan.zone.min() < 0 or plan.zone.max() >= Z):
        raise InstanceError(f"plan names a zone outside 0..{Z - 1}", field="plan.zone_id")
    return np.minimum(1.0, plan.coverage_count(Z).astype(float))


def _share_columns(instance: Instance, capacity: np.ndarray, served_area: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s_a, s_k, s_z) sorted by (area, step, zone)."""
    N, T = instance.N, instance.T_mbps
    pa, pz = np.nonzero((T > 0) & served_area[:, None])
    parts = []
    for k in range(instance.steps):  # one vectorised pass per step
        ok = (N[pa, k] > 0) & (capacity[k, pz] > 0)
        parts.append(np.column_stack([pa[ok], np.full(int(ok.sum()), k), pz[ok]]))
    cols = np.concatenate(parts).astype(np.int64) if parts else np.zeros((0, 3), np.int64)
    cols = cols[np.lexsort((cols[:, 2], cols[:, 1], cols[:, 0]))]
    return cols[:, 0], cols[:, 1], cols[:, 2]


def _window_terms(ev_id: np.ndarray, pair_a: np.ndarray, pair_k: np.ndarray, H: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(pair index, event index) for every event h in [k−H+1, k] of each pair (a,k)."""
    ps, es = [], []
    for j in range(H):  # H vectorised passes
        h = pair_k - j
        ok = h >= 0
        e = np.full(len(pair_a), -1, dtype=np.int64)
        e[ok] = ev_id[pair_a[ok], h[ok]]
        hit = np.flatnonzero(e >= 0)
        ps.append(hit)
        es.append(e[hit])
    cat = lambda parts: np.concatenate(parts) if parts else np.zeros(0, np.int64)  # noqa: E731
    return cat(ps), cat(es)


@dataclass
class LpStart:
    """An optimal point of one allocation LP, to start another solve of the same LP from.

    ``x`` the columns, ``row_dual`` and ``col_dual`` HiGHS' duals (unscaled, the LP as
    :func:`build_allocation_lp` wrote it), e.g. the eq. (10) LP the local search's scorer
    solved for the flights the allocation stage now gets
    (:class:`~pipeline.planning.local_search.PlanScorer`): the leximin levels then begin
    with a crossover from this point to an optimal basis instead of a cold solve
    (:func:`~pipeline.planning.leximin.leximin_shares_warm`; measured on the stay flights
    of ``late-decay:0``: crossover 5.0 s and 0 simplex iterations where the interior
    point took 22 s; of the default city 0.4 s where the dual simplex took 8.9 s).
    ``source`` says where it came from (reports)."""

    lp: AllocationLp
    x: np.ndarray
    row_dual: np.ndarray
    col_dual: np.ndarray
    source: str = ""
    seconds: float = 0.0  # what that LP took: the next LP of this size is expected to take as long

    def fits(self, other: AllocationLp) -> bool:
        """Whether ``other`` is the LP this point solves (same data, entry by entry): the
        planner's scorer builds it on the instance cut after its last servable step, the
        allocation stage on the whole horizon; only where the two agree is the point used."""
        a = self.lp
        if other is a:
            return True
        if a.A.shape != other.A.shape or a.A.nnz != other.A.nnz or a.cols != other.cols or a.rows != other.rows:
            return False
        arrays = ("c", "row_lo", "row_hi", "col_lo", "col_hi", "s_a", "s_k", "s_z", "pair_a", "pair_k")
        if not all(np.array_equal(getattr(a, n), getattr(other, n)) for n in arrays):
            return False
        if len(self.x) != a.A.shape[1] or len(self.row_dual) != a.A.shape[0] or len(self.col_dual) != a.A.shape[1]:
            return False
        return (sp.csc_matrix(a.A) != sp.csc_matrix(other.A)).nnz == 0


def build_allocation_lp(instance: Instance, capacity: np.ndarray) -> AllocationLp:
    """The compact allocation LP for capacity min(1, c(k,z)) (module docstring)."""
    A_, K, Z, H = instance.n_areas, instance.steps, instance.n_zones, instance.window_steps
    capacity = np.asarray(capacity, dtype=float)
    if capacity.shape != (K, Z):
        raise InstanceError(f"capacity has shape {capacity.shape}, expected {(K, Z)}", field="capacity")
    N = instance.N
    servable = instance.servable()
    pair_a, pair_k = np.nonzero(servable)
    s_a, s_k, s_z = _share_columns(instance, capacity, np.asarray(servable.any(axis=1)))
    s_T = instance.T_mbps[s_a, s_z]
    nS = len(s_a)
    is_event = np.zeros((A_, K), dtype=bool)
    is_event[s_a, s_k] = True
    ev_a, ev_k = np.nonzero(is_event)
    nE = len(ev_a)
    ev_id = np.full((A_, K), -1, dtype=np.int64)
    ev_id[ev_a, ev_k] = np.arange(nE)
    share_event = ev_id[s_a, s_k]
    cols = {"s": (0, nS), "y": (nS, nS + nE), "t": (nS + nE, nS + nE + 1)}
    t_col = nS + nE
    rb = RowBlocks()
    # eqs. (6)-(7): Σ_a s(a,k,z) ≤ min(1, c(k,z)) for every (k,z) with a share column
    kz = s_k * Z + s_z
    kz_u, kz_row = np.unique(kz, return_inverse=True)
    r0 = rb.block(ROW_SHARES, len(kz_u), -np.inf, capacity[kz_u // Z, kz_u % Z])
    rb.add(r0 + kz_row, np.arange(nS), np.ones(nS))
    # eq. (8): y(a,k) − Σ_z T(a,z)·s(a,k,z) = 0 (μ = y/N)
    r0 = rb.block(ROW_MU, nE, 0.0, 0.0)
    rb.add(r0 + np.arange(nE), nS + np.arange(nE), np.ones(nE))
    rb.add(r0 + share_event, np.arange(nS), -s_T)
    # eqs. (9)-(10): Σ_{events h in the window} y(a,h)/(N(a,h)·n(a,k)) − t ≥ 0
    nP = len(pair_a)
    r0 = rb.block(ROW_MAXMIN, nP, 0.0, np.inf)
    p_i, e_i = _window_terms(ev_id, pair_a, pair_k, H)
    n_win = window_counts(N, H)[pair_a, pair_k].astype(float)
    rb.add(r0 + p_i, nS + e_i, 1.0 / (N[ev_a[e_i], ev_k[e_i]] * n_win[p_i]))
    rb.add(r0 + np.arange(nP), np.full(nP, t_col), -np.ones(nP))
    has_term = np.zeros(nP, dtype=bool)
    has_term[p_i] = True
    n_cols = t_col + 1
    col_lo = np.zeros(n_cols)
    col_hi = np.full(n_cols, np.inf)
    col_hi[:nS] = 1.0
    if nP == 0:
        col_hi[t_col] = 0.0  # nothing servable: objective 0 by convention
    c = np.zeros(n_cols)
    c[t_col] = 1.0
    return AllocationLp(
        A=rb.matrix(n_cols), c=c, row_lo=rb.row_lo, row_hi=rb.row_hi, col_lo=col_lo, col_hi=col_hi,
        cols=cols, rows=dict(rb.blocks), s_a=s_a, s_k=s_k, s_z=s_z, s_T=s_T, pair_a=pair_a,
        pair_k=pair_k, capacity=capacity,
        info={"no_share_in_window": ~has_term, "events": nE, "share_event": share_event},
    )
