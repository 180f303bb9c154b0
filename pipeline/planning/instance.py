"""A planning instance as arrays, and the contract's servable-pair rule.

The planner never sees geography: an :class:`Instance` is the four contract tables
(``zones``, ``zone_links``, ``throughput``, ``vehicles``) turned into arrays, plus the
fleet and time settings D, B, H.  A :class:`Plan` is every UAV's action at every step.

Notation (the paper's, Table I): areas ``a``, zones ``z``, recharge sites ``R ⊆ Z``,
links ``L ⊆ Z²``, steps ``k = 0..K-1``, UAVs ``d = 0..D-1``, battery ``B`` steps,
window ``H`` steps, ``T(a,z)`` in Mbit/s, ``N(a,k)`` vehicles.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from pipeline.errors import InstanceError

#: Action codes used in :attr:`Plan.action` (contract strings in :data:`ACTION_NAMES`).
COVER, TRAVEL, RECHARGE = 0, 1, 2
ACTION_NAMES = np.array(["cover", "travel", "recharge"], dtype=object)

#: e(z) for a zone that cannot be reached from any recharge site.
UNREACHABLE = np.iinfo(np.int32).max


# ---------------------------------------------------------------------------------------
# the window of eq. (9): the one μ̄ of the project
# ---------------------------------------------------------------------------------------
def window_counts(N: np.ndarray, window_steps: int) -> np.ndarray:
    """n(a,k): the number of steps h in [k−H+1, k] ∩ [0, K) with N(a,h) > 0, int (A, K).

    The denominator of the contract's window mean μ̄ (eq. 9)."""
    H = int(window_steps)
    c = np.cumsum((N > 0).astype(np.int64), axis=1)
    sh = np.zeros_like(c)
    sh[:, H:] = c[:, :-H]
    return c - sh


def per_vehicle_mbps(throughput_mbps: np.ndarray, N: np.ndarray) -> np.ndarray:
    """μ(a,k) = Σ_z T(a,z)·share(a,k,z) / N(a,k) (eq. 8), float (A, K); NaN where N(a,k) = 0."""
    out = np.full(throughput_mbps.shape, np.nan)
    has = N > 0
    out[has] = throughput_mbps[has] / N[has]
    return out


def per_vehicle_avg_mbps(mu_mbps: np.ndarray, N: np.ndarray, window_steps: int) -> np.ndarray:
    """μ̄(a,k) (eq. 9, the contract's reading): the mean of μ(a,h) over the steps h in
    [k−H+1, k] ∩ [0, K) with N(a,h) > 0; NaN where no step of the window has vehicles.

    Window sums by running sums along the steps (round-off below 0 clipped), float (A, K).
    This is the only μ̄ of the package: the planners' objectives, the allocation, the
    service table and the metrics all call it."""
    H = int(window_steps)
    has = N > 0
    val = np.where(has, mu_mbps, 0.0)
    A, K = val.shape
    csum = np.zeros((A, K + 1))
    np.cumsum(val, axis=1, out=csum[:, 1:])
    hi = np.arange(1, K + 1)
    lo = np.maximum(hi - H, 0)
    total = csum[:, hi] - csum[:, lo]
    count = window_counts(N, H)
    out = np.full((A, K), np.nan)
    ok = count > 0
    out[ok] = np.maximum(total[ok], 0.0) / count[ok]
    return out


