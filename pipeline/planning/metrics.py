"""Service quality and the strategy metrics of the dataset contract.

Reference: Malandrino et al., "Planning UAV Activities for Efficient User Coverage in
Disaster Areas": eq. (8) μ(a,k), eq. (9) μ̄(a,k) and the objective eq. (10); Section
"Numerical results" for the time split of the actions, the missions and Jain's index.
Names and semantics are the contract's (``CONTRACT.md``, "Semantics every checker may rely
on"):

* ``throughput_mbps(a,k) = Σ_z T(a,z)·share(a,k,z)`` (Mbit/s);
* ``μ(a,k) = throughput_mbps(a,k) / N(a,k)``, defined where ``N(a,k) > 0`` (NaN elsewhere);
* ``μ̄(a,k)`` = mean of μ(a,h) over h in ``[k-H+1, k] ∩ [0, K)`` with ``N(a,h) > 0``
  (NaN when no such h);
* the objective ``min_avg_per_vehicle_mbps`` = min of μ̄ over the servable pairs
  (:meth:`Instance.servable`); the others (N > 0, not servable) are counted in
  ``unservable_pairs`` and their vehicles in ``unservable_vehicle_steps``.

Definitions this module fixes where the contract leaves room:

* **Jain's index** is over ``x_a = Σ_k Σ_z T(a,z)·share(a,k,z)`` for the n areas with
  ``N(a,k) > 0`` at some step: ``J = (Σ x_a)² / (n · Σ x_a²)``.  When every such x_a is 0,
  the allocation is equal (everyone gets nothing) and J = 1, the index's value for equal
  allocations (the min and mean metrics tell that nothing was served).  When n = 0, J is
  NaN.
* **Missions**: a mission is a maximal run of consecutive non-recharge steps of one UAV.
  Runs cut by the horizon count as missions with the steps they have inside it: the run
  that starts at step 0 (the UAV starts with a full battery, as after a recharge) and the
  run still going at step K-1.  ``mission_mean_steps`` is NaN when there is none.
* **Recharge units**: a recharge at step k replenishes ``B - battery before k`` steps
  (battery before step 0 is B); ``mean_recharge_units`` averages that over the recharge
  actions (NaN when there is none).

Contract 2's metrics:

* ``mubar_p01_mbps`` … ``mubar_p50_mbps``: percentiles of μ̄ over the servable pairs,
  each pair weighted by N(a,k): the q-percentile is the smallest μ̄_i whose cumulative
  weight Σ_{j: μ̄_j ≤ μ̄_i} N_j reaches q·Σ_j N_j (the lower weighted quantile: always
  the μ̄ of some pair; NaN when no pair is servable);
* ``fleet_idle_busy_steps``: the steps k with Σ_a N(a,k) ≥ 1 % of its peak over k (and
  a positive peak) at which no UAV covers;
* ``jain_index_per_vehicle``: Jain over the same areas as ``jain_index`` of
  x_a = Σ_k throughput(a,k) / Σ_k N(a,k); ``jain_areas``: how many areas (those with
  vehicles at some step);
* ``steps_with_vehicles``: the steps with Σ_a N(a,k) > 0.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from pipeline.errors import InstanceError
from pipeline.planning.instance import (
    COVER,
    RECHARGE,
    TRAVEL,
    Allocation,
    Instance,
    Plan,
    per_vehicle_avg_mbps,
    per_vehicle_mbps,
)

#: the metric names every strategy reports (contract), in the order they are written
METRIC_NAMES = (
    "min_avg_per_vehicle_mbps",
    "mean_total_throughput_mbps",
    "jain_index",
    "share_cover",
    "share_travel",
    "share_recharge",
    "mean_recharge_units",
    "missions",
    "mission_mean_steps",
    "unservable_pairs",
    "unservable_vehicle_steps",
    "mubar_p01_mbps",
    "mubar_p05_mbps",
    "mubar_p10_mbps",
    "mubar_p50_mbps",
    "fleet_idle_busy_steps",
    "jain_index_per_vehicle",
    "jain_areas",
    "steps_with_vehicles",
    "leximin_levels",
)
#: the vehicle-weighted percentiles of μ̄ reported (metric name -> q)
MUBAR_PERCENTILES = {"mubar_p01_mbps": 0.01, "mubar_p05_mbps": 0.05, "mubar_p10_mbps": 0.10, "mubar_p50_mbps": 0.50}
#: a step is busy when Σ_a N(a,k) reaches this fraction of its peak (``fleet_idle_busy_steps``)
BUSY_FRACTION = 0.01


def _check_allocation(instance: Instance, allocation: Allocation) -> None:
    """Raise :class:`InstanceError` when the allocation names ids outside the instance."""
    for name, arr, n in (
        ("step", allocation.step, instance.steps),
        ("zone_id", allocation.zone, instance.n_zones),
        ("area_id", allocation.area, instance.n_areas),
    ):
        arr = np.asarray(arr)
        if arr.size and (arr.min() < 0 or arr.max() >= n):
            bad = arr[(arr < 0) | (arr >= n)][0]
            raise InstanceError(f"id {bad} out of range 0..{n - 1}", field=f"allocation.{name}")
    share = np.asarray(allocation.share, dtype=float)
    if share.size and (not np.isfinite(share).all() or (share < 0).any()):
        raise InstanceError("share must be finite and >= 0", field="allocation.share")


def _check_plan(instance: Instance, plan: Plan) -> None:
    if plan.action.shape != (instance.drones, instance.steps):
        raise InstanceError(
            f"plan has shape {plan.action.shape}, expected (D, K) = "
            f"({instance.drones}, {instance.steps})",
            field="plans",
        )


def area_throughput_mbps(instance: Instance, allocation: Allocation) -> np.ndarray:
    """float (A, K): Σ_z T(a,z)·share(a,k,z), the throughput given to area a at step k."""
    _check_allocation(instance, allocation)
    return allocation.throughput_mbps(instance)


def service_table(instance: Instance, allocation: Allocation, strategy: str) -> pd.DataFrame:
    """The contract's ``service`` rows: one per (area, step), sorted by (area, step).

    Columns ``strategy``, ``area_id``, ``step``, ``vehicles`` N(a,k), ``throughput_mbps``
    Σ_z T(a,z)·share, ``per_vehicle_mbps`` μ(a,k) (NaN where N = 0) and
    ``per_vehicle_avg_mbps`` μ̄(a,k) (NaN where no step of the window has vehicles).
    """
    A, K = instance.n_areas, instance.steps
    thr = area_throughput_mbps(instance, allocation)
    mu = per_vehicle_mbps(thr, instance.N)
    mubar = per_vehicle_avg_mbps(mu, instance.N, instance.window_steps)
    a, k = np.meshgrid(np.arange(A), np.arange(K), indexing="ij")
    return pd.DataFrame(
        {
            "strategy": pd.Series([strategy] * (A * K), dtype="string"),
            "area_id": a.ravel().astype(np.int32),
            "step": k.ravel().astype(np.int32),
            "vehicles": instance.N.ravel().astype(np.float64),
            "throughput_mbps": thr.ravel(),
            "per_vehicle_mbps": mu.ravel(),
            "per_vehicle_avg_mbps": mubar.ravel(),
        }
    )


def per_step_total(instance: Instance, allocation: Allocation) -> np.ndarray:
    """float (K,): Σ_a throughput_mbps(a,k), the total throughput at each step (Mbit/s)."""
    return area_throughput_mbps(instance, allocation).sum(axis=0)


def per_area_total(instance: Instance, allocation: Allocation) -> np.ndarray:
    """float (A,): x_a = Σ_k Σ_z T(a,z)·share(a,k,z), each area's throughput summed over steps."""
    return area_throughput_mbps(instance, allocation).sum(axis=1)


