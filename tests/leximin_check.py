"""An independent leximin: Ogryczak's ordered sums S_m, one LP each, and brute force over plans.

A test support module that imports nothing from ``pipeline``: its own share variables,
its own μ̄ rows (explicit windows, no running sums) and ``scipy.optimize.linprog``.

The leximin vector θ (the μ̄ of the servable pairs, sorted ascending) of the best
allocation is found from the ordered sums S_m = θ_1 + ... + θ_m: lexicographically
maximise S_1, S_2, ..., each in Ogryczak's LP form [1]

    S_m = max  m·u − Σ_p d_p   s.t.  d_p ≥ u − μ̄_p,  d_p ≥ 0,

keeping S_j ≥ S_j* for every j < m (each with its own u_j, d_j).  Then θ_m = S_m − S_{m−1}.
Over a convex set this equals progressive filling; over plans (not convex) it is the
definition, so :func:`brute_force_leximin` enumerates every plan of a tiny instance
(coverage patterns maximal by inclusion: more coverage never lowers any μ̄) and keeps
the leximin-best vector.

[1] W. Ogryczak, T. Śliwiński, "On solving linear programs with the ordered weighted
    averaging objective", European J. Operational Research 148 (2003).
"""

from __future__ import annotations

import itertools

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


def leximin_vector_lp(T, N, H, cover, servable, tol: float = 1e-7) -> list[float]:
    """The leximin-optimal sorted μ̄ vector on fixed coverage ``cover`` (K, Z) by S_m LPs.

    ``tol``: each earlier S_j* is kept up to ``tol``·max(1, |S_j*|)."""
    M, pairs, var = mubar_rows(T, N, H, cover, servable)
    n, nv = M.shape
    if n == 0:
        return []
    if nv == 0:
        return [0.0] * n
    G, g = capacity_rows(var, *cover.shape)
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


def brute_force_leximin(T, N, H, links, recharge, starts, K, B):
    """The leximin-best sorted μ̄ vector over every plan of the fleet starting at ``starts``.

    Returns (vector, best coverage (K, Z))."""
    Z = T.shape[1]
    srv = ref.servable(T, N, [tuple(x) for x in links], list(recharge), B, H)
    per_uav = []
    for s in starts:
        covers = set()
        for path in uav_paths(Z, links, recharge, s, K, B):
            covers.add(frozenset((k, z) for k, (act, z, _) in enumerate(path) if act == "cover"))
        per_uav.append(covers)
    patterns = set()
    for combo in itertools.product(*per_uav):
        patterns.add(frozenset().union(*combo))
    maximal = [p for p in patterns if not any(p < q for q in patterns)]
    best, best_cov = None, None
    for p in sorted(maximal, key=sorted):
        cover = np.zeros((K, Z))
        for k, z in p:
            cover[k, z] = 1.0
        vec = leximin_vector_lp(T, N, H, cover, srv)
        if best is None or ref.leximin_compare(vec, best) > 0:
            best, best_cov = vec, cover
    return best, best_cov
