"""Stabilised column generation for the path master: where to price, and cheap dual
steps between master solves (issue 19).

The master LP of :mod:`pipeline.planning.relaxation` is a max-min LP, very degenerate at
the paper's size: its duals w (rows ``maxmin_eq9_10``, eq. 9-10) sit on a few binding
pairs and its α (rows ``capacity_eq6``) jump from round to round, so the paths priced at
them [1] change the master little and the bound U(α, w) of
:func:`~pipeline.planning.lagrangian.lagrangian_bound` stays where the first round put
it.  A master re-solve costs 5-60 s, one evaluation of U (one longest-path pass) under a
second, so each round here, after the master, spends about one master's time on U:

1. **Pricing at the master's duals** π_M = (α_M, w_M): the exact column-generation step
   (its reduced costs decide convergence, so stabilisation never stops the method short
   of the LP optimum).
2. **Wentges smoothing** [2]: pricing at π_sep = β·π_c + (1 − β)·π_M, π_c the stability
   centre (the (α, w) with the smallest U so far).  Since U is convex,
   U(π_sep) ≤ β·U(π_c) + (1 − β)·U(π_M); its paths are the ones a stabilised method
   would add.  β adapts as in Pessoa et al. [3] (§ 3.2): with g a subgradient of U at
   π_sep, g·(π_M − π_c) < 0 means U still falls towards π_M (β decreases by 0.1),
   otherwise β increases by 0.1·(1 − β).  Mispricing [3] (§ 3.1) cannot stall the
   method: step 1 prices at π_M every round (β = 0 of their schedule), at the cost of
   one more longest-path pass.
3. **Dual steps** from π_c: :func:`~pipeline.planning.lagrangian.minimize_dual`
   (projected subgradient in (α, w), Polyak steps towards the master's value, which is
   ≤ the LP optimum = min U) for about one master's time.  Every U evaluated is a valid
   bound for the whole problem (weak duality, any α ≥ 0, w in the simplex); the smallest
   moves π_c.  Of the paths priced on the way, those with a positive reduced cost at π_M
   (best first, a few per site) join the π_M paths as columns of the next master.

References
----------
[1] Desaulniers, Desrosiers, Solomon (eds.), "Column Generation", Springer (2005), ch. 1.
[2] Wentges, "Weighted Dantzig-Wolfe decomposition for linear mixed-integer
    programming", Int. Trans. Oper. Res. 4 (1997).
[3] Pessoa, Sadykov, Uchoa, Vanderbeck, "Automation and combination of linear-programming
    based stabilization techniques in column generation", INFORMS J. Comput. 30 (2018).
[4] Polyak, "Minimization of unsmooth functionals", USSR Comput. Math. Math. Phys. 9
    (1969).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from pipeline.errors import InstanceError
from pipeline.planning.instance import COVER, Instance, window_counts
from pipeline.planning.lagrangian import _weight_gradient, capacity_value, minimize_dual, normalise_weights
from pipeline.planning.network import FlightNetwork, fleet_value, longest_path

#: ``stabilization`` values: pricing at π_M only; + Wentges smoothing; + dual steps; both
STABILIZATIONS = ("none", "wentges", "steps", "auto")

#: Wentges' initial smoothing weight β (Pessoa et al. start at 0.5 with the automatic rule)
BETA0 = 0.5


class Master(Protocol):
    """What pricing reads of a path master (:class:`~pipeline.planning.relaxation.PathMaster`)."""

    instance: Instance
    net: FlightNetwork
    sites: np.ndarray  # start zone of each site index
    site_uavs: np.ndarray  # UAVs starting at each site


@dataclass
class Evaluation:
    """U(α, w) at one dual point, the best path of every start site, a subgradient.

    ``bound`` = U (inf when w has no weight on a servable pair); ``paths`` [(site index,
    arcs (K,))]; ``path_value`` P_r(α) per site; ``g_alpha`` (K, Z) and ``g_w`` (A, K) a
    subgradient of U (g_w before the projection on the simplex's tangent space).  Duals
    that are not all finite (a solver failure) give ``bound`` = inf and no paths."""

    alpha: np.ndarray
    w: np.ndarray
    bound: float
    paths: list[tuple[int, np.ndarray]]
    path_value: np.ndarray
    g_alpha: np.ndarray
    g_w: np.ndarray


def trace_paths(master: Master, weight: np.ndarray, V: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """The arcs of a best path from every start site for arc ``weight`` and its value to
    go V (:func:`~pipeline.planning.network.longest_path`); ties to the lowest arc."""
    net = master.net
    first, stop = net.out_arcs
    gain = weight + V[net.arc_to]
    out = []
    for i, z0 in enumerate(master.sites):
        s = int(net.state_id[0, int(z0), net.battery_steps])
        arcs = np.empty(net.steps, dtype=np.int64)
        for k in range(net.steps):
            lo, hi = first[s], stop[s]
            a = lo + int(np.argmax(gain[lo:hi]))
            arcs[k] = a
            s = int(net.arc_to[a])
        out.append((i, arcs))
    return out


def evaluate(master: Master, alpha: np.ndarray, w: np.ndarray) -> Evaluation:
    """U(α, w) = Σ_r n_r·P_r(α) + Σ_{k,z} (m_w(k,z) − α(k,z))⁺ (valid for any α ≥ 0, w ≥ 0),
    the best paths, and the subgradient (Σ_r n_r·cov_{p_r} − [m_w > α], ∂_w Σ (m_w − α)⁺)."""
    inst, net = master.instance, master.net
    alpha = np.maximum(np.asarray(alpha, dtype=float), 0.0)
    srv = inst.servable()
    if not (np.isfinite(alpha).all() and np.isfinite(w).all()):  # no bound, no path from a solver failure
        nan = np.full(len(master.sites), np.nan)
        return Evaluation(alpha, np.asarray(w, dtype=float), float("inf"), [], nan, np.zeros_like(alpha),
                          np.zeros_like(w, dtype=float))
    cover = net.arc_kind == COVER
    weight = np.where(cover, alpha[net.arc_k, net.arc_z], 0.0)
    _, V = longest_path(net, weight)
    paths = trace_paths(master, weight, V)
    value = np.array([V[int(net.state_id[0, int(z0), net.battery_steps])] for z0 in master.sites])
    counts = np.zeros_like(alpha)
    for (i, arcs) in paths:
        ca = arcs[cover[arcs]]
        np.add.at(counts, (net.arc_k[ca], net.arc_z[ca]), float(master.site_uavs[i]))
    w_n = normalise_weights(inst, w, srv)
    if np.where(srv, np.maximum(w, 0.0), 0.0).sum() <= 0:
        return Evaluation(alpha, w_n, float("inf"), paths, value, counts, np.zeros_like(w_n))
    cov_ok = net.coverable()
    m, arg = capacity_value(inst, w_n, cov_ok)
    active = m > alpha
    bound = fleet_value(net, V) + float(np.sum(np.maximum(m - alpha, 0.0)))
    g_alpha = np.where(cov_ok, counts - active, 0.0)
    g_w = np.where(srv, _weight_gradient(inst, active, arg, window_counts(inst.N, inst.window_steps)), 0.0)
    return Evaluation(alpha, w_n, float(bound), paths, value, g_alpha, g_w)


@dataclass
class RoundResult:
    """One pricing round of :meth:`Stabilizer.price_round`."""

    paths: list[tuple[int, np.ndarray]]  # the paths at π_M (one per site), then the best others
    reduced_cost: np.ndarray  # per site, at the master's duals π_M
    bound: float  # the smallest U so far (stability centre's)
    evaluations: int
    seconds: float
    beta: float


@dataclass
class Stabilizer:
    """The stability centre π_c = (α, w) with the smallest U so far, Wentges' β, how
    much time the dual steps get (``steps_share`` × the last master's seconds, at least
    ``min_steps`` evaluations), and how many of the paths priced away from π_M become
    columns (``max_columns`` per site, :meth:`_best_others`)."""

    method: str = "auto"
    beta: float = BETA0
    steps_share: float = 1.0
    min_steps: int = 3
    max_steps: int = 60
    max_columns: int = 2
    center: Evaluation | None = None
    history: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.method not in STABILIZATIONS:
            raise InstanceError(f"stabilization={self.method!r}; expected one of {STABILIZATIONS}",
                                field="stabilization")

    @property
    def bound(self) -> float:
        return float("inf") if self.center is None else self.center.bound

    def _keep(self, ev: Evaluation) -> None:
        self.history.append(ev.bound)
        if np.isfinite(ev.bound) and (self.center is None or ev.bound < self.center.bound):
            self.center = ev

    def price_round(
        self, master: Master, alpha_m: np.ndarray, pi_m: np.ndarray, w_m: np.ndarray, *,
        master_value: float, master_seconds: float, deadline: float,
    ) -> RoundResult:
        """Steps 1-3 of the module docstring after one master solve."""
        t0 = time.perf_counter()
        ev_m = evaluate(master, alpha_m, w_m)
        t_eval = time.perf_counter() - t0
        rc = ev_m.path_value - pi_m
        paths = list(ev_m.paths)
        center = self.center
        self._keep(ev_m)
        n_eval = 1
        if self.method in ("wentges", "auto") and center is not None and np.isfinite(center.bound):
            n_eval += self._smoothed(master, center, ev_m, paths)
        if self.method in ("steps", "auto") and self.center is not None and np.isfinite(self.center.bound):
            n_eval += self._dual_steps(master, paths, master_value, master_seconds, t_eval, deadline)
        n_sites = len(master.sites)
        paths = paths[:n_sites] + self._best_others(master, paths[n_sites:], alpha_m, pi_m, master_value)
        return RoundResult(paths=paths, reduced_cost=rc, bound=self.bound, evaluations=n_eval,
                           seconds=time.perf_counter() - t0, beta=self.beta)

    def _best_others(self, master: Master, paths: list[tuple[int, np.ndarray]], alpha_m: np.ndarray,
                     pi_m: np.ndarray, master_value: float) -> list[tuple[int, np.ndarray]]:
        """Of the paths priced away from π_M, the distinct ones with a positive reduced cost
        at π_M (they improve the current master), best first, at most ``max_columns`` per
        site: every path column densifies the interior point's normal equations
        (measured on the default city: 507 columns, a master in 114 s; 20-48 columns,
        12-24 s)."""
        net = master.net
        cover = net.arc_kind == COVER
        seen: set[bytes] = set()
        scored = []
        tol = 1e-9 * max(abs(master_value), 1e-12)
        for i, arcs in paths:
            key = arcs.tobytes()
            if key in seen:
                continue
            seen.add(key)
            ca = arcs[cover[arcs]]
            rc = float(alpha_m[net.arc_k[ca], net.arc_z[ca]].sum() - pi_m[i])
            if rc > tol:
                scored.append((rc, i, arcs))
        scored.sort(key=lambda x: -x[0])
        return [(i, arcs) for _, i, arcs in scored[: self.max_columns * len(master.sites)]]

    def _smoothed(self, master: Master, center: Evaluation, ev_m: Evaluation,
                  paths: list[tuple[int, np.ndarray]]) -> int:
        """Price at π_sep = β·π_c + (1 − β)·π_M and adapt β ([3] § 3.2)."""
        if self.beta <= 0:
            self.beta = 0.1  # restart a smoothing that fell to plain pricing
        b = self.beta
        ev = evaluate(master, b * center.alpha + (1 - b) * ev_m.alpha, b * center.w + (1 - b) * ev_m.w)
        paths.extend(ev.paths)
        self._keep(ev)
        direction = float(np.sum(ev.g_alpha * (ev_m.alpha - center.alpha)) + np.sum(ev.g_w * (ev_m.w - center.w)))
        self.beta = max(0.0, b - 0.1) if direction < 0 else min(0.99, b + 0.1 * (1 - b))
        return 1

    def _dual_steps(self, master: Master, paths: list[tuple[int, np.ndarray]], master_value: float,
                    master_seconds: float, eval_seconds: float, deadline: float) -> int:
        """:func:`~pipeline.planning.lagrangian.minimize_dual` from π_c for about
        ``steps_share`` × the last master's seconds; the paths it prices join ``paths``."""
        c = self.center
        assert c is not None
        left = deadline - time.perf_counter()
        budget = min(max(self.steps_share * master_seconds, self.min_steps * eval_seconds), left)
        if budget <= 0:
            return 0
        found: list[tuple[int, np.ndarray]] = []
        site_index = {int(z): i for i, z in enumerate(master.sites)}
        dr = minimize_dual(master.instance, master.net, c.w, target=max(master_value, 0.0), alpha0=c.alpha,
                           iterations=self.max_steps, time_limit_s=budget, paths=found)
        paths.extend((site_index[int(z)], arcs) for z, arcs in found)
        self.history.extend(dr.history)
        if dr.bound < self.bound:  # the new centre (its paths are in ``found`` already)
            self.center = Evaluation(dr.alpha, dr.w, dr.bound, [], np.zeros(0), np.zeros_like(dr.alpha),
                                     np.zeros_like(dr.w))
        return dr.evaluations


__all__ = ["STABILIZATIONS", "Evaluation", "RoundResult", "Stabilizer", "evaluate", "trace_paths"]
