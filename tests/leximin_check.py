"""An independent leximin: Ogryczak's ordered sums S_m, one LP each, and brute force over plans.

A test support module that imports nothing from ``pipeline``: its own share variables,
its own μ̄ rows (explicit windows, no running sums) and ``scipy.optimize.linprog``.

The leximin vector θ (the μ̄ of the servable pairs, sorted ascending) of the best
allocation is found from the ordered sums S_m = θ_1 + ... + θ_m: lexicographically
maximise S_1, S_2, ..., each in Ogryczak's LP form [1]

    S_m = max  m·u − Σ_p d_p   s.t.  d_p ≥ u − μ̄_p,  d_p ≥ 0,

keeping S_j ≥ S_j* for every j < m (each with its own u_j, d_j).  Then θ_m = S_m − S_{m−1}.
Over a convex set this equals progressive filling (:func:`leximin_vector_filling`, the
textbook algorithm with one saturation LP per pair, exact to the LPs' tolerance, where
the S_m chain drifts by its kept tolerance); over plans (not convex) it is the
definition, so :func:`brute_force_leximin` enumerates every plan of a tiny instance
(coverage patterns maximal by inclusion: more coverage never lowers any μ̄) and keeps
the leximin-best vector (by filling).

[1] W. Ogryczak, T. Śliwiński, "On solving linear programs with the ordered weighted
    averaging objective", European J. Operational Research 148 (2003).
"""

from __future__ import annotations

import numpy as np
import reference as ref
import scipy.sparse as sp
from scipy.optimize import linprog


def _share_vars(T, N, cover):
    """(a, k, z) of every share variable: N(a,k) > 0, T(a,z) > 0, zone z covered at k."""
    A, K = N.shape
    out = []
    for a in range(A):
        for k in range(K):
            if N[a, k] <= 0:
                continue
            for z in range(T.shape[1]):
                if T[a, z] > 0 and cover[k, z] > 0:
                    out.append((a, k, z))
    return out


def mubar_rows(T, N, H, cover, servable):
    """(M, pairs, var): μ̄ of each servable pair as a row of M over the share variables."""
    var = _share_vars(T, N, cover)
    A, K = N.shape
    pairs = [(a, k) for a in range(A) for k in range(K) if servable[a][k]]
    M = np.zeros((len(pairs), len(var)))
    for i, (a, k) in enumerate(pairs):
        win = [h for h in range(max(0, k - H + 1), k + 1) if N[a, h] > 0]
        for j, (a2, h, z) in enumerate(var):
            if a2 == a and h in win:
                M[i, j] = T[a, z] / N[a, h] / len(win)
    return M, pairs, var


def capacity_rows(var, K, Z):
    """Σ_a s(a,k,z) ≤ 1 for each covered (k,z): (G, rhs)."""
    keys = sorted({(k, z) for _, k, z in var})
    idx = {kz: i for i, kz in enumerate(keys)}
    G = np.zeros((len(keys), len(var)))
    for j, (_, k, z) in enumerate(var):
        G[idx[(k, z)], j] = 1.0
    return G, np.ones(len(keys))


def _fixed_flight_rows(T, N, H, cover, servable):
    """(M, G, g) of the allocation LP on fixed coverage: μ̄ = M s per servable pair and the
    capacity rows G s ≤ g; or the sorted vector itself when it is trivial ([] with no
    servable pair, all zeros with no share variable)."""
    M, _, var = mubar_rows(T, N, H, cover, servable)
    n, nv = M.shape
    if n == 0:
        return []
    if nv == 0:
        return [0.0] * n
    G, g = capacity_rows(var, *cover.shape)
    return M, G, g


