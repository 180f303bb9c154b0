"""The paper's problem (eqs. 1-10) as one sparse LP / MILP over the fleet flow.

Columns (named blocks, ``FlowModel.cols``):

* ``arc``: the flight arcs of :mod:`pipeline.planning.network` (integral in the MILP):
  cover γ, travel τ, recharge ρ summed over the identical UAVs;
* ``u``: u(k,z) ∈ [0, 1], the spectrum zone z can hand out at step k;
* ``s``: s(a,k,z) = Σ_d φ(a,d,k,z) ∈ [0, 1], the shares (eqs. 6-7 summed over d);
* ``mu`` (window ``"direct"``): μ(a,k) (eq. 8); ``S`` (window ``"cumsum"``): the
  running sum S(a,k) = Σ_{h ≤ k} μ(a,h);
* ``t``: the max-min value (eq. 10).

Rows (named blocks, ``FlowModel.rows``; read duals and slacks by these names):

* :data:`ROW_FLEET`  ``fleet_eq1_5``: flow conservation over the flight network (one
  action per UAV and step, continuity, battery: eqs. 1-5), the fleet leaving its start
  sites at step 0;
* :data:`ROW_CAPACITY` ``capacity_eq6``: u(k,z) − Σ_b cover(k,z,b) ≤ 0 (a zone hands
  out spectrum only while covered: eq. 6 summed over the UAVs; u ≤ 1 is eq. 7's bound);
* :data:`ROW_SHARES` ``shares_eq6_7``: Σ_a s(a,k,z) − u(k,z) ≤ 0, or ≤ min(1, c(k,z))
  on fixed flights (eqs. 6-7 summed over d: exact, since the zone's own limit ≤ 1 binds);
* :data:`ROW_MU` ``mu_eq8``: μ(a,k) − Σ_z T(a,z)/N(a,k)·s(a,k,z) = 0 (direct window), or
  :data:`ROW_RUNNING_SUM` ``running_sum_eq8``: S(a,k) − S(a,k−1) − Σ_z T/N·s = 0;
* :data:`ROW_MAXMIN` ``maxmin_eq9_10``: μ̄(a,k) − t ≥ 0 on every servable (a,k), μ̄ the
  contract's window mean (eq. 9) written with the μ terms or the running sums.

:class:`RowBlocks` assembles the rows block by block (linopy's named constraint blocks);
:func:`build_model` and :func:`build_pooled_model` share its builders for the fleet,
capacity, running-sum and max-min blocks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from pipeline.errors import InstanceError
from pipeline.planning.instance import COVER, Instance, window_counts
from pipeline.planning.network import FlightNetwork, build_network, network_rows

#: row block names, each citing the paper's equations it encodes
ROW_FLEET = "fleet_eq1_5"
ROW_CAPACITY = "capacity_eq6"
ROW_SHARES = "shares_eq6_7"
ROW_MU = "mu_eq8"
ROW_RUNNING_SUM = "running_sum_eq8"
ROW_MAXMIN = "maxmin_eq9_10"
ROW_POOL = "pooled_capacity_eq6_7"
ROW_POOL_AREA = "pooled_area_eq6_7"


class RowBlocks:
    """The rows of a sparse LP, assembled in named blocks.

    ``block(name, size, lo, hi)`` opens a block of ``size`` rows with bounds ``lo ≤ row ≤
    hi`` and returns its first row index; ``add(rows, cols, vals)`` adds coefficients
    (rows are absolute indices); ``blocks[name] = (first, stop)``.  ``matrix(n_cols)``
    gives the CSC matrix (duplicates summed).
    """

    def __init__(self) -> None:
        self.blocks: dict[str, tuple[int, int]] = {}
        self.n_rows = 0
        self._r: list[np.ndarray] = []
        self._c: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self._lo: list[np.ndarray] = []
        self._hi: list[np.ndarray] = []

    def block(self, name: str, size: int, lo: Any, hi: Any) -> int:
        if name in self.blocks:
            raise ValueError(f"row block {name!r} defined twice")
        first = self.n_rows
        self.blocks[name] = (first, first + int(size))
        self._lo.append(np.broadcast_to(np.asarray(lo, dtype=float), (int(size),)).copy())
        self._hi.append(np.broadcast_to(np.asarray(hi, dtype=float), (int(size),)).copy())
        self.n_rows += int(size)
        return first

    def add(self, rows: Any, cols: Any, vals: Any) -> None:
        self._r.append(np.asarray(rows, dtype=np.int64))
        self._c.append(np.asarray(cols, dtype=np.int64))
        self._v.append(np.asarray(vals, dtype=float))

    def matrix(self, n_cols: int) -> sp.csc_matrix:
        def cat(parts: Sequence[np.ndarray], dtype: Any) -> np.ndarray:
            return np.concatenate(parts) if parts else np.zeros(0, dtype)

        A = sp.csc_matrix(
            (cat(self._v, float), (cat(self._r, np.int64), cat(self._c, np.int64))), shape=(self.n_rows, n_cols)
        )
        A.sum_duplicates()
        return A

    @property
    def row_lo(self) -> np.ndarray:
        return np.concatenate(self._lo) if self._lo else np.zeros(0)

    @property
    def row_hi(self) -> np.ndarray:
        return np.concatenate(self._hi) if self._hi else np.zeros(0)


@dataclass
class FlowModel:
    """The assembled model ``max c·x, row_lo ≤ A x ≤ row_hi, col_lo ≤ x ≤ col_hi``.

    ``cols`` and ``rows`` map block names to (first, stop) offsets (module docstring);
    only the ``arc`` block is integer in the MILP.  ``kz_k, kz_z`` list the coverable
    (k,z) in the order of the ``u`` columns and of the capacity and share rows; ``s_a,
    s_k, s_z, s_T`` the share columns (the pooled model: ``y`` columns, ``s_z`` empty).
    """

    network: FlightNetwork | None
    A: sp.csc_matrix
    c: np.ndarray
    row_lo: np.ndarray
    row_hi: np.ndarray
    col_lo: np.ndarray
    col_hi: np.ndarray
    integrality: np.ndarray | None
    cols: dict[str, tuple[int, int]]
    kz_k: np.ndarray
    kz_z: np.ndarray
    s_a: np.ndarray
    s_k: np.ndarray
    s_z: np.ndarray
    s_T: np.ndarray
    servable_pairs: int
    window: str
    rows: dict[str, tuple[int, int]] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def size(self) -> dict:
        return {
            "rows": int(self.A.shape[0]),
            "cols": int(self.A.shape[1]),
            "nnz": int(self.A.nnz),
            "arcs": 0 if self.network is None else self.network.n_arcs,
            "states": 0 if self.network is None else self.network.n_states,
            "share_vars": int(len(self.s_a)),
            "servable_pairs": int(self.servable_pairs),
            "window": self.window,
        }

    def block(self, x: np.ndarray, name: str) -> np.ndarray:
        """The values of column block ``name`` in a solution ``x``."""
        lo, hi = self.cols[name]
        return x[lo:hi]

    def row_block(self, y: np.ndarray, name: str) -> np.ndarray:
        """The values of row block ``name`` in a row vector ``y`` (duals, activities)."""
        lo, hi = self.rows[name]
        return y[lo:hi]

    @property
    def t_col(self) -> int:
        return self.cols["t"][0]


# ---------------------------------------------------------------------------------------
# the row blocks both models share
# ---------------------------------------------------------------------------------------
def _fleet_rows(rb: RowBlocks, net: FlightNetwork, drones: int, arc_col0: int) -> None:
    """Block ``fleet_eq1_5``: the flight network's conservation rows (eqs. 1-5)."""
    M, lo, hi = network_rows(net, drones)
    r0 = rb.block(ROW_FLEET, M.shape[0], lo, hi)
    rb.add(M.row + r0, M.col + arc_col0, M.data)


