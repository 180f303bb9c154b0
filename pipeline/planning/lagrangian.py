"""The Lagrangian dual of the fleet-flow LP: a valid upper bound at full size, and the
per-UAV longest paths it prices, used as a fast planner.

Dualising, in the flow LP of :mod:`pipeline.planning.flow_model`, the capacity link
u(k,z) ≤ c(k,z) (multipliers α(k,z) ≥ 0) and the max-min rows μ̄(a,k) ≥ t (multipliers
w(a,k) ≥ 0, Σ w = 1 over the servable pairs) gives the dual function (see
:func:`lagrangian_bound`)

    U(α, w) = D · P(α) + Σ_{k,z} (m_w(k,z) − α(k,z))⁺,
    P(α)    = max over single-UAV flight paths of Σ_{cover arcs} α(k,z),
    m_w(k,z) = max_a T(a,z)·Wsum_w(a,k)/N(a,k)      (Wsum: eq. 9's window weights),

which is ≥ the LP optimum ≥ the MILP optimum for ANY α ≥ 0 and w in the simplex (weak
duality; all (a,z) pairs with T > 0 enter m, nothing is dropped).  U is convex and
piecewise linear; :func:`minimize_dual` lowers it by projected subgradient steps with
Polyak's step length towards a target (the best plan's objective), so the bound it
returns is simply the smallest U evaluated.

Primal side: :func:`greedy_fleet` routes the D UAVs one after another over the
(zone, battery) graph, each on the longest path whose cover arcs are worth v(k,z) where
no earlier UAV covers z at k (u ≤ 1: a second UAV adds no spectrum), with v the
marginal value of capacity m_w (or the dual prices α).  Reference for the method:
Fisher, "The Lagrangian relaxation method for solving integer programming problems",
Management Science 27 (1981); Polyak, "Minimization of unsmooth functionals" (1969).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.planning import highs
from pipeline.planning.allocation import allocate_spectrum
from pipeline.planning.flow_model import build_model, dual_multipliers
from pipeline.planning.instance import COVER, Instance, Plan, window_counts
from pipeline.planning.network import FlightNetwork, build_network, fleet_value, longest_path
from pipeline.planning.start import start_sites


# ---------------------------------------------------------------------------------------
# the window weights of eq. (9) and the bound U(α, w)
# ---------------------------------------------------------------------------------------
def window_weights(instance: Instance, w: np.ndarray) -> np.ndarray:
    """Wsum(a,h) = Σ_{k : h ∈ [k−H+1,k]} w(a,k)/n(a,k), zero where N(a,h) = 0; float (A, K).

    The weight step h's μ(a,h) receives in Σ_{(a,k)} w(a,k)·μ̄(a,k) (eq. 9)."""
    H = instance.window_steps
    n = window_counts(instance.N, H)
    q = np.divide(w, n, out=np.zeros_like(w, dtype=float), where=n > 0)
    # Σ over k in [h, h+H−1] of q(a,k): reverse running sum
    c = np.cumsum(q[:, ::-1], axis=1)[:, ::-1]  # c[h] = Σ_{k ≥ h} q
    out = c.copy()
    out[:, : -H or None] -= c[:, H:] if H < c.shape[1] else 0.0
    out[instance.N <= 0] = 0.0
    return out


