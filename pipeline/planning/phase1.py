"""Phase 1 of the path master: first columns that cover every servable pair (issue 19).

Eq. (10) is a max-min over the servable pairs (a,k): μ̄(a,k) > 0 only if some step h of
its window [k−H+1, k] with N(a,h) > 0 has a zone z with T(a,z) > 0 covered at h (eqs.
(8)-(9): μ(a,h) = Σ_z T(a,z)·s(a,h,z)/N(a,h), and s(a,h,z) needs cover at (h,z), eq.
(6)).  So the restricted master's LP is 0 as long as one servable pair is covered by no
column, whatever fractional fleet of its columns it picks, and its duals w are then
arbitrary (the bound U(α, w) of :func:`~pipeline.planning.lagrangian.lagrangian_bound`
at them is useless).  Measured on ``late-decay:0`` (43,144 servable pairs): the greedy
first columns leave 14,627 pairs uncovered and the master stayed at LP 0 for a whole
600 s stage 1.

The LP relaxation of the whole problem is > 0 exactly when every servable pair is
*coverable*: some cover arc of the flight network sits at a (h,z) that serves it
(a fractional fleet of one path per pair, each with weight n_r/P, covers every pair).
:func:`covering_paths` adds paths until every coverable pair has a column that covers
it (greedy set cover: each path is the longest path with weight, on a cover arc (h,z),
the number of uncovered pairs covering (h,z) would serve), so the master's first LP is
already > 0 where the full LP is.
"""

from __future__ import annotations

import numpy as np

from pipeline.planning.dual_search import Master, trace_paths
from pipeline.planning.instance import COVER, Instance
from pipeline.planning.network import FlightNetwork, longest_path

#: at most this many covering paths (a safeguard: each covers ≥ 1 new pair)
MAX_COVERING_PATHS = 2000


def covered_kz(net: FlightNetwork, paths: list[np.ndarray], K: int, Z: int) -> np.ndarray:
    """bool (K, Z): the (k,z) some path of ``paths`` (arcs (K,)) covers."""
    out = np.zeros((K, Z), dtype=bool)
    for arcs in paths:
        ca = arcs[net.arc_kind[arcs] == COVER]
        out[net.arc_k[ca], net.arc_z[ca]] = True
    return out


def served_steps(instance: Instance, cover_kz: np.ndarray) -> np.ndarray:
    """bool (A, K): steps h at which covering the (h,z) of ``cover_kz`` can serve area a
    (N(a,h) > 0 and some covered z has T(a,z) > 0: μ(a,h) > 0 is possible, eq. 8)."""
    hit = (instance.T_mbps > 0).astype(np.float64) @ cover_kz.T.astype(np.float64) > 0  # (A, K)
    return np.asarray(hit & (instance.N > 0))


def pairs_covered(instance: Instance, cover_kz: np.ndarray) -> np.ndarray:
    """bool (A, K): servable pairs (a,k) whose window [k−H+1, k] has a step served by the
    cover ``cover_kz`` (μ̄(a,k) > 0 is possible, eq. 9)."""
    H = instance.window_steps
    c = np.cumsum(served_steps(instance, cover_kz), axis=1)
    shifted = np.zeros_like(c)
    shifted[:, H:] = c[:, :-H]
    return np.asarray(((c - shifted) > 0) & instance.servable())


def uncovered_pairs(instance: Instance, net: FlightNetwork, paths: list[np.ndarray]) -> np.ndarray:
    """bool (A, K): servable pairs no path of ``paths`` covers."""
    cov = covered_kz(net, paths, instance.steps, instance.n_zones)
    return np.asarray(instance.servable() & ~pairs_covered(instance, cov))


def coverable_pairs(instance: Instance, net: FlightNetwork) -> np.ndarray:
    """bool (A, K): servable pairs some path of the flight network can cover (the full
    LP relaxation is > 0 iff this is every servable pair)."""
    return pairs_covered(instance, net.coverable())


def pair_weight(instance: Instance, uncovered: np.ndarray) -> np.ndarray:
    """float (K, Z): how many ``uncovered`` pairs covering (h,z) would cover: Σ_a
    [T(a,z) > 0]·[N(a,h) > 0]·#{uncovered k ∈ [h, h+H−1]} (window forward sum)."""
    H = instance.window_steps
    u = uncovered.astype(np.float64)
    c = np.cumsum(u[:, ::-1], axis=1)[:, ::-1]  # c[h] = Σ_{k ≥ h} u
    fwd = c.copy()
    if H < c.shape[1]:
        fwd[:, :-H] -= c[:, H:]
    fwd[instance.N <= 0] = 0.0
    return np.asarray(fwd.T @ (instance.T_mbps > 0).astype(np.float64))  # (K, Z)


def covering_paths(
    master: Master, paths: list[np.ndarray], *, max_paths: int = MAX_COVERING_PATHS,
) -> list[tuple[int, np.ndarray]]:
    """Paths (site index, arcs) that, with ``paths``, cover every coverable servable pair.

    Greedy set cover: each round the longest path (:func:`~pipeline.planning.network.longest_path`)
    with weight :func:`pair_weight` of the pairs still uncovered on the cover arcs, from the
    start site where it is longest; the pairs it covers leave the weight.  One
    backward pass a path; stops when every coverable pair is covered or ``max_paths``."""
    inst, net = master.instance, master.net
    K, Z = inst.steps, inst.n_zones
    cover = net.arc_kind == COVER
    cov = covered_kz(net, paths, K, Z)
    target = coverable_pairs(inst, net)
    left = target & ~pairs_covered(inst, cov)
    out: list[tuple[int, np.ndarray]] = []
    starts = np.array([int(net.state_id[0, int(z0), net.battery_steps]) for z0 in master.sites])
    while left.any() and len(out) < max_paths:
        weight = np.where(cover, pair_weight(inst, left)[net.arc_k, net.arc_z], 0.0)
        _, V = longest_path(net, weight)
        i = int(np.argmax(V[starts]))
        if V[starts[i]] <= 0:
            break  # nothing reachable left (cannot happen for coverable pairs)
        _, arcs = trace_paths(master, weight, V)[i]
        out.append((i, arcs))
        ca = arcs[cover[arcs]]
        cov[net.arc_k[ca], net.arc_z[ca]] = True
        left = target & ~pairs_covered(inst, cov)
    return out


__all__ = ["MAX_COVERING_PATHS", "coverable_pairs", "covered_kz", "covering_paths", "pair_weight",
           "pairs_covered", "served_steps", "uncovered_pairs"]
