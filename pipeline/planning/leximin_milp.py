"""Exact leximin over flights *and* allocation: ordered-sum MILPs, a few per level.

Over plans the feasible μ̄ vectors form a non-convex set (the flights are integral), so
the progressive filling of :mod:`pipeline.planning.leximin` (fix the pairs that cannot
rise, raise the others) does not apply: at a level it can happen that *every* pair can
rise above the level in some plan, but not all of them in one plan; which pair stays at
the level is not determined.  The leximin order is about the sorted vector θ (the μ̄ of
the servable pairs, ascending), so this module maximises θ itself, index by index, with
the ordered sums S_m(μ̄) = θ_1 + ... + θ_m written as Ogryczak's linear program [1, 2]

    S_m(μ̄) = max_{u, d}  m·u − Σ_p d_p    s.t.  d_p ≥ u − μ̄_p,  d_p ≥ 0,      (O)

which is exact for any fixed vector μ̄, hence inside the MILP of eqs. (1)-(10)
(:func:`pipeline.planning.flow_model.build_model`, integral arcs; t is not used).

**Levels.**  Let θ* be the leximin-optimal vector, v_1 < v_2 < ... its distinct values
and c_ℓ their multiplicities, M_ℓ = c_1 + ... + c_ℓ.

* C_ℓ, the constraint of level ℓ: θ_{M_{ℓ−1}+1}(μ̄) ≥ v_ℓ, i.e. *at least n − M_{ℓ−1}
  pairs have μ̄ ≥ v_ℓ* (binaries z_{ℓ,p}: μ̄_p ≥ v_ℓ·z_{ℓ,p}, Σ_p z_{ℓ,p} ≥ n − M_{ℓ−1};
  for ℓ = 1 simply μ̄_p ≥ v_1).  Plans meeting C_1..C_ℓ are pointwise ≥ θ* on its first
  M_ℓ entries, hence equal there (θ* is leximin-optimal).  A pointwise constraint and
  not Ogryczak's S_{M+1} ≥ S*_{M+1}: the sum form lets the earlier entries give way by
  its tolerance together and lift the next one (measured: spurious levels 2e-6 apart,
  then infeasible MILPs).
* The value: v_ℓ = max θ_{M+1} subject to C_1..C_{ℓ−1} (M = M_{ℓ−1}), solved as max
  S_{M+1} (the first M entries are fixed, so both have the same maximisers) and read as
  the optimal plan's own θ_{M+1}; for ℓ = 1 this is eq. (10): max min μ̄.
* The multiplicity: with h(c) = max θ_{M+c+1} subject to C_1..C_ℓ (solved as max
  S_{M+c+1}), h(c) = v_ℓ for c < c_ℓ (every such plan has θ_{M+1..M+c+1} = v_ℓ) and
  h(c) > v_ℓ for c ≥ c_ℓ (the plan with θ_{M+c_ℓ+1} > v_ℓ is a witness), so c_ℓ is found
  by bisection; any solution met on the way has at most its own count of entries at v_ℓ,
  an upper end for the bisection.  Then v_{ℓ+1} = h(c_ℓ).

Each level costs 1 + ⌈log₂ c⌉ MILPs at most (the value of the next level comes with the
bisection).  Each MILP is solved to ``mip_gap``; a level's ``bound`` is the MILP's dual
bound on θ_{M+1} *given* the earlier levels (on level 1: a bound on eq. (10) over all
plans).  A level is decided when its MILPs are optimal; when the time is up the plan of
the last MILP is kept (its first M entries are the leximin-optimal ones).

μ̄ is scaled by ``unit`` (level 1's value once known; before, :func:`_unit`) so that
the solver's absolute tolerances are relative to the levels; HiGHS' absolute MIP gap is
tightened (:data:`MILP_OPTIONS`) and each MILP's plan is re-solved as an LP with its
flights fixed (the plan's own μ̄ to ~1e-10).  Decisions use :data:`LEVEL_RTOL`: h(c) >
v·(1 + LEVEL_RTOL) + LEVEL_ATOL·unit; values closer than that are one level.

For small instances only (tests and studies): the MILPs grow by n binaries per level
and the flow MILP itself is the size of the exact strategy's.

References
----------
[1] W. Ogryczak, T. Śliwiński, "On solving linear programs with the ordered weighted
    averaging objective", European J. Operational Research 148 (2003).
[2] W. Ogryczak, M. Pióro, A. Tomaszewski, "Telecommunications network design and
    max-min optimization problem", J. Telecommunications and Information Technology
    4/2005 (lexicographic max-min by ordered sums).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from pipeline.planning import highs
from pipeline.planning.flow_model import ROW_MAXMIN, FlowModel, build_model
from pipeline.planning.instance import Instance

#: two θ values closer than this (relative) are one level
LEVEL_RTOL = 1e-7
#: ... or closer than this times the scale ``unit``
LEVEL_ATOL = 1e-9
#: a level's constraint counts the pairs with μ̄ ≥ v·(1 − RHS_RTOL) (the solver's room)
RHS_RTOL = 1e-9


@dataclass
class OrderedRun:
    """What :func:`ordered_leximin` computed.

    ``x``: the column values (of :attr:`model`) of the last MILP's plan; ``levels``: one
    dict per decided level (``level``, ``value`` v_ℓ, ``bound`` (the MILP's dual bound on
    it given the earlier levels), ``pairs`` c_ℓ, ``rule`` ``"ordered-milp"``, ``milps``,
    ``seconds``); ``theta``: the sorted μ̄ of the plan ``x``; ``complete``: every entry
    of θ decided; ``milps``: MILPs solved."""

    model: FlowModel
    x: np.ndarray | None
    levels: list[dict] = field(default_factory=list)
    theta: np.ndarray | None = None
    complete: bool = False
    milps: int = 0
    status: str = "not run"
    seconds: float = 0.0


class _Ordered:
    """The flow MILP with the objective's copy of (O) and the levels' count constraints."""

    def __init__(self, model: FlowModel, unit: float) -> None:
        self.model = model
        self.unit = unit
        r0, r1 = model.rows[ROW_MAXMIN]
        t = model.t_col
        mub = sp.csr_matrix(model.A[r0:r1])
        keep = np.ones(model.A.shape[1], dtype=bool)
        keep[t] = False
        self.mub_mbps = sp.csr_matrix(mub.multiply(keep[None, :].astype(float)))  # μ̄, t dropped
        self.n = r1 - r0
        self.levels: list[tuple[int, float]] = []  # (M, v): at least n − M pairs have μ̄ ≥ v
        self.milps = 0

    def pair_mubar(self, x: np.ndarray) -> np.ndarray:
        """μ̄ of every servable pair at x (Mbit/s per vehicle)."""
        return np.asarray(self.mub_mbps @ x)

    def solve(self, m: int, time_limit_s: float | None, mip_gap: float) -> highs.HighsResult:
        """max S_m(μ̄) subject to the flow MILP and every level's count constraint.

        Columns: the flow model's (t fixed at 0), the objective's copy of (O) (u, d_1..d_n),
        then per level ℓ with M_{ℓ−1} > 0 the binaries z_{ℓ,p} (pair p counted ≥ v_ℓ).
        Rows: the flow model's; μ̄_p − u + d_p ≥ 0; per level μ̄_p ≥ v_ℓ·z_{ℓ,p} and Σ_p
        z_{ℓ,p} ≥ n − M_{ℓ−1} (no binaries for M = 0: μ̄_p ≥ v_1).  μ̄ in units of ``unit``."""
        fm = self.model
        n, n_base = self.n, fm.A.shape[1]
        counted = [(M, v) for M, v in self.levels if M > 0]
        n_cols = n_base + (n + 1) + n * len(counted)
        pad = n_cols - n_base
        mub = sp.hstack([self.mub_mbps / self.unit, sp.csr_matrix((n, pad))], format="csr")
        eye = np.arange(n)
        rows = [sp.hstack([fm.A, sp.csc_matrix((fm.A.shape[0], pad))], format="csr")]
        lo, hi = [fm.row_lo], [fm.row_hi]
        u_o = n_base
        rows.append(mub + sp.csr_matrix((np.r_[-np.ones(n), np.ones(n)], (np.r_[eye, eye],
                                         np.r_[np.full(n, u_o), u_o + 1 + eye])), shape=(n, n_cols)))
        lo.append(np.zeros(n))
        hi.append(np.full(n, np.inf))
        for M, v in self.levels:
            if M == 0:
                rows.append(mub)
                lo.append(np.full(n, v / self.unit))
                hi.append(np.full(n, np.inf))
        for i, (M, v) in enumerate(counted):
            z0 = n_base + n + 1 + i * n
            rows.append(mub + sp.csr_matrix((np.full(n, -v / self.unit), (eye, z0 + eye)), shape=(n, n_cols)))
            lo.append(np.zeros(n))
            hi.append(np.full(n, np.inf))
            rows.append(sp.csr_matrix((np.ones(n), (np.zeros(n, np.int64), z0 + eye)), shape=(1, n_cols)))
            lo.append(np.array([float(n - M)]))
            hi.append(np.array([np.inf]))
        c = np.zeros(n_cols)
        c[u_o] = float(m)
        c[u_o + 1 : u_o + 1 + n] = -1.0
        col_lo = np.r_[fm.col_lo, -np.inf, np.zeros(n), np.zeros(n * len(counted))]
        col_hi = np.r_[fm.col_hi, np.full(n + 1, np.inf), np.ones(n * len(counted))]
        col_lo[fm.t_col] = col_hi[fm.t_col] = 0.0  # t is not used
        integ = np.r_[np.asarray(fm.integrality, dtype=bool), np.zeros(n + 1, dtype=bool),
                      np.ones(n * len(counted), dtype=bool)]
        self.milps += 1
        A = sp.vstack(rows, format="csc")
        row_lo, row_hi = np.concatenate(lo), np.concatenate(hi)
        r = _solve_milp(c, A, row_lo, row_hi, col_lo, col_hi, integ, time_limit_s, mip_gap)
        if r.x is not None:
            self._polish(r, c, A, row_lo, row_hi, col_lo, col_hi, integ)
            r.x = r.x[:n_base]
        r.objective, r.dual_bound = r.objective * self.unit, r.dual_bound * self.unit  # Mbit/s per vehicle
        return r

    def _polish(self, r: highs.HighsResult, c: np.ndarray, A: sp.csc_matrix, row_lo: np.ndarray,
                row_hi: np.ndarray, col_lo: np.ndarray, col_hi: np.ndarray, integ: np.ndarray) -> None:
        """Re-solve with the MILP's flights fixed, as an LP to tight tolerances: the plan's
        own S_m and shares to ~1e-10 (a MILP meets its rows only to 1e-6).  ``r.objective``
        and ``r.x`` become the LP's; ``r.dual_bound`` stays the MILP's."""
        assert r.x is not None
        lo, hi = col_lo.copy(), col_hi.copy()
        lo[integ] = hi[integ] = np.rint(r.x[integ])
        p = highs.solve(c, A, row_lo, row_hi, lo, hi, solver="simplex", primal_tol=1e-10, dual_tol=1e-10)
        if p.x is not None and p.status == "Optimal":
            r.x, r.objective = p.x, float(p.objective)


#: HiGHS options of the level MILPs: the default absolute gap (1e-6) is as large as the
#: differences between levels (μ̄ is in units of level 1); the feasibility tolerance is
#: left at 1e-6 (1e-7 and 1e-9 made HiGHS report feasible level MILPs infeasible)
MILP_OPTIONS = {"mip_abs_gap": 1e-10}


def _solve_milp(c: np.ndarray, A: sp.csc_matrix, row_lo: np.ndarray, row_hi: np.ndarray, col_lo: np.ndarray,
                col_hi: np.ndarray, integ: np.ndarray, time_limit_s: float | None, mip_gap: float
                ) -> highs.HighsResult:
    """One level MILP (maximise), with :data:`MILP_OPTIONS`."""
    lp = highs.highs_lp(c, A, row_lo, row_hi, col_lo, col_hi, integrality=integ)
    h = highs.new_highs()
    h.setOptionValue("output_flag", False)
    h.setOptionValue("mip_rel_gap", float(mip_gap))
    for name, value in MILP_OPTIONS.items():
        h.setOptionValue(name, value)
    if time_limit_s is not None:
        h.setOptionValue("time_limit", float(time_limit_s))
    h.passModel(lp)
    return highs.run(h, is_mip=True, size=(A.shape[0], A.shape[1], A.nnz))


def _unit(model: FlowModel, instance: Instance) -> float:
    """A scale for μ̄: the mean over servable pairs of Σ_z T(a,z)/N(a,k) (one full share
    of every zone), at least 1e-12."""
    srv = instance.servable()
    T, N = instance.T_mbps, instance.N
    tot = T.sum(axis=1)[:, None] / np.where(N > 0, N, np.inf)
    v = tot[srv]
    return float(max(v.mean(), 1e-12)) if len(v) else 1.0


def _count_at(theta: np.ndarray, M: int, v: float, tol: float) -> int:
    """How many of θ_{M+1}, θ_{M+2}, ... are at most v + tol."""
    return int(np.sum(theta[M:] <= v + tol))


def ordered_leximin(
    instance: Instance, *, time_limit_s: float | None = None, mip_gap: float = 1e-9,
    max_levels: int | None = None,
) -> OrderedRun:
    """The leximin-optimal sorted μ̄ over every plan, level by level (module docstring)."""
    t0 = time.perf_counter()
    model = build_model(instance, integral=True)
    unit = _unit(model, instance)
    oo = _Ordered(model, unit)
    run = OrderedRun(model=model, x=None)
    n = oo.n

    def left() -> float | None:
        return None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - t0), 0.01)

    def solved(m: int) -> tuple[highs.HighsResult, np.ndarray | None]:
        r = oo.solve(m, left(), mip_gap)
        if r.x is None:
            return r, None
        run.x = r.x
        return r, np.sort(oo.pair_mubar(r.x))

    if n == 0:
        run.complete, run.status, run.theta = True, "Optimal", np.zeros(0)
        r, _ = solved(1)
        run.milps, run.seconds = oo.milps, time.perf_counter() - t0
        return run
    r, theta = solved(1)
    M = 0  # entries of θ decided
    status = r.status
    while theta is not None and r.status == "Optimal":
        t_level = time.perf_counter()
        v = float(theta[M])  # the plan's own θ_{M+1} (its M smallest are θ*_1..θ*_M)
        bound = float(r.dual_bound) - float(theta[:M].sum())
        if not run.levels and v > 0:
            oo.unit = v  # the scale of every later MILP: level 1 at 1
        tol = LEVEL_RTOL * abs(v) + LEVEL_ATOL * oo.unit
        oo.levels.append((M, v * (1.0 - RHS_RTOL)))
        c, nxt, why = _multiplicity(oo, M, v, tol, theta, solved)
        if c is None:
            status = f"multiplicity search: {why}"
            oo.levels.pop()
            break
        run.levels.append({"level": len(run.levels) + 1, "value": v, "bound": max(bound, v), "pairs": c,
                           "rule": "ordered-milp", "milps": oo.milps, "seconds": time.perf_counter() - t_level})
        M += c
        if M >= n:
            run.complete, status = True, "Optimal"
            break
        if max_levels is not None and len(run.levels) >= max_levels:
            status = "max levels"
            break
        r, theta = nxt if nxt is not None else solved(M + 1)
        status = r.status
    if theta is None and run.x is not None:
        status = f"{status}: the last plan kept"
    run.theta = np.sort(oo.pair_mubar(run.x)) if run.x is not None else None
    run.status, run.milps, run.seconds = status, oo.milps, time.perf_counter() - t0
    return run


def _multiplicity(oo: _Ordered, M: int, v: float, tol: float, theta: np.ndarray, solved
                  ) -> tuple[int | None, tuple | None, str]:
    """(c_ℓ, the MILP result and θ of h(c_ℓ) when it was solved, "") by bisection on h(c) > v.

    h(c) is read as the optimal plan's own θ_{M+c+1} (the MILP maximised S_{M+c+1}; its
    first M+c entries are at the levels to the tolerance, so the objective and θ agree up
    to it, and a plan above v + tol is a witness).  ``theta``: the sorted μ̄ of a plan
    meeting the level's constraint (its count of entries at v is an upper end).
    (None, None, status) when a MILP ended without optimality."""
    n = oo.n
    lo, hi = 1, max(1, min(_count_at(theta, M, v, tol), n - M))
    known: dict[int, tuple] = {}
    while lo < hi:
        mid = (lo + hi) // 2
        r, th = solved(M + mid + 1)
        if th is None or r.status != "Optimal":
            return None, None, r.status
        if th[M + mid] > v + tol:
            known[mid] = (r, th)
            hi = max(lo, min(mid, _count_at(th, M, v, tol)))
        else:
            lo = mid + 1
    return hi, known.get(hi), ""