def jain_index(x: np.ndarray) -> float:
    """Jain's fairness index J = (Σ x)² / (n · Σ x²); 1 when all x are 0, NaN when n = 0."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return float("nan")
    sq = float(np.sum(x * x))
    if sq == 0.0:
        return 1.0
    return float(np.sum(x) ** 2 / (x.size * sq))


def _mission_runs(plan: Plan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(drone, start step, length) of every maximal run of non-recharge steps, by drone then start."""
    D, K = plan.action.shape
    flying = np.zeros((D, K + 2), dtype=np.int8)
    flying[:, 1:-1] = plan.action != RECHARGE
    edge = np.diff(flying, axis=1)  # +1 at a run's start, -1 one past its end
    d_start, k_start = np.nonzero(edge == 1)
    _, k_end = np.nonzero(edge == -1)
    # np.nonzero is row-major: starts and ends pair up in order
    return d_start, k_start, k_end - k_start


def mission_lengths(plan: Plan, *, strategy: str = "") -> pd.DataFrame:
    """One row per mission: ``strategy``, ``drone``, ``mission`` (0.. per drone),
    ``start_step``, ``steps``.

    A mission is a maximal run of non-recharge steps (runs cut by the horizon included,
    see the module doc); sorted by (drone, mission), for CDFs of the mission length.
    """
    drone, start, steps = _mission_runs(plan)
    first = np.r_[True, drone[1:] != drone[:-1]] if drone.size else np.zeros(0, bool)
    start_idx = np.flatnonzero(first)
    group_start = np.repeat(start_idx, np.diff(np.r_[start_idx, drone.size]))
    mission = np.arange(drone.size) - group_start
    return pd.DataFrame(
        {
            "strategy": pd.Series([strategy] * drone.size, dtype="string"),
            "drone": drone.astype(np.int32),
            "mission": mission.astype(np.int32),
            "start_step": start.astype(np.int32),
            "steps": steps.astype(np.int32),
        }
    )