def _capacity_rows(
    rb: RowBlocks, net: FlightNetwork, kz_id: np.ndarray, n_kz: int, arc_col0: int, u_col0: int
) -> None:
    """Block ``capacity_eq6``: u(k,z) − Σ_b cover(k,z,b) ≤ 0 for every coverable (k,z)."""
    r0 = rb.block(ROW_CAPACITY, n_kz, -np.inf, 0.0)
    cov = np.flatnonzero(net.arc_kind == COVER)
    rb.add(r0 + kz_id[net.arc_k[cov], net.arc_z[cov]], cov + arc_col0, -np.ones(len(cov)))
    rb.add(r0 + np.arange(n_kz), u_col0 + np.arange(n_kz), np.ones(n_kz))


def _running_sum_rows(
    rb: RowBlocks, S_areas: np.ndarray, S_id: np.ndarray, K: int, S_col0: int,
    v_a: np.ndarray, v_k: np.ndarray, v_col0: int, coef: np.ndarray,
) -> None:
    """Block ``running_sum_eq8``: S(a,k) − S(a,k−1) − Σ coef·v = 0, one row per (a,k) of
    the areas in ``S_areas`` (v: the share or throughput columns of step k, coef = T/N or 1/N)."""
    nSa = len(S_areas) * K
    r0 = rb.block(ROW_RUNNING_SUM, nSa, 0.0, 0.0)
    Sa_all = np.repeat(S_areas, K)
    Sk_all = np.tile(np.arange(K), len(S_areas))
    rb.add(r0 + np.arange(nSa), S_col0 + np.arange(nSa), np.ones(nSa))
    prev = Sk_all >= 1
    rb.add(r0 + np.flatnonzero(prev), S_col0 + S_id[Sa_all[prev], Sk_all[prev] - 1], -np.ones(int(prev.sum())))
    rb.add(r0 + S_id[v_a, v_k], v_col0 + np.arange(len(v_a)), -coef)