def leximin_vector_lp(T, N, H, cover, servable, tol: float = 1e-7) -> list[float]:
    """The leximin-optimal sorted μ̄ vector on fixed coverage ``cover`` (K, Z) by S_m LPs.

    ``tol``: each earlier S_j* is kept up to ``tol``·max(1, |S_j*|)."""
    rows = _fixed_flight_rows(T, N, H, cover, servable)
    if isinstance(rows, list):  # no pair, or no share variable: the vector is known
        return rows
    M, G, g = rows
    n, nv = M.shape
    Ms = sp.csr_matrix(M)
    eye = sp.identity(n, format="csr")
    S_star: list[float] = []
    for m in range(1, n + 1):
        # columns: s (nv), then for j = 1..m: u_j, d_j1..d_jn
        ncol = nv + m * (1 + n)
        blocks_ub = [sp.hstack([sp.csr_matrix(G), sp.csr_matrix((G.shape[0], m * (1 + n)))])]
        b_ub = [g]
        for j in range(1, m + 1):
            left = sp.csr_matrix((n, (j - 1) * (1 + n)))
            right = sp.csr_matrix((n, (m - j) * (1 + n)))
            # u_j − d_jp − μ̄_p ≤ 0
            blocks_ub.append(sp.hstack([-Ms, left, sp.csr_matrix(np.ones((n, 1))), -eye, right]))
            b_ub.append(np.zeros(n))
            if j < m:  # −(j·u_j − Σ_p d_jp) ≤ −S_j*
                row = np.zeros((1, ncol))
                off = nv + (j - 1) * (1 + n)
                row[0, off] = -float(j)
                row[0, off + 1 : off + 1 + n] = 1.0
                blocks_ub.append(sp.csr_matrix(row))
                b_ub.append(np.array([-(S_star[j - 1] - tol * max(1.0, abs(S_star[j - 1])))]))
        c = np.zeros(ncol)
        off = nv + (m - 1) * (1 + n)
        c[off] = -float(m)
        c[off + 1 : off + 1 + n] = 1.0
        lo = np.r_[np.zeros(nv), np.tile(np.r_[-np.inf, np.zeros(n)], m)]
        hi = np.r_[np.ones(nv), np.full(m * (1 + n), np.inf)]
        res = linprog(c, A_ub=sp.vstack(blocks_ub).tocsr(), b_ub=np.concatenate(b_ub),
                      bounds=np.column_stack([lo, hi]), method="highs-ds",
                      options={"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10})
        assert res.status == 0, (m, res.message)
        S_star.append(-float(res.fun))
    return [S_star[0]] + [S_star[m] - S_star[m - 1] for m in range(1, n)]


def uav_paths(n_zones, links, recharge, start, K, B):
    """Every flight of one UAV from ``start`` (battery B): tuples of (action, zone, to) per step."""
    nbrs = [[] for _ in range(n_zones)]
    for z1, z2 in links:
        nbrs[int(z1)].append(int(z2))
    out = []

    def rec(k, z, b, path):
        if k == K:
            out.append(tuple(path))
            return
        if recharge[z]:
            rec(k + 1, z, B, path + [("recharge", z, z)])
        if b >= 1:
            rec(k + 1, z, b - 1, path + [("cover", z, z)])
            for z2 in nbrs[z]:
                rec(k + 1, z2, b - 1, path + [("travel", z, z2)])

    rec(0, int(start), B, [])
    return out


def leximin_vector_filling(T, N, H, cover, servable, rtol: float = 1e-9) -> list[float]:
    """The leximin-optimal sorted μ̄ vector on fixed coverage by progressive filling with a
    saturation LP per pair (the textbook algorithm of Bertsekas & Gallager §6.5.2).

    Level LP: max t with every free pair ≥ t and the fixed ones ≥ their values; then each
    free pair p is tested alone: max μ̄_p with the free pairs ≥ t* (fixed ones kept); p
    is fixed at t* when it cannot exceed t*·(1 + rtol).  Exact to the LPs' tolerance
    (1e-10), unlike the chain of S_m LPs whose kept sums drift."""
    rows = _fixed_flight_rows(T, N, H, cover, servable)
    if isinstance(rows, list):  # no pair, or no share variable: the vector is known
        return rows
    M, G, g = rows
    n, nv = M.shape
    opts = {"primal_feasibility_tolerance": 1e-10, "dual_feasibility_tolerance": 1e-10}
    value = np.full(n, np.nan)
    while np.isnan(value).any():
        free = np.isnan(value)
        fixed = ~free
        # columns: s (nv), t; rows: G s ≤ g; t − M_p s ≤ 0 (free); −M_p s ≤ −v_p (fixed)
        A = np.vstack([np.c_[G, np.zeros(len(g))], np.c_[-M[free], np.ones(free.sum())],
                       np.c_[-M[fixed], np.zeros(fixed.sum())]])
        b = np.r_[g, np.zeros(free.sum()), -value[fixed] * (1 - rtol)]
        c = np.r_[np.zeros(nv), -1.0]
        res = linprog(c, A_ub=A, b_ub=b, bounds=[(0, 1)] * nv + [(0, None)], method="highs-ds", options=opts)
        assert res.status == 0, res.message
        t_star = float(res.x[-1])
        A2 = np.vstack([G, -M[free], -M[fixed]])
        b2 = np.r_[g, np.full(free.sum(), -t_star * (1 - rtol)), -value[fixed] * (1 - rtol)]
        blocked = []
        for p in np.flatnonzero(free):
            r2 = linprog(-M[p], A_ub=A2, b_ub=b2, bounds=[(0, 1)] * nv, method="highs-ds", options=opts)
            assert r2.status == 0, r2.message
            if -r2.fun <= t_star * (1 + 1e3 * rtol) + 1e-12:
                blocked.append(p)
        assert blocked, "no pair blocked at a level (impossible on a convex set)"
        value[blocked] = t_star
    return sorted(value.tolist())


def _cover_masks(n_zones, links, recharge, start, K, B):
    """The coverage sets of one UAV's flights as bit masks (bit k·Z + z), maximal ones only."""
    masks = set()
    for path in uav_paths(n_zones, links, recharge, start, K, B):
        m = 0
        for k, (act, z, _) in enumerate(path):
            if act == "cover":
                m |= 1 << (k * n_zones + z)
        masks.add(m)
    return _maximal(masks)


def _maximal(masks):
    """The masks not strictly contained in another (more coverage never lowers a μ̄)."""
    arr = np.array(sorted(masks), dtype=np.uint64)
    return [int(p) for p in arr if not np.any(((arr & p) == p) & (arr != p))]


def _max_min(T, N, H, cover, srv):
    """Eq. (10) on fixed coverage: one LP (max t, every pair ≥ t)."""
    M, _, var = mubar_rows(T, N, H, cover, srv)
    if M.shape[0] == 0 or M.shape[1] == 0:
        return 0.0
    G, g = capacity_rows(var, *cover.shape)
    A = np.vstack([np.c_[G, np.zeros(len(g))], np.c_[-M, np.ones(M.shape[0])]])
    res = linprog(np.r_[np.zeros(M.shape[1]), -1.0], A_ub=A, b_ub=np.r_[g, np.zeros(M.shape[0])],
                  bounds=[(0, 1)] * M.shape[1] + [(0, None)], method="highs-ds")
    assert res.status == 0, res.message
    return float(res.x[-1])


def brute_force_leximin(T, N, H, links, recharge, starts, K, B, rtol: float = 1e-6):
    """The leximin-best sorted μ̄ vector over every plan of the fleet starting at ``starts``.

    Every fleet coverage pattern (the union of one flight per UAV, maximal by inclusion),
    screened by eq. (10) (one LP each: the best vector's first entry is the best max-min),
    then the survivors' vectors by :func:`leximin_vector_filling`, compared with
    tests/reference.py's leximin order.  Returns (vector, best coverage (K, Z), patterns)."""
    Z = T.shape[1]
    srv = ref.servable(T, N, [tuple(x) for x in links], list(recharge), B, H)
    union = {0}
    for s in starts:
        own = _cover_masks(Z, links, recharge, s, K, B)
        union = {u | m for u in union for m in own}
    patterns = _maximal(union)

    def cover_of(mask):
        cov = np.zeros((K, Z))
        for bit in range(K * Z):
            if mask >> bit & 1:
                cov[bit // Z, bit % Z] = 1.0
        return cov

    first = np.array([_max_min(T, N, H, cover_of(p), srv) for p in patterns])
    top = first.max()
    best, best_cov = None, None
    for i in np.flatnonzero(first >= top * (1 - rtol) - 1e-12):
        cov = cover_of(patterns[i])
        vec = leximin_vector_filling(T, N, H, cov, srv)
        if best is None or ref.leximin_compare(vec, best, rel_tol=1e-9) > 0:
            best, best_cov = vec, cov
    return best, best_cov, len(patterns)
