"""α-fair spectrum allocation on fixed flights: max Σ_p u_α(μ̄_p), a conic program.

With the flights fixed, μ̄(a,k) (eq. 9) is linear in the shares s(a,k,z) of the
allocation LP (:mod:`pipeline.planning.allocation_lp`): μ̄ = W s, W = (window means of
eq. 9) · (T(a,z) of eq. 8).  The α-fair allocation [1] maximises

    Σ_p u_α(μ̄_p),  u_α(x) = x^(1−α)/(1−α)  (α ≠ 1),  u_1(x) = log x,

over the servable pairs p with a share column in their window, subject to eqs. (6)-(7)
(Σ_a s(a,k,z) ≤ min(1, c(k,z))).  α = 0 is the total of μ̄, α = 1 proportional
fairness, α → ∞ tends to max-min (eq. 10).  log and power are exponential / power
cones: Clarabel [2] through cvxpy.

Pairs with no share column in their window have μ̄ = 0 whatever the shares; they are
left out of the sum (their log would be −∞ for every allocation, so they decide
nothing) and counted in ``info["zero_pairs"]``.  μ̄ is scaled by a unit (the median
positive μ̄ of the equal split) before the solve: u_α(x/unit) is an affine function of
u_α(x), so the optimum is the same and Clarabel sees values of order 1.

References
----------
[1] J. Mo, J. Walrand, "Fair end-to-end window-based congestion control", IEEE/ACM
    Trans. Networking 8(5), 2000.
[2] P. Goulart, Y. Chen, "Clarabel: an interior-point solver for conic programs with
    quadratic objectives", arXiv:2405.12762, 2024.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from pipeline.planning.allocation import AllocationResult, min_avg_per_vehicle_mbps
from pipeline.planning.allocation_lp import AllocationLp, build_allocation_lp, plan_capacity
from pipeline.planning.flow_model import ROW_MAXMIN, ROW_SHARES
from pipeline.planning.instance import Instance, Plan

#: Clarabel's gap and feasibility tolerances (its defaults, 1e-8 on the gap, left μ̄ off by
#: 5e-6 relative on a two-area instance; 1e-10 brings it to ~1e-8)
CLARABEL_TOL = 1e-10


def alpha_utility(mubar: np.ndarray, alpha: float) -> float:
    """Σ_p u_α(μ̄_p), u_α(x) = x^(1−α)/(1−α), u_1(x) = log x [1] (−inf at 0 when α ≥ 1)."""
    x = np.asarray(mubar, dtype=float)
    with np.errstate(divide="ignore"):
        if abs(alpha - 1.0) < 1e-12:
            return float(np.sum(np.log(x)))
        return float(np.sum(np.power(x, 1.0 - alpha) / (1.0 - alpha)))


def mubar_matrix(model: AllocationLp) -> sp.csr_matrix:
    """W (servable pairs × share columns): μ̄ = W s (eqs. 8-9 composed)."""
    r0, r1 = model.rows[ROW_MAXMIN]
    y0, y1 = model.cols["y"]
    window = sp.csr_matrix(model.A[r0:r1, y0:y1])  # y(a,h)/(N(a,h)·n(a,k)) terms of eq. (9)
    nS = len(model.s_a)
    thr = sp.csr_matrix((model.s_T, (model.info["share_event"], np.arange(nS))), shape=(y1 - y0, nS))  # eq. (8)
    return (window @ thr).tocsr()


def capacity_rows(model: AllocationLp) -> tuple[sp.csr_matrix, np.ndarray]:
    """(G, g): Σ_a s(a,k,z) ≤ min(1, c(k,z)), eqs. (6)-(7), over the share columns."""
    r0, r1 = model.rows[ROW_SHARES]
    nS = len(model.s_a)
    return sp.csr_matrix(model.A[r0:r1, :nS]), model.row_hi[r0:r1]


def _utility_expr(cp, x, alpha: float):
    """u_α summed over the entries of the cvxpy expression ``x`` (concave for α ≥ 0)."""
    if abs(alpha - 1.0) < 1e-12:
        return cp.sum(cp.log(x))
    if alpha == 0:
        return cp.sum(x)
    if alpha < 1:
        return cp.sum(cp.power(x, 1.0 - alpha)) / (1.0 - alpha)
    return -cp.sum(cp.power(x, 1.0 - alpha)) / (alpha - 1.0)  # x^(1−α) convex for 1 − α < 0


def allocate_alpha_fair(
    instance: Instance, plan: Plan, alpha: float, *, time_limit_s: float | None = None
) -> AllocationResult:
    """Max Σ u_α(μ̄) on the flights of ``plan`` (module docstring).

    Returns an :class:`AllocationResult` (``objective``: eq. 10's value of the shares;
    ``objective_value``: Σ u_α(μ̄) over the pairs with a share column in their window;
    ``levels`` empty).  When Clarabel fails or runs out of time the equal split is kept
    and ``status`` says so (never raises for lack of time)."""
    import cvxpy as cp

    t0 = time.perf_counter()
    model = build_allocation_lp(instance, plan_capacity(instance, plan))
    nS = len(model.s_a)
    live = ~model.structural_zeros()
    W = mubar_matrix(model)[live]
    s0 = model.equal_split_shares()
    status, s_val = "no share column", s0
    if nS and W.shape[0]:
        mub0 = W @ s0
        pos = mub0[mub0 > 0]
        unit = float(np.median(pos)) if len(pos) else 1.0
        G, g = capacity_rows(model)
        s = cp.Variable(nS, nonneg=True)
        x = (W / unit) @ s
        prob = cp.Problem(cp.Maximize(_utility_expr(cp, x, alpha)), [G @ s <= g, s <= 1])
        opts: dict[str, float] = {"tol_gap_abs": CLARABEL_TOL, "tol_gap_rel": CLARABEL_TOL, "tol_feas": CLARABEL_TOL}
        if time_limit_s is not None:
            opts["time_limit"] = max(float(time_limit_s), 0.1)
        try:
            prob.solve(solver=cp.CLARABEL, **opts)
            status = str(prob.status)
        except cp.error.SolverError as exc:  # numerical failure: keep the equal split
            status = f"clarabel failed ({exc}); equal split"
        if s.value is not None and prob.status in ("optimal", "optimal_inaccurate"):
            s_val = np.asarray(s.value, dtype=float)
        elif not status.endswith("equal split"):
            status = f"{status}; equal split"
    alloc = model.shares(model.exact_point(np.clip(s_val, 0.0, 1.0)))
    mub = instance.mubar_mbps(alloc.throughput_mbps(instance))[model.pair_a, model.pair_k]
    return AllocationResult(
        allocation=alloc,
        objective=min_avg_per_vehicle_mbps(instance, alloc),
        total_throughput_mbps=float(np.sum(instance.T_mbps[alloc.area, alloc.zone] * alloc.share)),
        solve_seconds=time.perf_counter() - t0,
        size=model.size,
        status=status,
        info={"algorithm": "clarabel-conic", "alpha": float(alpha), "zero_pairs": int((~live).sum())},
        objective_value=alpha_utility(mub[live], alpha),
        objective_name="alpha-fair",
    )