def _maxmin_rows_running_sum(
    rb: RowBlocks, S_col0: int, S_id: np.ndarray, srv_a: np.ndarray, srv_k: np.ndarray,
    n_window: np.ndarray, H: int, t_col: int,
) -> None:
    """Block ``maxmin_eq9_10`` in running-sum form, one row per servable (a,k):

    (S(a,k) − S(a,k−H)) / n(a,k) − t ≥ 0, with n the number of window steps with
    vehicles (the contract's mean, eq. 9) and t the max-min value (eq. 10)."""
    nR = len(srv_a)
    r0 = rb.block(ROW_MAXMIN, nR, 0.0, np.inf)
    inv_n = 1.0 / n_window
    rb.add(r0 + np.arange(nR), S_col0 + S_id[srv_a, srv_k], inv_n)
    back = srv_k - H >= 0
    rb.add(r0 + np.flatnonzero(back), S_col0 + S_id[srv_a[back], srv_k[back] - H], -inv_n[back])
    rb.add(r0 + np.arange(nR), np.full(nR, t_col), -np.ones(nR))


def _maxmin_rows_direct(
    rb: RowBlocks, mu_col0: int, mu_id: np.ndarray, N: np.ndarray, srv_a: np.ndarray, srv_k: np.ndarray,
    n_window: np.ndarray, H: int, t_col: int,
) -> None:
    """Block ``maxmin_eq9_10`` listing the window's μ terms: (1/n) Σ_{h ∈ W, N > 0} μ(a,h) − t ≥ 0."""
    nR = len(srv_a)
    r0 = rb.block(ROW_MAXMIN, nR, 0.0, np.inf)
    inv_n = 1.0 / n_window
    for j in range(H):
        h = srv_k - j
        ok = h >= 0
        ok[ok] = N[srv_a[ok], h[ok]] > 0
        rb.add(r0 + np.flatnonzero(ok), mu_col0 + mu_id[srv_a[ok], h[ok]], inv_n[ok])
    rb.add(r0 + np.arange(nR), np.full(nR, t_col), -np.ones(nR))


def _area_step_ids(areas: np.ndarray, n_areas: int, K: int) -> np.ndarray:
    """int (A, K): column offset of (a,k) within a per-area-and-step block (−1 elsewhere)."""
    ids = np.full((n_areas, K), -1, dtype=np.int64)
    ids[areas[:, None], np.arange(K)[None, :]] = np.arange(len(areas) * K).reshape(len(areas), K)
    return ids


def _coverable_ids(kz_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(kz_k, kz_z, kz_id): the coverable (k,z) in row-major order and their index."""
    kz_k, kz_z = np.nonzero(kz_mask)
    kz_id = np.full(kz_mask.shape, -1, dtype=np.int64)
    kz_id[kz_k, kz_z] = np.arange(len(kz_k))
    return kz_k, kz_z, kz_id


def _share_columns(
    N: np.ndarray, pmask: np.ndarray, served_area: np.ndarray, kz_mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(s_a, s_k, s_z): a share variable for each (a,k,z) with N(a,k) > 0, the area in the
    objective, the pair allowed and (k,z) coverable; ordered by step, then pair."""
    K = N.shape[1]
    pa, pz = np.nonzero(pmask & served_area[:, None])
    s_a, s_k, s_z = [], [], []
    for k in range(K):
        ok = (N[pa, k] > 0) & kz_mask[k, pz]
        s_a.append(pa[ok])
        s_z.append(pz[ok])
        s_k.append(np.full(int(ok.sum()), k, dtype=np.int64))

    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, np.int64)

    return cat(s_a), cat(s_k), cat(s_z)