def lagrangian_bound(
    instance: Instance,
    net: FlightNetwork,
    alpha_kz: np.ndarray,
    w_ak: np.ndarray,
    *,
    chunk: int = 16,
) -> dict:
    """A valid upper bound on the optimum for ANY multipliers α(k,z) ≥ 0, w(a,k) ≥ 0.

    Dualising u ≤ c(k,z) (α), Σ_a s ≤ u and μ̄ ≥ t (w, normalised to Σ w = 1 over the
    servable pairs) in the flow LP and keeping Σ_a s(a,k,z) ≤ 1, s ≥ 0, u ∈ [0,1] and the
    fleet flow in the subproblem gives (β eliminated in closed form)

        U(α, w) = D · max_path Σ_{cover arcs} α(k,z)  +  Σ_{k,z} (m(k,z) − α(k,z))⁺,
        m(k,z)  = max_a T(a,z)·Wsum(a,k)/N(a,k)   over pairs with T > 0, N > 0,

    and U(α, w) ≥ LP optimum ≥ MILP optimum by weak duality; at the LP's optimal duals
    it equals the LP optimum.  All (a,z) pairs with T > 0 are used (no pruning), so the
    bound holds for the full problem.  Returns {"bound", "fleet_term", "share_term"}.
    """
    K, Z = instance.steps, instance.n_zones
    alpha = np.maximum(np.asarray(alpha_kz, dtype=float), 0.0)
    w = np.where(instance.servable(), np.maximum(np.asarray(w_ak, dtype=float), 0.0), 0.0)
    tot = w.sum()
    if tot <= 0:
        return {"bound": float("inf"), "fleet_term": float("inf"), "share_term": 0.0}
    w = w / tot
    Ws = window_weights(instance, w)
    q = np.divide(Ws, instance.N, out=np.zeros_like(Ws), where=instance.N > 0)  # (A, K)
    T = instance.T_mbps
    m = np.zeros((K, Z))
    for k0 in range(0, K, chunk):
        qk = q[:, k0 : k0 + chunk]  # (A, c)
        m[k0 : k0 + chunk] = np.max(qk.T[:, :, None] * T[None, :, :], axis=1)
    cov_ok = net.coverable()
    m = np.where(cov_ok, m, 0.0)
    weight = np.where(net.arc_kind == COVER, alpha[net.arc_k, net.arc_z], 0.0)
    _, V = longest_path(net, weight)
    fleet = fleet_value(net, V)
    share = float(np.sum(np.maximum(m - alpha, 0.0)))
    return {"bound": float(fleet + share), "fleet_term": float(fleet), "share_term": share}


# ---------------------------------------------------------------------------------------
# pieces of U(α, w)
# ---------------------------------------------------------------------------------------
def normalise_weights(instance: Instance, w_ak: np.ndarray, servable: np.ndarray | None = None) -> np.ndarray:
    """w projected to its domain: ≥ 0, zero off the servable pairs, Σ w = 1 (float (A, K)).

    An all-zero input becomes uniform over the servable pairs."""
    srv = instance.servable() if servable is None else servable
    w = np.where(srv, np.maximum(np.asarray(w_ak, dtype=float), 0.0), 0.0)
    tot = w.sum()
    if tot <= 0:
        w = srv.astype(float)
        tot = max(w.sum(), 1.0)
    return w / tot