def recharge_units(plan: Plan, battery_steps: int, *, strategy: str = "") -> pd.DataFrame:
    """Battery units replenished by every recharge, B − battery before the step (battery
    before step 0 = B): one row per recharge action, ``strategy``, ``drone``, ``step``,
    ``units``, sorted by (drone, step)."""
    before = np.empty_like(plan.battery_after, dtype=np.int64)
    before[:, 0] = battery_steps
    before[:, 1:] = plan.battery_after[:, :-1]
    d, k = np.nonzero(plan.action == RECHARGE)
    return pd.DataFrame(
        {
            "strategy": pd.Series([strategy] * d.size, dtype="string"),
            "drone": d.astype(np.int32),
            "step": k.astype(np.int32),
            "units": (battery_steps - before[d, k]).astype(float),
        }
    )


def weighted_percentile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """The lower weighted q-quantile: the smallest value whose cumulative weight (values
    sorted ascending) reaches q·Σ weights; NaN when there is no positive weight."""
    v = np.asarray(values, dtype=float)
    w = np.asarray(weights, dtype=float)
    total = float(w.sum()) if w.size else 0.0
    if total <= 0:
        return float("nan")
    order = np.argsort(v, kind="stable")
    cum = np.cumsum(w[order])
    i = int(np.searchsorted(cum, q * total * (1 - 1e-12), side="left"))
    return float(v[order][min(i, len(v) - 1)])


def fleet_idle_busy_steps(instance: Instance, plan: Plan) -> int:
    """Steps with Σ_a N(a,k) ≥ :data:`BUSY_FRACTION` of its peak (peak > 0) and no UAV covering."""
    on_road = instance.N.sum(axis=0)
    peak = float(on_road.max()) if on_road.size else 0.0
    if peak <= 0:
        return 0
    busy = on_road >= BUSY_FRACTION * peak
    covering = (plan.action == COVER).any(axis=0)
    return int(np.count_nonzero(busy & ~covering))


