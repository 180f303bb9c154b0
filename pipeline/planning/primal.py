"""Integer plans from the restricted path master's LP (issue 19): roundings and a dive.

The path master (:class:`~pipeline.planning.relaxation.PathMaster`) has λ_p ≥ 0 UAVs on
path p with Σ_{p from site r} λ_p = n_r (block ``convexity_eq1_5``).  Any integer λ with
those sums is a plan: λ_p UAVs of site r fly path p (:func:`arcs_from_counts`).

* :func:`largest_remainder`: per site, ⌊λ_p⌋ UAVs on every path, then one more on the
  paths of largest remainder λ_p − ⌊λ_p⌋ until the site's n_r UAVs are placed (the n_r
  paths of largest λ when every λ_p < 1).
* :func:`dive`: LP-guided diving [1, sec. 3]: fix λ_p ≥ ⌊λ_p⌋ on every path, then raise
  by one the bound of the path of largest fractional part (``per_site``: one such path
  per site), re-solve the master LP eq. (10) (simplex, warm from the last basis), repeat
  until every UAV is placed; at most n_r bound changes per site.  Between solves the
  closed share columns of a share pool are priced and the positive ones opened
  (:meth:`~pipeline.planning.master_lp.MasterLP.price_shares`), so the last LP is the
  master's over the fixed flights.

References
----------
[1] T. Berthold, *Primal Heuristics for Mixed Integer Programs*, Diploma thesis,
    TU Berlin (2006).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.planning import highs
from pipeline.planning.relaxation import PathMaster, price

#: λ within this of an integer is that integer (LP tolerances)
INT_TOL = 1e-6


def site_of_paths(master: PathMaster) -> np.ndarray:
    """int (paths,): the start-site index of every path column."""
    return np.asarray(master.path_site, dtype=np.int64)


def largest_remainder(master: PathMaster, lam: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """Integer counts (paths,) with Σ_{p from r} = n_r: ``base`` (default ⌊λ⌋, + INT_TOL)
    plus one UAV on each of the paths of largest remainder λ − base per site (ties: lower
    index) until the site is full; a site whose base exceeds n_r (tolerances) keeps its
    n_r largest-λ paths."""
    lam = np.asarray(lam, dtype=float)
    site = site_of_paths(master)[: len(lam)]
    cnt = np.floor(lam + INT_TOL).astype(np.int64) if base is None else np.asarray(base, dtype=np.int64).copy()
    for i, n_r in enumerate(np.asarray(master.site_uavs, dtype=np.int64)):
        mine = np.flatnonzero(site == i)
        while cnt[mine].sum() > n_r:  # tolerances only: drop from the smallest λ
            j = mine[cnt[mine] > 0][np.argmin(lam[mine][cnt[mine] > 0])]
            cnt[j] -= 1
        need = int(n_r - cnt[mine].sum())
        if need > 0 and len(mine):
            rem = lam[mine] - cnt[mine]
            order = mine[np.lexsort((mine, -rem))]
            for j in range(need):  # more UAVs than paths of positive remainder: cycle
                cnt[order[j % len(order)]] += 1
    return cnt


def arcs_from_counts(master: PathMaster, lam: np.ndarray) -> np.ndarray | None:
    """(D, K) arcs: λ_p UAVs of site r on path p, UAVs of a site in index order; None when
    the counts do not match the UAVs per site."""
    net = master.net
    D = len(net.start_zone)
    arcs = np.empty((D, net.steps), dtype=np.int64)
    for i, z0 in enumerate(master.sites):
        uavs = list(np.flatnonzero(net.start_zone == z0))
        for p in np.flatnonzero(lam > 0):
            if master.path_site[p] != i:
                continue
            for _ in range(int(lam[p])):
                if not uavs:
                    return None
                arcs[uavs.pop(0)] = master.path_arcs[p]
        if uavs:
            return None
    return arcs


@dataclass
class DiveResult:
    """The dive's plan: counts per path, arcs (D, K), the last LP's eq. (10) value
    (``complete``: with every UAV fixed, so the plan's value over the open shares: with
    a share pool a lower estimate of it; else an upper estimate of the dive's) and a log."""

    counts: np.ndarray
    arcs: np.ndarray | None
    lp_value: float
    complete: bool = False  # the last LP had every UAV fixed: lp_value is the plan's (over the open shares)
    info: dict[str, Any] = field(default_factory=dict)
    lam: np.ndarray | None = None  # the last LP's λ per path column (≥ the fixed counts), the rounding's input


def _next_fixes(master: PathMaster, lam: np.ndarray, fixed: np.ndarray, per_site: bool,
                probe: int = 1, batch: int = 1, cap: int | None = None) -> list[np.ndarray]:
    """The bounds to try after one dive: ⌊λ⌋ everywhere, then +1 on the path of largest
    fractional part (per site with room when ``per_site``, at most ``cap`` of these
    raises in all, largest fractions first; else one option per path among the
    ``probe`` largest fractional parts).  Returns the options (new lower bounds)."""
    site = site_of_paths(master)
    n_r = np.asarray(master.site_uavs, dtype=np.int64)
    new = np.maximum(fixed, np.floor(lam + INT_TOL).astype(np.int64))
    room = n_r - np.bincount(site, weights=new, minlength=len(n_r)).astype(np.int64)
    frac = np.where(room[site] > 0, lam - new, -1.0)
    if per_site:
        raises: list[tuple[float, int]] = []  # (fraction, path) of every raise, in site order
        for i in np.flatnonzero(room > 0):
            mine = np.flatnonzero(site == i)
            for _ in range(min(int(batch), int(room[i]))):  # ``batch`` UAVs of the site, largest fractions first
                j = mine[int(np.argmax(frac[mine]))]
                raises.append((float(frac[j]), int(j)))
                frac[j] -= 1.0  # its next UAV competes by λ − count
        if cap is not None and len(raises) > max(int(cap), 1):
            keep = np.lexsort((np.arange(len(raises)), -np.array([r[0] for r in raises])))[: max(int(cap), 1)]
            raises = [raises[i] for i in sorted(keep)]
        for _, j in raises:
            new[j] += 1
        return [new]
    order = np.lexsort((np.arange(len(frac)), -frac))
    cand = [int(j) for j in order[:max(probe, 1)] if frac[j] > INT_TOL] or [int(order[0])]
    out = []
    for j in cand:
        if frac[j] > -1.0:
            opt = new.copy()
            opt[j] += 1
            out.append(opt)
    return out or [new]


def _price_paths(master: PathMaster, row_dual: np.ndarray, tol: float) -> int:
    """Add the best path per site at the duals when its reduced cost is > ``tol``
    (:func:`~pipeline.planning.relaxation.price`): the free UAVs' best flights given the
    fixed ones.  Returns the number added."""
    pr = price(master, master.duals(row_dual))
    return master.add_paths([p for p, rc in zip(pr.paths, pr.reduced_cost, strict=True) if rc > tol])


def _solve_fixed(master: PathMaster, fixed: np.ndarray, deadline: float, *, price_rounds: int,
                 price_shares: bool, log: list[dict[str, Any]]) -> tuple[highs.HighsResult, np.ndarray]:
    """The master LP with λ ≥ ``fixed`` (extended by zeros to the paths added since),
    then up to ``price_rounds`` rounds of pricing paths (and the pool's shares) and
    re-solving.  Returns (the last result, the fixed counts over every path)."""
    h = master.h
    for j in range(price_rounds + 1):
        cols = np.asarray(master.path_cols, dtype=np.int32)
        fixed = np.r_[fixed, np.zeros(len(cols) - len(fixed), dtype=np.int64)]
        h.changeColsBounds(len(cols), cols, fixed.astype(float), np.full(len(cols), highs._INF))
        r = master.solve(deadline - time.perf_counter())
        row = {"fixed": int(fixed.sum()), "t": float(r.objective), "status": r.status,
               "seconds": round(r.solve_seconds, 2), "paths_added": 0, "shares_opened": 0}
        log.append(row)
        if not r.optimal or r.row_dual is None or time.perf_counter() >= deadline:
            break
        if price_shares:
            row["shares_opened"] = master.add_shares(master.price_shares(r.row_dual, 1e-9))
        if j < price_rounds:
            row["paths_added"] = _price_paths(master, r.row_dual, 1e-9 * max(abs(float(r.objective)), 1e-12))
        if row["paths_added"] == 0 and row["shares_opened"] == 0:
            break
    return r, fixed


def dive(master: PathMaster, lam: np.ndarray, *, per_site: bool = False, time_limit_s: float = 120.0,
         price_rounds: int = 0, price_shares: bool = True, probe: int = 1,
         solver: str = "simplex", batch: int = 1, max_lps: int | None = None,
         ipm_tol: float | None = None) -> DiveResult:
    """LP-guided diving from the master LP's λ (module docstring) within ``time_limit_s``;
    ``price_rounds`` > 0: after each bound change, that many rounds of pricing new paths
    for the UAVs not yet fixed (dive-and-price); ``probe`` > 1: each bound change tries
    the ``probe`` paths of largest fractional part and keeps the best LP.  ``solver``:
    the master LP's algorithm in the dive (:meth:`~pipeline.planning.master_lp.MasterLP.use_solver`;
    "auto" = the interior point at full size: measured on the default city, a simplex
    solve of the pooled master from no basis did not end in 200 s; "warm": the first LP by
    the interior point with crossover, the next ones by dual simplex from its basis:
    measured on waves:0, the second LP did not end in 78 s, where the interior point's take
    ~70 s).  ``batch``: with ``per_site``, that many UAVs of each site fixed per LP
    (largest fractions first).  ``max_lps``: at most that many LPs, then the largest
    remainder of the last λ (as on time out); each LP then fixes at most its share of
    the free UAVs, ⌈free / (LPs left + 1)⌉ (the rounding after the last LP counts as a
    step): with one UAV per site, one path per site fixed every UAV before the first LP
    (5 UAVs on the default city: the dive's plan 0.0434 against the paper rounding's
    0.0699, 2 LPs now 0.0699); with 20 UAVs on 7 sites and 2 LPs the share is ≥ 7, one
    per site as before (the city's dive plan unchanged, 0.31833).  ``ipm_tol``: the
    interior point's optimality tolerance during the dive.  On time out, :func:`largest_remainder`
    of the last λ above the bounds so far.  The master's bounds, costs and solver are
    restored (the paths added stay columns)."""
    t0 = time.perf_counter()
    deadline = t0 + time_limit_s
    h, model = master.h, master.model
    n = h.getNumCol()
    lp = h.getLp()
    cost_saved = np.asarray(lp.col_cost_, dtype=float)[:n].copy()
    t_lo = float(np.asarray(lp.col_lower_, dtype=float)[model.t_col])
    saved_solver = master.solver
    c1 = np.zeros(n)
    c1[model.t_col] = 1.0
    n_r = np.asarray(master.site_uavs, dtype=np.int64)
    fixed = np.zeros(len(master.path_cols), dtype=np.int64)
    lam = np.asarray(lam, dtype=float)[: len(fixed)].copy()
    log: list[dict[str, Any]] = []
    value = float("nan")
    complete = False
    tol_saved = float(highs._option(h, "ipm_optimality_tolerance"))
    try:
        if ipm_tol is not None:
            h.setOptionValue("ipm_optimality_tolerance", float(ipm_tol))
        h.changeColsCost(n, np.arange(n, dtype=np.int32), c1)
        h.changeColBounds(model.t_col, 0.0, highs._INF)
        warm = solver == "warm"
        if warm:  # the first LP by the interior point with crossover: a basis for the dual simplex after
            master.use_solver("ipm")
            h.setOptionValue("run_crossover", "on")
        else:
            master.use_solver(solver)
        while time.perf_counter() < deadline and (max_lps is None or len(log) < max_lps):
            fixed = np.r_[fixed, np.zeros(len(master.path_cols) - len(fixed), dtype=np.int64)]
            lam = np.r_[lam, np.zeros(len(fixed) - len(lam))]
            if (np.bincount(site_of_paths(master), weights=fixed, minlength=len(n_r)) >= n_r).all():
                break
            cap = None
            if max_lps is not None:
                free = int(n_r.sum() - fixed.sum())
                cap = -(-free // (max_lps - len(log) + 1))
            options = _next_fixes(master, lam, fixed, per_site, probe, batch, cap)
            if len(options) > 1:  # probing: keep the option of the best LP value (no pricing)
                vals = [_solve_fixed(master, o, deadline, price_rounds=0, price_shares=False, log=log)[0]
                        for o in options]
                best = max(range(len(options)), key=lambda i: vals[i].objective if vals[i].optimal else -np.inf)
                options = [options[best]]
            r, fixed = _solve_fixed(master, options[0], deadline, price_rounds=price_rounds,
                                    price_shares=price_shares, log=log)
            if warm and master.solver != "simplex":  # later bound changes: dual simplex from this basis
                master.use_solver("simplex")
            if r.x is None or not r.optimal:
                break
            value = float(r.objective)
            lam = master.path_flows(r.x)
            complete = bool((np.bincount(site_of_paths(master), weights=fixed, minlength=len(n_r)) >= n_r).all())
        fixed = np.r_[fixed, np.zeros(len(master.path_cols) - len(fixed), dtype=np.int64)]
        lam = np.r_[lam, np.zeros(len(fixed) - len(lam))]
        counts = largest_remainder(master, np.maximum(lam, fixed), base=fixed)
    finally:
        cols = np.asarray(master.path_cols, dtype=np.int32)
        h.changeColsBounds(len(cols), cols, np.zeros(len(cols)), np.full(len(cols), highs._INF))
        h.changeColBounds(model.t_col, t_lo, highs._INF)
        h.changeColsCost(n, np.arange(n, dtype=np.int32), cost_saved)
        master.use_solver(saved_solver)
        h.setOptionValue("ipm_optimality_tolerance", tol_saved)
    return DiveResult(counts=counts, arcs=arcs_from_counts(master, counts), lp_value=value, complete=complete,
                      lam=np.maximum(lam, fixed),
                      info={"dives": len(log), "dive_log": log, "dive_seconds": time.perf_counter() - t0,
                            "paths_added": int(sum(row["paths_added"] for row in log))})


__all__ = ["DiveResult", "arcs_from_counts", "dive", "largest_remainder"]