@dataclass(frozen=True)
class Instance:
    """One planning instance.

    Attributes
    ----------
    T_mbps:
        ``T(a,z)``, dense float64 array of shape (A, Z); 0 where the pair is not listed.
    N:
        ``N(a,k)``, float64 array of shape (A, K): time-average vehicles in area a at step k.
    is_recharge:
        bool array of shape (Z,): zone hosts a recharge site (the set R).
    links:
        int32 array of shape (L, 2): directed zone pairs (z1, z2) in L, z1 != z2.
    drones, battery_steps, window_steps:
        D, B and H.
    """

    T_mbps: np.ndarray
    N: np.ndarray
    is_recharge: np.ndarray
    links: np.ndarray
    drones: int
    battery_steps: int
    window_steps: int
    zone_xy_m: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        T, N = self.T_mbps, self.N
        if T.ndim != 2 or N.ndim != 2 or T.shape[0] != N.shape[0]:
            raise InstanceError(
                f"T(a,z) has shape {T.shape} and N(a,k) {N.shape}: both need one row per area",
                field="throughput/vehicles",
            )
        if self.is_recharge.shape != (T.shape[1],):
            raise InstanceError("is_recharge needs one entry per zone", field="zones.is_recharge")
        if not self.is_recharge.any():
            raise InstanceError("no recharge site among the zones", field="zones.is_recharge")
        if self.links.size and (self.links.min() < 0 or self.links.max() >= T.shape[1]):
            raise InstanceError("zone_links names a zone id out of range", field="zone_links")
        if not np.isfinite(T).all() or (T < 0).any():
            raise InstanceError("T(a,z) must be finite and >= 0", field="throughput.throughput_mbps")
        if not np.isfinite(N).all() or (N < 0).any():
            raise InstanceError("N(a,k) must be finite and >= 0", field="vehicles.vehicles")
        if self.drones < 1:
            raise InstanceError(f"D = {self.drones}: need at least one UAV", field="drones")
        if self.battery_steps < 2:
            raise InstanceError(
                f"B = {self.battery_steps}: need at least 2 steps (out and back)",
                field="battery_steps",
            )
        if not 1 <= self.window_steps <= self.steps:
            raise InstanceError(
                f"H = {self.window_steps} must be in 1..K = {self.steps}", field="window_steps"
            )

    # sizes -----------------------------------------------------------------------
    @property
    def n_areas(self) -> int:
        return int(self.T_mbps.shape[0])

    @property
    def n_zones(self) -> int:
        return int(self.T_mbps.shape[1])

    @property
    def steps(self) -> int:
        return int(self.N.shape[1])

    @property
    def recharge_zones(self) -> np.ndarray:
        return np.flatnonzero(self.is_recharge).astype(np.int32)

    # the contract's servable rule ---------------------------------------------------
    def earliest_reach(self) -> np.ndarray:
        """e(z): fewest zone links from any recharge site to z (0 at a site).

        ``UNREACHABLE`` where no path exists.
        """
        Z = self.n_zones
        adj = csr_matrix(
            (np.ones(len(self.links)), (self.links[:, 0], self.links[:, 1])), shape=(Z, Z)
        )
        hops = shortest_path(adj, unweighted=True, directed=True, indices=self.recharge_zones)
        e = np.min(np.atleast_2d(hops), axis=0)
        out = np.full(Z, UNREACHABLE, dtype=np.int64)
        ok = np.isfinite(e)
        out[ok] = e[ok].astype(np.int64)
        return out

    def usable_zones(self) -> np.ndarray:
        """bool (Z,): zone z is usable when 2·e(z) + 1 <= B (out, cover one step, back)."""
        e = self.earliest_reach()
        return (e != UNREACHABLE) & (2 * e + 1 <= self.battery_steps)

    def servable(self) -> np.ndarray:
        """bool (A, K): the (a,k) pairs that enter the max-min objective.

        (a,k) is servable when N(a,k) > 0, some step h in its window [k-H+1, k] has
        N(a,h) > 0 and some usable zone z with T(a,z) > 0 has e(z) <= h.  (The first
        condition is the objective's own domain; the contract's rule is the rest.)
        """
        A, K, H = self.n_areas, self.steps, self.window_steps
        e = self.earliest_reach()
        usable = self.usable_zones()
        # first step at which area a can be served from some usable zone
        cand = np.where((self.T_mbps > 0) & usable[None, :], e[None, :], UNREACHABLE)
        first_h = cand.min(axis=1) if cand.size else np.full(A, UNREACHABLE)
        h = np.arange(K)
        ok_h = (self.N > 0) & (h[None, :] >= first_h[:, None])  # (A, K): step h can serve a
        # any ok_h in window [k-H+1, k]: running count via cumulative sums
        c = np.cumsum(ok_h, axis=1)
        shifted = np.zeros_like(c)
        shifted[:, H:] = c[:, :-H]
        in_window = (c - shifted) > 0
        return in_window & (self.N > 0)

    def mubar_mbps(self, throughput_mbps: np.ndarray) -> np.ndarray:
        """μ̄(a,k) (eq. 9) of an area throughput Σ_z T(a,z)·share(a,k,z), float (A, K), NaN
        where no step of the window has vehicles (:func:`per_vehicle_avg_mbps`)."""
        return per_vehicle_avg_mbps(per_vehicle_mbps(throughput_mbps, self.N), self.N, self.window_steps)

    def objective_pairs(self) -> np.ndarray:
        """bool (A, K): pairs with N(a,k) > 0 (before the servable rule)."""
        return self.N > 0

    # construction from tables ---------------------------------------------------------
    @classmethod
    def from_tables(
        cls,
        zones: pd.DataFrame,
        zone_links: pd.DataFrame,
        throughput: pd.DataFrame,
        vehicles: pd.DataFrame,
        *,
        drones: int,
        battery_steps: int,
        window_steps: int,
        n_areas: int | None = None,
        steps: int | None = None,
    ) -> Instance:
        """Build an instance from contract tables (ids must be 0..n-1)."""
        for name, df, cols in (
            ("zones", zones, ["zone_id", "is_recharge"]),
            ("zone_links", zone_links, ["from_zone", "to_zone"]),
            ("throughput", throughput, ["area_id", "zone_id", "throughput_mbps"]),
            ("vehicles", vehicles, ["area_id", "step", "vehicles"]),
        ):
            missing = [c for c in cols if c not in df.columns]
            if missing:
                raise InstanceError(
                    f"missing column(s) {missing}; present: {list(df.columns)}", field=name
                )
        Z = len(zones)
        zid = zones["zone_id"].to_numpy()
        if Z == 0 or not np.array_equal(np.sort(zid), np.arange(Z)):
            raise InstanceError("zone_id must be exactly 0..Z-1", field="zones.zone_id")
        order = np.argsort(zid)
        is_recharge = zones["is_recharge"].to_numpy(dtype=bool)[order]
        if n_areas is None:
            n_areas = int(max(vehicles["area_id"].max(), throughput["area_id"].max(), -1)) + 1
        if steps is None:
            steps = int(vehicles["step"].max()) + 1 if len(vehicles) else 0
        A, K = int(n_areas), int(steps)

        def check_range(df: pd.DataFrame, col: str, n: int, table: str) -> np.ndarray:
            v = df[col].to_numpy()
            if len(v) and (v.min() < 0 or v.max() >= n):
                bad = v[(v < 0) | (v >= n)][0]
                raise InstanceError(f"id {bad} out of range 0..{n - 1}", field=f"{table}.{col}")
            return v.astype(np.int64)

        fz = check_range(zone_links, "from_zone", Z, "zone_links")
        tz = check_range(zone_links, "to_zone", Z, "zone_links")
        keep = fz != tz
        links = np.unique(np.column_stack([fz[keep], tz[keep]]).astype(np.int32), axis=0)
        links = links.reshape(-1, 2)

        ta = check_range(throughput, "area_id", A, "throughput")
        tzz = check_range(throughput, "zone_id", Z, "throughput")
        T = np.zeros((A, Z))
        T[ta, tzz] = throughput["throughput_mbps"].to_numpy(dtype=float)

        va = check_range(vehicles, "area_id", A, "vehicles")
        vk = check_range(vehicles, "step", K, "vehicles")
        N = np.zeros((A, K))
        N[va, vk] = vehicles["vehicles"].to_numpy(dtype=float)
        xy = None
        if {"x_m", "y_m"} <= set(zones.columns):
            xy = zones[["x_m", "y_m"]].to_numpy(dtype=float)[order]
        return cls(
            T_mbps=T,
            N=N,
            is_recharge=is_recharge,
            links=links,
            drones=int(drones),
            battery_steps=int(battery_steps),
            window_steps=int(window_steps),
            zone_xy_m=xy,
        )