def capacity_value(
    instance: Instance, w_ak: np.ndarray, coverable_kz: np.ndarray, *, chunk: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """m_w(k,z) = max_a T(a,z)·Wsum(a,k)/N(a,k), and the maximising area a*(k,z).

    ``w_ak`` must already be normalised (:func:`normalise_weights`).  m is the value (in
    the dual objective, Mbit/s per vehicle) of one unit of spectrum at zone z, step k;
    0 where (k,z) cannot be covered.  Returns (m float (K, Z), a* int (K, Z))."""
    K, Z = instance.steps, instance.n_zones
    Ws = window_weights(instance, w_ak)
    q = np.divide(Ws, instance.N, out=np.zeros_like(Ws), where=instance.N > 0)  # (A, K)
    T = instance.T_mbps
    m = np.zeros((K, Z))
    arg = np.zeros((K, Z), dtype=np.int64)
    for k0 in range(0, K, chunk):
        prod = q[:, k0 : k0 + chunk].T[:, :, None] * T[None, :, :]  # (c, A, Z)
        arg[k0 : k0 + chunk] = prod.argmax(axis=1)
        m[k0 : k0 + chunk] = np.take_along_axis(prod, arg[k0 : k0 + chunk][:, None, :], axis=1)[:, 0, :]
    m = np.where(coverable_kz, m, 0.0)
    return m, arg


def path_cover(
    net: FlightNetwork, arc_weight: np.ndarray, start_zone: int | None = None, V: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """P: the best single-UAV path value for ``arc_weight`` from the site ``start_zone``
    (default: the best start site of the fleet) and its arcs (one per step).

    Backward pass of :func:`~pipeline.planning.network.longest_path` (or its ``V``), then
    a forward trace (K steps; ties to the lowest arc index)."""
    if V is None:
        _, V = longest_path(net, arc_weight)
    K = net.steps
    gain = arc_weight + V[net.arc_to]
    if start_zone is None or net.free_start:
        first = np.flatnonzero(net.state_k == 0) if net.free_start else np.unique(net.start_state)
        s = int(first[np.argmax(V[first])])
    else:
        s = int(net.state_id[0, int(start_zone), net.battery_steps])
    value = float(V[s])
    start, stop = net.out_arcs
    arcs = np.empty(K, dtype=np.int64)
    for k in range(K):
        lo, hi = start[s], stop[s]
        a = lo + int(np.argmax(gain[lo:hi]))
        arcs[k] = a
        s = int(net.arc_to[a])
    return value, arcs


def dual_value(
    instance: Instance, net: FlightNetwork, alpha_kz: np.ndarray, m_kz: np.ndarray,
    paths: list[tuple[int, np.ndarray]] | None = None,
) -> tuple[float, np.ndarray, float]:
    """U(α, w) for given α and m_w; also the fleet's cover counts on the best paths
    (float (K, Z): Σ over start sites of the UAVs there × the site's best path, the
    subgradient's fleet term) and the fleet term Σ_d P_d(α).  With ``paths``, each
    site's best path is appended to it as (start zone, arcs) (columns for a master)."""
    cover = net.arc_kind == COVER
    weight = np.where(cover, alpha_kz[net.arc_k, net.arc_z], 0.0)
    _, V = longest_path(net, weight)
    fleet = fleet_value(net, V)
    counts = np.zeros_like(alpha_kz, dtype=float)
    sites, n_uav = np.unique(net.start_zone, return_counts=True)
    if net.free_start:  # the whole fleet on the best path from the best site
        sites, n_uav = sites[:1], np.array([len(net.start_zone)])
    for z0, n in zip(sites, n_uav):
        _, arcs = path_cover(net, weight, start_zone=None if net.free_start else int(z0), V=V)
        if paths is not None:
            paths.append((int(z0), arcs))
        ca = arcs[cover[arcs]]
        np.add.at(counts, (net.arc_k[ca], net.arc_z[ca]), float(n))
    U = fleet + float(np.sum(np.maximum(m_kz - alpha_kz, 0.0)))
    return U, counts, fleet


def _weight_gradient(instance: Instance, active_kz: np.ndarray, arg_kz: np.ndarray, n_win: np.ndarray) -> np.ndarray:
    """∂/∂w(a,k) of Σ_{active (k,z)} m_w(k,z), float (A, K) (before the simplex projection)."""
    A, K = instance.n_areas, instance.steps
    H = instance.window_steps
    k_i, z_i = np.nonzero(active_kz)
    a_i = arg_kz[k_i, z_i]
    gq = np.zeros((A, K))
    N = instance.N
    val = np.divide(instance.T_mbps[a_i, z_i], N[a_i, k_i], out=np.zeros(len(a_i)), where=N[a_i, k_i] > 0)
    np.add.at(gq, (a_i, k_i), val)
    # Wsum(a,h) = Σ_{k ∈ [h, h+H−1]} w(a,k)/n(a,k) (zero where N(a,h) = 0): d/dw(a,k) is
    # Σ_{h ∈ [k−H+1, k], N(a,h) > 0} gq(a,h) / n(a,k)
    gq[N <= 0] = 0.0
    c = np.cumsum(gq, axis=1)
    sh = np.zeros_like(c)
    sh[:, H:] = c[:, :-H]
    return np.divide(c - sh, n_win, out=np.zeros_like(c), where=n_win > 0)


def _project_simplex_masked(v: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Euclidean projection of v[mask] onto the unit simplex (zero elsewhere)."""
    x = v[mask]
    u = np.sort(x)[::-1]
    css = np.cumsum(u) - 1.0
    idx = np.arange(1, len(u) + 1)
    cond = u - css / idx > 0
    r = idx[cond][-1] if cond.any() else 1
    theta = css[r - 1] / r
    out = np.zeros_like(v)
    out[mask] = np.maximum(x - theta, 0.0)
    return out


@dataclass
class DualResult:
    """Best multipliers found and the valid bound U(α, w) they give."""

    bound: float
    alpha: np.ndarray
    w: np.ndarray
    evaluations: int
    seconds: float
    history: list = field(default_factory=list)


def minimize_dual(
    instance: Instance,
    net: FlightNetwork,
    w0: np.ndarray,
    *,
    target: float,
    alpha0: np.ndarray | None = None,
    iterations: int = 200,
    time_limit_s: float = 60.0,
    update_w: bool = True,
    step_scale: float = 1.0,
    tol: float = 1e-4,
    paths: list[tuple[int, np.ndarray]] | None = None,
    deflection: float = 1.0,
    stall_steps: int = 10,
    stop: Any = None,
) -> DualResult:
    """Lower U(α, w) by projected subgradient steps (Polyak step towards ``target``).

    Every U evaluated is a valid bound (weak duality); the smallest is returned.  α starts
    at θ·m_w with θ the best of a few trial values; the step scale halves after
    ``stall_steps`` steps without improvement (and the search restarts from the best
    point).  ``deflection`` f < 1 steps along d = f·g + (1 − f)·d_prev instead of the
    subgradient g (the deflected subgradient of the volume algorithm: Barahona & Anbil,
    Math. Programming 87 (2000); it damps the zig-zag between the kinks of U; 1: plain
    steps).  Stops after ``iterations`` evaluations, ``time_limit_s``, once ``stop``
    (an object with ``is_set()``, e.g. a ``threading.Event``) is set, or once U ≤
    target·(1 + tol) (nothing better can be certified).  With ``paths``, every site's best
    path at every step is appended to it (:func:`dual_value`)."""
    t0 = time.perf_counter()
    srv = instance.servable()
    cov_ok = net.coverable()
    n_win = window_counts(instance.N, instance.window_steps)
    w = normalise_weights(instance, w0, srv)
    m, arg = capacity_value(instance, w, cov_ok)
    evals = 0
    hist = []
    if alpha0 is None:
        best_U, alpha = np.inf, np.zeros_like(m)  # θ = 0 if no θ gives a finite value
        for theta in (0.0, 0.25, 0.5, 0.75, 1.0):
            U, _, _ = dual_value(instance, net, theta * m, m)
            evals += 1
            if U < best_U:
                best_U, alpha = U, theta * m
    else:
        alpha = np.maximum(alpha0, 0.0)
    best = (np.inf, alpha.copy(), w.copy())
    scale, stall = step_scale, 0
    d_a, d_w = np.zeros_like(alpha), np.zeros_like(w)  # the deflected direction (deflection < 1)
    while evals < iterations and time.perf_counter() - t0 < time_limit_s and not (stop is not None and stop.is_set()):
        U, fleet_cover, _ = dual_value(instance, net, alpha, m, paths)
        evals += 1
        hist.append(U)
        if U < best[0] - 1e-12 * max(1.0, abs(U)):
            best = (U, alpha.copy(), w.copy())
            stall = 0
        else:
            stall += 1
            if stall >= stall_steps:
                scale *= 0.5
                stall = 0
                alpha, w = best[1].copy(), best[2].copy()
                d_a[:], d_w[:] = 0.0, 0.0
                m, arg = capacity_value(instance, w, cov_ok)
                continue
        if best[0] <= target * (1 + tol) or scale < 1e-4:
            break
        # subgradient in α: Σ_d [UAV d's best path covers (k,z)] − [m > α]
        g_a = fleet_cover.copy()
        active = m > alpha
        g_a -= active
        g_a[~cov_ok] = 0.0
        if update_w:
            g_w = _weight_gradient(instance, active, arg, n_win)
            g_w = np.where(srv, g_w, 0.0)
            g_w[srv] -= g_w[srv].mean()  # tangent to the simplex
        else:
            g_w = np.zeros_like(w)
        if deflection < 1.0:
            d_a = deflection * g_a + (1.0 - deflection) * d_a
            d_w = deflection * g_w + (1.0 - deflection) * d_w
            g_a, g_w = d_a, d_w
        norm2 = float(np.sum(g_a * g_a) + np.sum(g_w * g_w))
        if norm2 <= 0:
            break
        step = scale * max(U - target, 1e-6 * max(abs(U), 1e-12)) / norm2
        alpha = np.maximum(alpha - step * g_a, 0.0)
        if update_w:
            w = _project_simplex_masked(w - step * g_w, srv)
            m, arg = capacity_value(instance, w, cov_ok)
    return DualResult(
        bound=float(best[0]), alpha=best[1], w=best[2], evaluations=evals,
        seconds=time.perf_counter() - t0, history=hist,
    )


# ---------------------------------------------------------------------------------------
# primal: D longest paths, one UAV after another
# ---------------------------------------------------------------------------------------
def greedy_fleet(instance: Instance, net: FlightNetwork, value_kz: np.ndarray, *, bonus: float = 1e-3) -> Plan:
    """Route UAVs 0..D−1 in turn, each from its start site, on the longest path over the
    (zone, battery) graph where covering (k,z) is worth v(k,z) (+ ``bonus``·max v, so that idle cover still spreads)
    unless an earlier UAV already covers z at k (then 0).  Feasible by construction."""
    D, K, Z = instance.drones, instance.steps, instance.n_zones
    v = np.maximum(np.asarray(value_kz, dtype=float), 0.0)
    v = v + bonus * max(float(v.max(initial=0.0)), 1e-12) * net.coverable()
    covered = np.zeros((K, Z), dtype=bool)
    cover = net.arc_kind == COVER
    action = np.zeros((D, K), dtype=np.int8)
    zone = np.zeros((D, K), dtype=np.int64)
    to_zone = np.zeros((D, K), dtype=np.int64)
    batt = np.zeros((D, K), dtype=np.int64)
    for d in range(D):
        val = np.where(covered, 0.0, v)
        weight = np.where(cover, val[net.arc_k, net.arc_z], 0.0)
        _, arcs = path_cover(net, weight, start_zone=int(net.start_zone[d]))
        action[d] = net.arc_kind[arcs]
        zone[d] = net.arc_z[arcs]
        to_zone[d] = net.arc_z2[arcs]
        batt[d] = net.state_b[net.arc_to[arcs]]
        c = arcs[cover[arcs]]
        covered[net.arc_k[c], net.arc_z[c]] = True
    return Plan(action=action, zone=zone, to_zone=to_zone, battery_after=batt)


# ---------------------------------------------------------------------------------------
# prefix relaxation: the LP of the first K' steps bounds the whole horizon
# ---------------------------------------------------------------------------------------
def prefix_instance(instance: Instance, steps: int) -> Instance:
    """The instance cut to its first K' = ``steps`` steps (window min(H, K'))."""
    Kp = int(min(max(steps, 1), instance.steps))
    return Instance(
        T_mbps=instance.T_mbps, N=instance.N[:, :Kp].copy(), is_recharge=instance.is_recharge,
        links=instance.links, drones=instance.drones, battery_steps=instance.battery_steps,
        window_steps=min(instance.window_steps, Kp), zone_xy_m=instance.zone_xy_m,
    )


@dataclass
class PrefixBound:
    """U of the first-K'-steps LP at its duals, the duals padded to the full horizon."""

    steps: int
    bound: float
    lp_objective: float
    lp_status: str
    w: np.ndarray
    alpha: np.ndarray
    size: dict
    seconds: float


#: Above this many share variables the prefix LP runs IPM without crossover.
PREFIX_SIMPLEX_MAX_SHARES = 60_000


def prefix_bound(
    instance: Instance, steps: int, *, time_limit_s: float | None = None, length: int | None = None
) -> PrefixBound:
    """A valid bound on the FULL problem from the LP relaxation of its first K' steps.

    Why it holds: (i) μ̄(a,k) for k < K' depends on steps ≤ k only, and the servable rule
    for those pairs is the same, so every full plan cut to K' steps is a plan of the
    prefix instance (its pruned network keeps more states: the horizon ends sooner) with
    min over a SUBSET of the pairs, i.e. OPT ≤ OPT(K'); (ii) OPT(K') ≤ U_K'(α, w) for any
    multipliers (weak duality), evaluated here at the prefix LP's duals with all (a,z)
    pairs — so solver tolerances cannot make it invalid.  The bound is non-increasing in
    K'; where the bottleneck lies early (vehicles at the start, few zones reachable) a
    short prefix is already tight.  With ``length``, only the pairs of the last
    ``length`` steps before ``steps`` are kept (:func:`window_instance`: a late
    bottleneck bounded by a short LP).
    """
    t0 = time.perf_counter()
    if length is None:
        sub, warm, k0 = prefix_instance(instance, steps), 0, 0
    else:
        sub, warm, k0 = window_instance(instance, steps, length)
    # the prefix keeps the full problem's start sites; a window starting later lets its
    # fleet leave from any sites (its warm-up must reach every state a plan can be in)
    net = build_network(sub, start_zone=start_sites(instance), free_start=k0 > 0)
    model = build_model(sub, network=net)
    big = len(model.s_a) > PREFIX_SIMPLEX_MAX_SHARES
    r = highs.solve(
        model.c, model.A, model.row_lo, model.row_hi, model.col_lo, model.col_hi,
        solver="ipm" if big else "simplex", run_crossover=False if big else None, time_limit_s=time_limit_s,
    )
    K = instance.steps
    w = np.zeros((instance.n_areas, K))
    alpha = np.zeros((K, instance.n_zones))
    bound = float("inf")
    if r.row_dual is not None:
        a_sub, w_sub = dual_multipliers(model, r.row_dual, sub)
        bound = lagrangian_bound(sub, net, a_sub, w_sub)["bound"]
        n = sub.steps - warm
        w[:, k0 : k0 + n] = w_sub[:, warm:]
        alpha[k0 : k0 + n] = a_sub[warm:]
    return PrefixBound(
        steps=sub.steps, bound=float(bound), lp_objective=float(r.objective), lp_status=r.status,
        w=w, alpha=alpha, size=model.size, seconds=time.perf_counter() - t0,
    )


@dataclass(frozen=True)
class _PairMaskedInstance(Instance):
    """An instance whose objective runs over ``servable() & pair_mask`` only."""

    pair_mask: np.ndarray | None = field(default=None, compare=False)

    def servable(self) -> np.ndarray:
        base = super().servable()
        return base if self.pair_mask is None else base & self.pair_mask


def window_instance(instance: Instance, k_end: int, length: int) -> tuple[Instance, int, int]:
    """The relaxation of the pairs (a,k), k ∈ [k_end − length, k_end), alone.

    Their μ̄ only involve steps k0 = k_end − length − H + 1 .. k_end − 1.  For k0 = 0 this
    is :func:`prefix_instance` with the earlier pairs dropped.  For k0 > 0 the fleet's
    state at k0 is unknown: B warm-up steps without vehicles are put in front, from which
    the fleet can reach at step B any (zone, battery) state a plan can be in at k0 ≥ B
    (recharge in place, then the B − b actions leading to (z, b)); with k0 < B the warm-up
    is k0 long (the true start).  Every full plan thus maps to a plan of the window
    instance with the same μ̄ on the kept pairs, so its optimum is ≥ the full optimum.
    Returns (instance, offset, k0): sub-step j is full step j − offset + k0.
    """
    H, B, K = instance.window_steps, instance.battery_steps, instance.steps
    k_end = int(min(max(k_end, 1), K))
    length = int(min(max(length, 1), k_end))
    k0 = max(0, k_end - length - H + 1)
    warm = min(B, k0)
    N = np.concatenate([np.zeros((instance.n_areas, warm)), instance.N[:, k0:k_end]], axis=1)
    keep = np.zeros(N.shape, dtype=bool)
    keep[:, warm + (k_end - length - k0):] = True
    sub = _PairMaskedInstance(
        T_mbps=instance.T_mbps, N=N, is_recharge=instance.is_recharge, links=instance.links,
        drones=instance.drones, battery_steps=B, window_steps=min(H, N.shape[1]),
        zone_xy_m=instance.zone_xy_m, pair_mask=keep,
    )
    return sub, warm, k0


# ---------------------------------------------------------------------------------------
# the planner: alternate allocation duals → dual bound → greedy fleet → allocation
# ---------------------------------------------------------------------------------------
def plan_dual(
    instance: Instance,
    *,
    time_limit_s: float | None = 600,
    gap_target: float = 0.05,
    prefix_steps: tuple[int, ...] = (2, 5, 10, 20, 40, 80),
    window_lengths: tuple[int, ...] = (1, 3, 10),
    max_window_rounds: int = 3,
    short_prefix_max: int = 10,
    dual_iterations: int = 200,
    initial_plans: list[Plan] | None = None,
    network: FlightNetwork | None = None,
    allocation_solver: str = "auto",
) -> dict:
    """Fast plan with a certified bound for instances too large for the full LP.

    Bounds (each valid for the full problem, the smallest kept): the prefix LPs of
    :func:`prefix_bound` for K' ≤ ``short_prefix_max`` in ``prefix_steps``; then, if the
    gap is still open, window LPs over the pairs of the last L steps (``window_lengths``)
    up to the best plan's worst step (:func:`window_instance`; up to
    ``max_window_rounds`` bottlenecks); then the longer prefixes while their predicted
    time (~K'^2 from the LPs solved so far) fits; last :func:`minimize_dual` on the full
    horizon.  Flights: :func:`greedy_fleet` priced by
    m_w for w = the prefix LP's duals, the best plan's allocation duals and their mix,
    each re-allocated by the max-min LP (stage one); the best is kept.  Stops once
    1 − best/bound ≤ ``gap_target`` or when the next step would not fit in
    ``time_limit_s``.  Returns a dict with ``plan``, ``alloc`` (stage-one
    :class:`~pipeline.planning.allocation.AllocationResult`), ``bound``, ``history`` (one
    row per round: bound, objective, prefix steps, seconds) and ``network``.
    """
    run = _DualPlanner(instance, network, time_limit_s, gap_target, allocation_solver)
    for p in initial_plans or []:
        run.consider(p)
    ks = sorted({min(max(int(k), 1), instance.steps) for k in prefix_steps})
    run.prefixes([k for k in ks if k <= short_prefix_max])
    if run.best is None:
        run.consider(greedy_fleet(instance, run.net, np.ones((instance.steps, instance.n_zones))))
    run.late_windows(window_lengths, max_window_rounds)
    if run.open():  # the longer prefixes, if they fit
        run.prefixes([k for k in ks if k > short_prefix_max])
    if run.open() and run.elapsed() < 0.9 * run.budget:
        run.full_dual(dual_iterations)
    return {"plan": run.best_plan, "alloc": run.best, "bound": run.bound, "history": run.history, "network": run.net}


class _DualPlanner:
    """The state of one :func:`plan_dual` run: the best plan and its stage-one
    allocation, the smallest bound so far, the LP timings that predict the next LP's."""

    def __init__(self, instance: Instance, network: FlightNetwork | None, time_limit_s: float | None,
                 gap_target: float, allocation_solver: str) -> None:
        self.t0 = time.perf_counter()
        self.instance = instance
        self.budget = float("inf") if time_limit_s is None else float(time_limit_s)
        self.net = network if network is not None else build_network(instance)
        self.cov_ok = self.net.coverable()
        self.srv = instance.servable()
        self.gap_target = gap_target
        self.allocation_solver = allocation_solver
        self.best_plan: Plan | None = None
        self.best: Any = None
        self.alloc_s = 0.0
        self.bound = float("inf")
        self.history: list[dict[str, Any]] = []
        self.measured: list[tuple[float, int]] = []  # (seconds, LP steps) of LPs that had pairs to serve

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def left(self) -> float:
        return self.budget - self.elapsed()

    def consider(self, plan: Plan) -> bool:
        """Allocate ``plan`` (stage one) and keep it if it beats the best."""
        r = allocate_spectrum(self.instance, plan, lexicographic=False, solver=self.allocation_solver)
        self.alloc_s = max(self.alloc_s, r.solve_seconds)
        if self.best is None or r.objective > self.best.objective * (1 + 1e-9) + 1e-15:
            self.best_plan, self.best = plan, r
            return True
        return False

    def gap(self) -> float:
        if self.best is None or not np.isfinite(self.bound):
            return 1.0
        return 0.0 if self.bound <= 1e-12 else 1.0 - self.best.objective / self.bound

    def open(self) -> bool:
        return self.gap() > self.gap_target

    def predicted_s(self, steps: int) -> float:
        """The LP grows ~ K'^2: its time predicted from the LPs solved so far."""
        return max((sec * (steps / max(k, 1)) ** 2 for sec, k in self.measured), default=0.0)

    def weights(self, w: np.ndarray) -> np.ndarray:
        return normalise_weights(self.instance, w, self.srv)

    def fleet_priced_by(self, w: np.ndarray) -> None:
        """Consider the greedy fleet priced by m_w (w normalised over the servable pairs)."""
        mw, _ = capacity_value(self.instance, self.weights(w), self.cov_ok)
        self.consider(greedy_fleet(self.instance, self.net, mw))

    def prefixes(self, ks: list[int]) -> None:
        """Prefix LP bounds for each K' in ``ks`` while they fit; a fleet from each LP's
        duals and, while the gap is open, from their mix with the best plan's duals."""
        for Kp in ks:
            if self.predicted_s(Kp) + self.alloc_s > self.left():
                break
            pb = prefix_bound(self.instance, Kp, time_limit_s=max(1.0, self.left()))
            self.bound = min(self.bound, pb.bound)
            if pb.w[self.srv].sum() > 0:
                self.measured.append((pb.seconds, Kp))
                self.fleet_priced_by(pb.w)
                if self.open() and self.best is not None and self.elapsed() + self.alloc_s < self.budget:
                    wb = self.best.info.get("window_duals")
                    if wb is not None and wb[self.srv].sum() > 0:
                        self.fleet_priced_by(self.weights(pb.w) + self.weights(wb))
            self.history.append({"prefix_steps": Kp, "prefix_bound": pb.bound, "prefix_lp_seconds": pb.seconds,
                                 "prefix_lp_status": pb.lp_status, "bound": self.bound,
                                 "objective": self.best.objective if self.best else float("nan"),
                                 "seconds": self.elapsed()})
            if not self.open() or Kp >= self.instance.steps:
                break

    def late_windows(self, window_lengths: tuple[int, ...], max_rounds: int) -> None:
        """A late bottleneck: bound the pairs around the best plan's worst (a,k) by window
        LPs of the last L steps (up to ``max_rounds`` bottlenecks)."""
        tried: set[tuple[int, int]] = set()
        for _ in range(max_rounds):
            if not self.open() or not self._window_round(_bottleneck_step(self.instance, self.best),
                                                         window_lengths, tried):
                break

    def _window_round(self, k_star: int, window_lengths: tuple[int, ...], tried: set[tuple[int, int]]) -> bool:
        """One bottleneck's window LPs; False when the next LP would not fit."""
        inst = self.instance
        for L in window_lengths:
            if (k_star, L) in tried:
                continue
            tried.add((k_star, L))
            sub_steps = min(inst.battery_steps, k_star + 1) + inst.window_steps - 1 + L
            if self.predicted_s(sub_steps) + self.alloc_s > self.left():
                return False
            pb = prefix_bound(inst, k_star + 1, length=L, time_limit_s=max(1.0, self.left()))
            if pb.w[self.srv].sum() > 0:
                self.measured.append((pb.seconds, sub_steps))
            self.bound = min(self.bound, pb.bound)
            if pb.w[self.srv].sum() > 0 and self.elapsed() + self.alloc_s < self.budget:
                wb = self.best.info.get("window_duals")
                mix = self.weights(pb.w)
                if wb is not None and wb[self.srv].sum() > 0:
                    mix = mix + self.weights(wb)
                self.fleet_priced_by(mix)
            self.history.append({"window_end": k_star + 1, "window_pairs_steps": L, "window_bound": pb.bound,
                                 "window_lp_seconds": pb.seconds, "bound": self.bound,
                                 "objective": self.best.objective, "seconds": self.elapsed()})
            if not self.open():
                break
        return True

    def full_dual(self, iterations: int) -> None:
        """Last: :func:`minimize_dual` on the full horizon, and a fleet from its weights."""
        w = self.best.info.get("window_duals")
        dr = minimize_dual(
            self.instance, self.net, w if w is not None else np.ones_like(self.instance.N),
            target=self.best.objective, iterations=iterations,
            time_limit_s=max(1.0, min(60.0, 0.9 * self.budget - self.elapsed())),
        )
        self.bound = min(self.bound, dr.bound)
        if self.elapsed() + self.alloc_s < self.budget:
            mw, _ = capacity_value(self.instance, dr.w, self.cov_ok)
            self.consider(greedy_fleet(self.instance, self.net, mw))
        self.history.append({"full_dual_bound": dr.bound, "dual_evaluations": dr.evaluations, "bound": self.bound,
                             "objective": self.best.objective, "seconds": self.elapsed()})


def _bottleneck_step(instance: Instance, alloc) -> int:
    """The step k of the servable pair with the smallest μ̄ under ``alloc`` (ties: earliest)."""
    srv = instance.servable()
    mub = instance.mubar_mbps(alloc.allocation.throughput_mbps(instance))
    mub = np.where(srv, np.nan_to_num(mub, nan=np.inf), np.inf)
    a, k = np.unravel_index(int(np.argmin(mub)), mub.shape)
    return int(k)