def fairness_metrics(instance: Instance, plan: Plan, thr: np.ndarray, mubar: np.ndarray) -> dict[str, float]:
    """Contract 2's metrics (module doc): weighted μ̄ percentiles, idle fleet steps, the
    per-vehicle Jain index, its areas and the steps with vehicles."""
    servable = instance.servable()
    N = instance.N
    out = {name: weighted_percentile(mubar[servable], N[servable], q) for name, q in MUBAR_PERCENTILES.items()}
    with_vehicles = (N > 0).any(axis=1)
    per_vehicle = thr.sum(axis=1)[with_vehicles] / N.sum(axis=1)[with_vehicles]
    out.update(
        fleet_idle_busy_steps=float(fleet_idle_busy_steps(instance, plan)),
        jain_index_per_vehicle=jain_index(per_vehicle),
        jain_areas=float(np.count_nonzero(with_vehicles)),
        steps_with_vehicles=float(np.count_nonzero(N.sum(axis=0) > 0)),
    )
    return out


def leximin_levels(allocation: Allocation) -> float:
    """The leximin levels the allocation stage certified (0 unless its objective was leximin)."""
    info = allocation.info
    return float(len(info.get("levels", []))) if info.get("objective") == "leximin" else 0.0


def _mean_or_nan(x: np.ndarray) -> float:
    return float(np.mean(x)) if np.size(x) else float("nan")


def strategy_metrics(
    instance: Instance,
    plan: Plan,
    allocation: Allocation,
    *,
    strategy: str,
    extra: Mapping[str, float] | None = None,
) -> pd.DataFrame:
    """The contract's ``metrics`` rows (strategy, metric, value) of one strategy.

    Metrics (see the module doc): ``min_avg_per_vehicle_mbps`` (min μ̄ over servable
    pairs, NaN if none), ``mean_total_throughput_mbps``, ``jain_index``, ``share_cover``,
    ``share_travel``, ``share_recharge``, ``mean_recharge_units``, ``missions``,
    ``mission_mean_steps``, ``unservable_pairs``, ``unservable_vehicle_steps``, contract
    2's (:func:`fairness_metrics`), then every finite ``extra`` item (e.g.
    ``upper_bound``, ``gap``, ``solve_seconds``, ``leximin_levels``) in its given order
    (a non-finite one is left out: an unknown bound is no row).
    """
    _check_plan(instance, plan)
    thr = area_throughput_mbps(instance, allocation)
    mu = per_vehicle_mbps(thr, instance.N)
    mubar = per_vehicle_avg_mbps(mu, instance.N, instance.window_steps)
    servable = instance.servable()
    unservable = (instance.N > 0) & ~servable
    with_vehicles = (instance.N > 0).any(axis=1)
    _, _, runs = _mission_runs(plan)
    n_steps = plan.action.size
    values: dict[str, float] = {
        "min_avg_per_vehicle_mbps": float(mubar[servable].min()) if servable.any() else np.nan,
        "mean_total_throughput_mbps": float(thr.sum(axis=0).mean()) if instance.steps else np.nan,
        "jain_index": jain_index(thr.sum(axis=1)[with_vehicles]),
        "share_cover": float(np.count_nonzero(plan.action == COVER) / n_steps),
        "share_travel": float(np.count_nonzero(plan.action == TRAVEL) / n_steps),
        "share_recharge": float(np.count_nonzero(plan.action == RECHARGE) / n_steps),
        "mean_recharge_units": _mean_or_nan(recharge_units(plan, instance.battery_steps)["units"].to_numpy()),
        "missions": float(runs.size),
        "mission_mean_steps": _mean_or_nan(runs),
        "unservable_pairs": float(np.count_nonzero(unservable)),
        "unservable_vehicle_steps": float(instance.N[unservable].sum()),
        **fairness_metrics(instance, plan, thr, mubar),
        "leximin_levels": leximin_levels(allocation),
    }
    for key, val in (extra or {}).items():
        if key in values:
            raise InstanceError(f"extra metric {key!r} would overwrite a computed one", field="extra")
        if not np.isfinite(float(val)):  # contract 2: a value that is not finite is left out
            continue
        values[str(key)] = float(val)
    n = len(values)
    return pd.DataFrame(
        {
            "strategy": pd.Series([strategy] * n, dtype="string"),
            "metric": pd.Series(list(values), dtype="string"),
            "value": np.array(list(values.values()), dtype=np.float64),
        }
    )