def _window_form(window: str, H: int) -> str:
    """``"direct"`` or ``"cumsum"`` (``"auto"``: cumsum when H > 4)."""
    if window == "auto":
        return "cumsum" if H > 4 else "direct"
    if window not in ("direct", "cumsum"):
        raise InstanceError(f"window={window!r}; expected 'direct', 'cumsum' or 'auto'", field="window")
    return window


def _pair_mask(T: np.ndarray, pair_mask: np.ndarray | None) -> np.ndarray:
    """bool (A, Z): the (a,z) pairs that get share variables: T(a,z) > 0 and ``pair_mask``."""
    pmask = T > 0
    if pair_mask is not None:
        if pair_mask.shape != T.shape:
            raise InstanceError(f"pair_mask has shape {pair_mask.shape}, expected {T.shape}", field="pair_mask")
        pmask = pmask & pair_mask
    return pmask


# ---------------------------------------------------------------------------------------
# the whole LP / MILP
# ---------------------------------------------------------------------------------------
def build_model(
    instance: Instance,
    *,
    network: FlightNetwork | None = None,
    fixed_capacity: np.ndarray | None = None,
    integral: bool = False,
    pair_mask: np.ndarray | None = None,
    window: str = "auto",
) -> FlowModel:
    """Assemble the LP (or MILP with ``integral=True``) of the module docstring.

    With ``fixed_capacity`` (float (K, Z): min(1, number of UAVs covering z at k)) the
    flights are fixed and no network is built: this is the spectrum-allocation LP on
    fixed flights (``allocate_spectrum``).  ``pair_mask`` (bool (A, Z)) restricts the
    (a,z) pairs that get share variables (default: T(a,z) > 0).  ``window`` is
    ``"direct"`` (μ̄ rows list the |W| μ terms), ``"cumsum"`` (running sums S(a,k),
    three terms per μ̄ row) or ``"auto"`` (cumsum when H > 4).
    """
    A_, K, Z = instance.n_areas, instance.steps, instance.n_zones
    H = instance.window_steps
    window = _window_form(window, H)
    T, N = instance.T_mbps, instance.N
    pmask = _pair_mask(T, pair_mask)

    # the (k, z) at which capacity may exist
    net: FlightNetwork | None
    if fixed_capacity is not None:
        net = None
        cap_kz = np.asarray(fixed_capacity, dtype=float)
        if cap_kz.shape != (K, Z):
            raise InstanceError(f"capacity has shape {cap_kz.shape}, expected {(K, Z)}", field="capacity")
        kz_mask = cap_kz > 0
    else:
        net = network if network is not None else build_network(instance)
        kz_mask = net.coverable()
    kz_k, kz_z, kz_id = _coverable_ids(kz_mask)
    n_kz = len(kz_k)

    servable = instance.servable()
    served_area: np.ndarray = np.asarray(servable.any(axis=1))
    s_a, s_k, s_z = _share_columns(N, pmask, served_area, kz_mask)
    s_T = T[s_a, s_z]
    nS = len(s_a)

    # column blocks
    cols: dict[str, tuple[int, int]] = {}
    off = 0
    n_arc = 0 if net is None else net.n_arcs
    for name, size in (("arc", n_arc), ("u", n_kz if net is not None else 0), ("s", nS)):
        cols[name] = (off, off + size)
        off += size
    n_window = window_counts(N, H)
    srv_a, srv_k = np.nonzero(servable)
    if window == "direct":
        mu_a, mu_k = np.nonzero((N > 0) & served_area[:, None])
        mu_id = np.full((A_, K), -1, dtype=np.int64)
        mu_id[mu_a, mu_k] = np.arange(len(mu_a))
        cols["mu"] = (off, off + len(mu_a))
        off += len(mu_a)
    else:
        S_areas = np.flatnonzero(served_area)
        S_id = _area_step_ids(S_areas, A_, K)
        cols["S"] = (off, off + len(S_areas) * K)
        off += len(S_areas) * K
    cols["t"] = (off, off + 1)
    n_cols = off + 1
    t_col = off

    rb = RowBlocks()
    if net is not None:
        _fleet_rows(rb, net, instance.drones, cols["arc"][0])
        _capacity_rows(rb, net, kz_id, n_kz, cols["arc"][0], cols["u"][0])
    # Σ_a s(a,k,z) − u(k,z) ≤ 0   (or ≤ the fixed capacity)
    r0 = rb.block(ROW_SHARES, n_kz, -np.inf,
                  0.0 if net is not None else np.minimum(1.0, cap_kz[kz_k, kz_z]))
    rb.add(r0 + kz_id[s_k, s_z], cols["s"][0] + np.arange(nS), np.ones(nS))
    if net is not None:
        rb.add(r0 + np.arange(n_kz), cols["u"][0] + np.arange(n_kz), -np.ones(n_kz))
    # μ (eq. 8) and the window rows (eqs. 9-10)
    coef = s_T / N[s_a, s_k]  # T(a,z)/N(a,k), eq. (8)
    if window == "direct":
        nM = len(mu_a)
        r0 = rb.block(ROW_MU, nM, 0.0, 0.0)
        rb.add(r0 + mu_id[s_a, s_k], cols["s"][0] + np.arange(nS), -coef)
        rb.add(r0 + np.arange(nM), cols["mu"][0] + np.arange(nM), np.ones(nM))
        _maxmin_rows_direct(rb, cols["mu"][0], mu_id, N, srv_a, srv_k, n_window[srv_a, srv_k], H, t_col)
    else:
        _running_sum_rows(rb, S_areas, S_id, K, cols["S"][0], s_a, s_k, cols["s"][0], coef)
        _maxmin_rows_running_sum(rb, cols["S"][0], S_id, srv_a, srv_k, n_window[srv_a, srv_k], H, t_col)

    col_lo = np.zeros(n_cols)
    col_hi = np.full(n_cols, np.inf)
    if net is not None:
        col_hi[cols["arc"][0] : cols["arc"][1]] = float(instance.drones)
        col_hi[cols["u"][0] : cols["u"][1]] = 1.0
    col_hi[cols["s"][0] : cols["s"][1]] = 1.0
    if len(srv_a) == 0:
        col_hi[t_col] = 0.0  # nothing servable: objective 0 by convention
    c = np.zeros(n_cols)
    c[t_col] = 1.0
    integrality = None
    if integral and net is not None:
        integrality = np.zeros(n_cols, dtype=bool)
        integrality[cols["arc"][0] : cols["arc"][1]] = True
    return FlowModel(
        network=net, A=rb.matrix(n_cols), c=c, row_lo=rb.row_lo, row_hi=rb.row_hi,
        col_lo=col_lo, col_hi=col_hi, integrality=integrality, cols=cols,
        kz_k=kz_k, kz_z=kz_z, s_a=s_a, s_k=s_k, s_z=s_z, s_T=s_T,
        servable_pairs=int(len(srv_a)), window=window, rows=dict(rb.blocks),
    )


