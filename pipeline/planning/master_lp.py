"""What every restricted master LP of the relaxation shares (issue 19).

Both Dantzig-Wolfe masters of the LP relaxation (eqs. 1-10 with γ, τ, ρ relaxed),
:class:`~pipeline.planning.relaxation.PathMaster` (columns: full-horizon flight paths of
one UAV) and :class:`~pipeline.planning.mission_master.MissionMaster` (columns: missions
between recharges, and waits), are the allocation part of the flow LP of
:func:`~pipeline.planning.flow_model.build_model` (shares s, running sums S, t; blocks
``shares_eq6_7`` with Σ_a s ≤ 1, ``running_sum_eq8``, ``maxmin_eq9_10``), plus

* block ``capacity_eq6``: Σ_a s(a,k,z) − Σ_j cov_j(k,z)·λ_j ≤ 0 (a zone hands out
  spectrum only as far as UAVs cover it; u = Σ_a s eliminated; the column terms are
  added with the columns), and
* one block of flight rows the subclass defines (its rows' bounds given here, their
  coefficients added with the columns).

:class:`MasterLP` builds that LP in one ``highspy.Highs`` object, switches between
simplex and interior point, solves within a time limit and reads the duals α (capacity
rows, ≥ 0) and w (``maxmin_eq9_10``, ≥ 0) by block; the bound U(α, w) of
:func:`~pipeline.planning.dual_search.evaluate` depends on them only, so it is valid for
the whole problem whichever master produced them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp

from pipeline.errors import InstanceError
from pipeline.planning import highs
from pipeline.planning.flow_model import ROW_MAXMIN, FlowModel, build_model
from pipeline.planning.instance import COVER, Instance
from pipeline.planning.network import FlightNetwork
from pipeline.planning.share_pool import SharePool, covered_shares, open_covered, top_zones

ROW_PATH_CAPACITY = "capacity_eq6"

#: master LP algorithms (``master_solver``); "auto": interior point above this many shares
MASTER_SOLVERS = ("auto", "simplex", "ipm")
MASTER_IPM_MIN_SHARES = 60_000

#: ``share_pool="auto"``: a pool of the ``AUTO_POOL_ZONES`` best zones per (a,k) above
#: ``POOL_MIN_SHARES`` share columns, every share open below (:mod:`pipeline.planning.share_pool`).
#: Measured (300 s of stage 1, one thread, load 4-6; docs/benchmarks.md "Share pool"):
#: San Francisco (119k shares) converged in 200 s (LP 19.2293 = bound) where the full
#: master had not in 300 s; the default city (259k) 10 masters, not 5, in 300 s,
#: restricted LP 0.258 against 0.221, bound 0.539 against 0.547.  But ``optimized`` on
#: the city (600 s) with it ended at 0.079 / bound 2.85 (main: 0.2574 / 0.655-0.74), not
#: yet understood: so the default stays None (every share open) and "auto" is opt-in.
POOL_MIN_SHARES = 60_000
AUTO_POOL_ZONES = 1
SharePoolArg = int | None | Literal["auto"]


def pool_zones(share_pool: SharePoolArg, n_shares: int) -> int | None:
    """q of the pool for ``share_pool`` (None: every share open)."""
    if share_pool == "auto":
        return AUTO_POOL_ZONES if n_shares > POOL_MIN_SHARES else None
    return None if share_pool is None else int(share_pool)


def useful_capacity(instance: Instance, net: FlightNetwork) -> np.ndarray:
    """bool (K, Z): coverable (k,z) where some servable-area pair with T > 0 has N > 0
    (elsewhere a covering UAV hands out nothing: no capacity row is needed)."""
    served: np.ndarray = np.asarray(instance.servable().any(axis=1))
    need = ((instance.N > 0) & served[:, None]).T.astype(float) @ (instance.T_mbps > 0).astype(float)
    return net.coverable() & (need > 0)


@dataclass
class MasterDuals:
    """The master's duals read by block: α(k,z) ≥ 0, π on the flight rows (the path
    master: per start site; the mission master: ρ per full-battery site state), w(a,k) ≥ 0."""

    alpha: np.ndarray  # (K, Z)
    pi: np.ndarray  # (flight rows,)
    w: np.ndarray  # (A, K)


class MasterLP:
    """The allocation LP + ``capacity_eq6`` + one block of flight rows (module docstring).

    ``flight_block`` = (name, row_lo, row_hi) of the subclass' flight rows; the rows of
    the block are ``self.rows[name]``.  ``share_pool``: None = every share column open;
    q = only a pool (the q best zones per (a,k), then by pricing:
    :mod:`pipeline.planning.share_pool`); "auto" = a pool of :data:`AUTO_POOL_ZONES`
    above :data:`POOL_MIN_SHARES` shares, all open below (opt-in: see there)."""

    def __init__(
        self, instance: Instance, net: FlightNetwork, flight_block: tuple[str, np.ndarray, np.ndarray], *,
        verbose: bool = False, share_pool: SharePoolArg = None,
    ) -> None:
        self.instance, self.net = instance, net
        self.useful = useful_capacity(instance, net)
        model = build_model(instance, fixed_capacity=self.useful.astype(float))
        self.model: FlowModel = model
        K, Z = instance.steps, instance.n_zones
        self.kz_id = np.full((K, Z), -1, dtype=np.int64)
        self.kz_id[model.kz_k, model.kz_z] = np.arange(len(model.kz_k))
        self.sites, self.site_uavs = np.unique(net.start_zone, return_counts=True)
        name, f_lo, f_hi = flight_block
        n_kz, n_f = len(model.kz_k), len(f_lo)
        m0, n0 = model.A.shape
        s_lo, _ = model.cols["s"]
        # capacity_eq6: Σ_a s(a,k,z) − Σ_j cov_j(k,z) λ_j ≤ 0 (column terms added with the columns)
        cap = sp.csr_matrix(
            (np.ones(len(model.s_a)), (self.kz_id[model.s_k, model.s_z], s_lo + np.arange(len(model.s_a)))),
            shape=(n_kz, n0),
        )
        A = sp.vstack([model.A, cap, sp.csr_matrix((n_f, n0))], format="csc")
        self.rows = dict(model.rows)
        self.rows[ROW_PATH_CAPACITY] = (m0, m0 + n_kz)
        self.rows[name] = (m0 + n_kz, m0 + n_kz + n_f)
        row_lo = np.r_[model.row_lo, np.full(n_kz, -np.inf), np.asarray(f_lo, dtype=float)]
        row_hi = np.r_[model.row_hi, np.zeros(n_kz), np.asarray(f_hi, dtype=float)]
        self.n_base_cols = n0
        self.h = highs.new_highs(verbose)
        highs._set_options(self.h, verbose=verbose, presolve=True, solver="simplex")
        q = pool_zones(share_pool, len(model.s_a))
        col_hi = model.col_hi
        self.pool: SharePool | None = None
        self.share_q = None if q is None else int(q)
        if q is not None:  # share columns by pricing (pipeline.planning.share_pool)
            self.pool = SharePool(self.h, A[:, s_lo : s_lo + len(model.s_a)], s_lo, top_zones(model, int(q)))
            col_hi = col_hi.copy()
            col_hi[s_lo : s_lo + len(model.s_a)] = self.pool.closed_bounds()
        self.h.passModel(highs.highs_lp(model.c, A, row_lo, row_hi, model.col_lo, col_hi))
        self.solver = "simplex"
        self.worst: dict[str, int] = {}
        #: :meth:`open_zones_on_add`: per (a,k), the q best shares on every useful (k,z) a
        #: column covers are opened as the columns are added (None: only by pricing)
        self.open_zones: int | None = None
        self._covered = np.zeros((K, Z), dtype=bool)

    # columns ------------------------------------------------------------------------
    def cover_rows(self, arcs: np.ndarray) -> np.ndarray:
        """Row indices of ``capacity_eq6`` for the useful (k,z) the arcs cover (each once)."""
        net = self.net
        cov = arcs[net.arc_kind[arcs] == COVER]
        ids = self.kz_id[net.arc_k[cov], net.arc_z[cov]]
        return self.rows[ROW_PATH_CAPACITY][0] + np.unique(ids[ids >= 0])

    def _add_cols(self, index: list[list[int]], values: list[list[float]]) -> int:
        """Append columns (cost 0, λ ≥ 0), one per (row indices, coefficients); returns
        the index of the first."""
        first = self.h.getNumCol()
        n = len(index)
        if n:
            starts = np.cumsum([0] + [len(i) for i in index[:-1]])
            self.h.addCols(
                n, np.zeros(n), np.zeros(n), np.full(n, highs._INF), int(sum(len(i) for i in index)),
                starts.astype(np.int32), np.concatenate([np.asarray(i, np.int32) for i in index]).astype(np.int32),
                np.concatenate([np.asarray(v, np.float64) for v in values]),
            )
            self._open_on_add(np.concatenate([np.asarray(i, np.int64) for i in index]))
        return first

    def open_zones_on_add(self, q: int | None) -> int:
        """From now on, open per (a,k) the pool's ``q`` best shares on every useful (k,z)
        a column covers, as the columns are added (None: stop); the columns already in
        the master count at once.  Opening is monotone, so the shares open always include,
        per (a,k), the ``q`` best on the (k,z) the columns cover (a top-q zone of the
        union is a top-q zone of every subset holding it).  Returns the shares opened now."""
        self.open_zones = None if q is None or self.pool is None else int(q)
        if self.open_zones is None or not self._covered.any():
            return 0
        return open_covered(self.pool, self.model, self._covered & self.useful, self.open_zones)  # type: ignore[arg-type]

    def open_after(self, q: int) -> int:
        """The shares :meth:`open_zones_on_add` (``q``) would leave open now (nothing is changed)."""
        if self.pool is None:
            return len(self.model.s_a)
        want = top_zones(self.model, int(q), covered_shares(self.model, self._covered & self.useful))
        return int((self.pool.open | want).sum())

    def _open_on_add(self, rows: np.ndarray) -> None:
        """Record the (k,z) of the ``capacity_eq6`` rows among ``rows`` as covered; with
        :attr:`open_zones`, open the shares on newly covered cells' pairs."""
        lo, hi = self.rows[ROW_PATH_CAPACITY]
        kz = rows[(rows >= lo) & (rows < hi)] - lo
        k, z = self.model.kz_k[kz], self.model.kz_z[kz]
        new = not self._covered[k, z].all()
        self._covered[k, z] = True
        if new and self.open_zones is not None and self.pool is not None:
            open_covered(self.pool, self.model, self._covered & self.useful, self.open_zones)

    def open_covered_shares(self, arcs: list[np.ndarray]) -> int:
        """Open, per (a,k), the pool's q best shares on the useful (k,z) the paths ``arcs``
        cover (:func:`~pipeline.planning.share_pool.open_covered`)."""
        if self.pool is None or self.share_q is None or not arcs:
            return 0
        K, Z = self.instance.steps, self.instance.n_zones
        covered = np.zeros((K, Z), dtype=bool)
        for a in arcs:
            cov = a[self.net.arc_kind[a] == COVER]
            covered[self.net.arc_k[cov], self.net.arc_z[cov]] = True
        return open_covered(self.pool, self.model, covered & self.useful, self.share_q)

    def price_shares(self, row_dual: np.ndarray, tol: float) -> np.ndarray:
        """The closed shares with a reduced cost > ``tol`` at the row duals (best first,
        capped; :meth:`~pipeline.planning.share_pool.SharePool.price`); none without a pool."""
        if self.pool is None:
            return np.zeros(0, dtype=np.int64)
        return self.pool.price(row_dual, tol)

    def add_shares(self, shares: np.ndarray) -> int:
        """Open the shares (indices into the share block); returns how many were closed."""
        return 0 if self.pool is None or not len(shares) else self.pool.add(shares)

    # solving ------------------------------------------------------------------------
    def use_solver(self, name: str) -> None:
        """``"simplex"`` (vertex solutions, warm re-solves from the last basis) or
        ``"ipm"`` (HiGHS' interior point without crossover, every solve from scratch:
        duals near the centre of the optimal dual face, the interior-point stabilisation
        of Rousseau, Gendreau & Feillet, "Interior point stabilization for column
        generation", Oper. Res. Lett. 35 (2007)).  ``"auto"``: ipm above
        ``MASTER_IPM_MIN_SHARES`` share variables.  Measured on the default city (one
        thread, machine load 3-5): the first master 117 s by simplex, 24 s by ipm; the
        next two ipm masters 12 s and 23 s, where warm simplex re-solves took > 100 s."""
        if name not in MASTER_SOLVERS:
            raise InstanceError(f"master_solver={name!r}; expected one of {MASTER_SOLVERS}", field="master_solver")
        if name == "auto":
            name = "ipm" if len(self.model.s_a) > MASTER_IPM_MIN_SHARES else "simplex"
        self.solver = name
        highs.set_solver(self.h, name)
        self.h.setOptionValue("run_crossover", "off" if name == "ipm" else "on")

    def solve(self, time_limit_s: float | None = None, *, cold: bool = False) -> highs.HighsResult:
        """Re-solve from the last basis (``cold``: from scratch, with presolve: measured
        faster right after a master whose t was 0, where the new paths change the whole
        optimal face: 24 s cold against 151 s warm on a 150-area random instance)."""
        highs.set_time_limit(self.h, None if time_limit_s is None else max(time_limit_s, 1.0))
        if cold:
            self.h.clearSolver()
        n = self.h.getNumCol()
        return highs.run(self.h, is_mip=False, size=(self.h.getNumRow(), n, 0))

    def block_duals(self, row_dual: np.ndarray, flight_block: str) -> MasterDuals:
        """α, π (the rows of ``flight_block``), w from HiGHS' row duals (maximisation: a
        binding ≤ row has a dual ≥ 0)."""
        K, Z = self.instance.steps, self.instance.n_zones
        lo, hi = self.rows[ROW_PATH_CAPACITY]
        alpha = np.zeros((K, Z))
        alpha[self.model.kz_k, self.model.kz_z] = np.maximum(row_dual[lo:hi], 0.0)
        lo, hi = self.rows[flight_block]
        pi = row_dual[lo:hi].copy()
        w = np.zeros((self.instance.n_areas, K))
        srv_a, srv_k = np.nonzero(self.instance.servable())
        lo, hi = self.rows[ROW_MAXMIN]
        w[srv_a, srv_k] = np.abs(row_dual[lo:hi])
        return MasterDuals(alpha=alpha, pi=pi, w=w)


__all__ = ["AUTO_POOL_ZONES", "MASTER_SOLVERS", "POOL_MIN_SHARES", "ROW_PATH_CAPACITY", "MasterDuals", "MasterLP",
           "SharePoolArg", "pool_zones", "useful_capacity"]