@dataclass
class Plan:
    """Every UAV's action at every step; arrays of shape (D, K).

    ``action`` holds :data:`COVER`, :data:`TRAVEL` or :data:`RECHARGE`; ``zone`` is
    where the action starts, ``to_zone`` where the UAV is when the step ends (equal to
    ``zone`` unless travelling); ``battery_after`` the steps of flight left after the
    step (B after a recharge, else the previous value minus 1).
    """

    action: np.ndarray
    zone: np.ndarray
    to_zone: np.ndarray
    battery_after: np.ndarray

    @property
    def drones(self) -> int:
        return int(self.action.shape[0])

    @property
    def steps(self) -> int:
        return int(self.action.shape[1])

    def coverage_count(self, n_zones: int) -> np.ndarray:
        """int (K, Z): number of UAVs covering each zone at each step."""
        D, K = self.action.shape
        out = np.zeros((K, n_zones), dtype=np.int64)
        d, k = np.nonzero(self.action == COVER)
        np.add.at(out, (k, self.zone[d, k]), 1)
        return out

    @classmethod
    def from_frame(cls, plans: pd.DataFrame) -> Plan:
        """The plan of one strategy's contract ``plans`` rows (one per drone and step);
        ``zone_id``/``to_zone`` may be absent (then −1: enough for missions and recharges)."""
        p = plans.sort_values(["drone", "step"], kind="stable")
        D = int(p["drone"].max()) + 1 if len(p) else 0
        K = int(p["step"].max()) + 1 if len(p) else 0
        if len(p) != D * K:
            raise InstanceError(f"{len(p)} plan rows, expected one per (drone, step) = {D}x{K}", field="plans")
        code = {name: i for i, name in enumerate(ACTION_NAMES)}
        action = p["action"].astype(str).map(code)
        if action.isna().any():
            bad = p["action"].astype(str)[action.isna()].iloc[0]
            raise InstanceError(f"unknown action {bad!r}; expected one of {list(ACTION_NAMES)}", field="plans.action")

        def grid(values: Any) -> np.ndarray:
            return np.asarray(values).reshape(D, K)

        def zones(col: str) -> np.ndarray:  # −1 where the table does not say (missions need no zones)
            return grid(p[col].to_numpy(dtype=np.int64)) if col in p.columns else np.full((D, K), -1, np.int64)

        return cls(
            action=grid(action.to_numpy(dtype=np.int8)),
            zone=zones("zone_id"),
            to_zone=zones("to_zone"),
            battery_after=grid(p["battery_after"].to_numpy(dtype=np.int64)),
        )

    def to_frame(self, strategy: str) -> pd.DataFrame:
        """The contract's ``plans`` rows for this plan."""
        D, K = self.action.shape
        d, k = np.meshgrid(np.arange(D), np.arange(K), indexing="ij")
        return pd.DataFrame(
            {
                "strategy": pd.Series([strategy] * (D * K), dtype="string"),
                "drone": d.ravel().astype(np.int32),
                "step": k.ravel().astype(np.int32),
                "action": pd.Series(ACTION_NAMES[self.action.ravel()], dtype="string"),
                "zone_id": self.zone.ravel().astype(np.int32),
                "to_zone": self.to_zone.ravel().astype(np.int32),
                "battery_after": self.battery_after.ravel().astype(np.int32),
            }
        )