def dual_multipliers(model: FlowModel, row_dual: np.ndarray, instance: Instance) -> tuple[np.ndarray, np.ndarray]:
    """(α(k,z), w(a,k)) read off the LP's row duals of blocks ``capacity_eq6`` and
    ``maxmin_eq9_10`` (absolute values; any ≥ 0 is valid for the Lagrangian bound)."""
    K, Z = instance.steps, instance.n_zones
    alpha = np.zeros((K, Z))
    alpha[model.kz_k, model.kz_z] = np.abs(model.row_block(row_dual, ROW_CAPACITY))
    srv_a, srv_k = np.nonzero(instance.servable())
    w = np.zeros((instance.n_areas, K))
    w[srv_a, srv_k] = np.abs(model.row_block(row_dual, ROW_MAXMIN))
    return alpha, w


# ---------------------------------------------------------------------------------------
# the pooled-capacity relaxation (small; valid upper bound for the full problem)
# ---------------------------------------------------------------------------------------
def build_pooled_model(
    instance: Instance, *, network: FlightNetwork | None = None, area_rows: bool = False
) -> FlowModel:
    """A provable relaxation of :func:`build_model` with A·K instead of A·K·Z share columns.

    The per-zone shares are replaced by the area's throughput y(a,k) = Σ_z T(a,z)·s(a,k,z)
    with the two implied (hence relaxing) constraints

        Σ_a y(a,k) / T_max(a) ≤ Σ_z u(k,z)           (each share yields ≤ T_max(a) = max_z T),
        y(a,k) ≤ Σ_z T(a,z)·u(k,z)                    (only with ``area_rows``),

    so any plan's optimal value is ≤ this LP's value.  It is exact when every area hears
    every coverable zone at the same T (the paper's nearly-flat default radio).  The
    flight network, u, the running sums and the window rows are as in :func:`build_model`
    (window ``"cumsum"``).  Column block ``y`` replaces ``s``.
    """
    A_, K = instance.n_areas, instance.steps
    H = instance.window_steps
    T, N = instance.T_mbps, instance.N
    net = network if network is not None else build_network(instance)
    kz_mask = net.coverable()
    kz_k, kz_z, kz_id = _coverable_ids(kz_mask)
    n_kz = len(kz_k)
    servable = instance.servable()
    served_area = servable.any(axis=1) & (T.max(axis=1) > 0)
    Tmax = T.max(axis=1)
    y_a, y_k = np.nonzero((N > 0) & served_area[:, None])
    nY = len(y_a)
    S_areas = np.flatnonzero(served_area)
    S_id = _area_step_ids(S_areas, A_, K)
    nSa = len(S_areas) * K
    cols: dict[str, tuple[int, int]] = {}
    off = 0
    for name, size in (("arc", net.n_arcs), ("u", n_kz), ("y", nY), ("S", nSa), ("t", 1)):
        cols[name] = (off, off + size)
        off += size
    n_cols, t_col = off, off - 1
    rb = RowBlocks()
    _fleet_rows(rb, net, instance.drones, 0)
    _capacity_rows(rb, net, kz_id, n_kz, 0, cols["u"][0])
    # pool rows, one per step: Σ_a y(a,k)/T_max(a) − Σ_z u(k,z) ≤ 0
    r0 = rb.block(ROW_POOL, K, -np.inf, 0.0)
    rb.add(r0 + y_k, cols["y"][0] + np.arange(nY), 1.0 / Tmax[y_a])
    rb.add(r0 + kz_k, cols["u"][0] + np.arange(n_kz), -np.ones(n_kz))
    if area_rows:
        # y(a,k) − Σ_z T(a,z) u(k,z) ≤ 0 for areas that do not hear every zone at T_max
        partial = ~np.all(T == Tmax[:, None], axis=1)
        sel = np.flatnonzero(partial[y_a])
        r0 = rb.block(ROW_POOL_AREA, len(sel), -np.inf, 0.0)
        rb.add(r0 + np.arange(len(sel)), cols["y"][0] + sel, np.ones(len(sel)))
        for i_loc, (a, k) in enumerate(zip(y_a[sel], y_k[sel])):
            zz = np.flatnonzero(kz_mask[k] & (T[a] > 0))
            rb.add(np.full(len(zz), r0 + i_loc), cols["u"][0] + kz_id[k, zz], -T[a, zz])
    # running sums S(a,k) − S(a,k−1) − y(a,k)/N(a,k) = 0, then the max-min rows
    _running_sum_rows(rb, S_areas, S_id, K, cols["S"][0], y_a, y_k, cols["y"][0], 1.0 / N[y_a, y_k])
    srv_a, srv_k = np.nonzero(servable)
    nW = len(srv_a)
    _maxmin_rows_running_sum(rb, cols["S"][0], S_id, srv_a, srv_k, window_counts(N, H)[srv_a, srv_k], H, t_col)
    col_lo = np.zeros(n_cols)
    col_hi = np.full(n_cols, np.inf)
    col_hi[: net.n_arcs] = float(instance.drones)
    col_hi[cols["u"][0] : cols["u"][1]] = 1.0
    if nW == 0:
        col_hi[t_col] = 0.0
    c = np.zeros(n_cols)
    c[t_col] = 1.0
    e = np.zeros(0, np.int64)
    return FlowModel(
        network=net, A=rb.matrix(n_cols), c=c, row_lo=rb.row_lo, row_hi=rb.row_hi,
        col_lo=col_lo, col_hi=col_hi, integrality=None, cols=cols, kz_k=kz_k, kz_z=kz_z,
        s_a=y_a, s_k=y_k, s_z=e, s_T=Tmax[y_a], servable_pairs=nW, window="cumsum",
        rows=dict(rb.blocks), info={"pooled": True, "area_rows": bool(area_rows)},
    )