@dataclass
class Allocation:
    """Spectrum shares Σ_d φ(a,d,k,z) as sparse triplets (only share > 0 is stored).

    ``share[i]`` is the fraction of zone ``zone[i]``'s spectrum given to area ``area[i]``
    at step ``step[i]`` (the contract's ``allocation`` table).  ``info``: what chose
    the shares (set by :func:`pipeline.planning.objectives.allocate`: ``objective``,
    ``alpha``, ``levels``, ``objective_value``, ``status``), so that every strategy's
    result carries its allocation stage's record to the metrics.
    """

    step: np.ndarray
    zone: np.ndarray
    area: np.ndarray
    share: np.ndarray
    info: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def empty(cls) -> Allocation:
        z = np.zeros(0, dtype=np.int32)
        return cls(z, z.copy(), z.copy(), np.zeros(0))

    def throughput_mbps(self, instance: Instance) -> np.ndarray:
        """float (A, K): Σ_z T(a,z)·share(a,k,z), the area's total throughput per step."""
        out = np.zeros((instance.n_areas, instance.steps))
        np.add.at(out, (self.area, self.step), instance.T_mbps[self.area, self.zone] * self.share)
        return out

    def to_frame(self, strategy: str) -> pd.DataFrame:
        """The contract's ``allocation`` rows, sorted by (step, zone, area)."""
        order = np.lexsort((self.area, self.zone, self.step))
        n = len(order)
        return pd.DataFrame(
            {
                "strategy": pd.Series([strategy] * n, dtype="string"),
                "step": self.step[order].astype(np.int32),
                "zone_id": self.zone[order].astype(np.int32),
                "area_id": self.area[order].astype(np.int32),
                "share": self.share[order].astype(np.float64),
            }
        )
