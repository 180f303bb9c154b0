"""The ``stay`` reference strategy: every UAV stays at its start site.

Every UAV d stays at its start site s(d) (:func:`pipeline.planning.start.start_sites`,
the same sites as every strategy) for the whole horizon, covering it or recharging
there; it never travels (eq. 4 is never used).  The rule, per site with n UAVs:

* n ≥ 2: a relay.  UAV j (the j-th UAV of the site, by id) covers during the steps k
  with ⌊k/B⌋ mod n = j and recharges at every other step, so exactly one UAV covers
  the site at every step; each covers B steps in a row from a full battery and ends
  them at battery 0 (eq. 5), then recharges (eq. 3);
* n = 1: the lone UAV covers B steps, recharges one step (k mod (B+1) = B), and so
  on: the most cover a single UAV can give without moving, B of every B+1 steps.

The spectrum is then shared for the build's objective by
:func:`pipeline.planning.objectives.allocate`, as for every strategy, so ``stay``
says what the fleet achieves without flying and every other strategy's figures say
how much flying adds.  No bound: ``stay`` is a reference, not an optimiser.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from pipeline.planning.exact import final_allocation
from pipeline.planning.instance import COVER, RECHARGE, Instance, Plan
from pipeline.planning.result import PlanResult
from pipeline.planning.start import start_sites


def stay_covers(rank: int, n_at_site: int, steps: int, battery_steps: int) -> np.ndarray:
    """bool (K,): the steps the ``rank``-th of ``n_at_site`` UAVs of a site covers (module rule)."""
    k = np.arange(steps)
    B = max(int(battery_steps), 1)
    if n_at_site >= 2:
        return (k // B) % n_at_site == rank
    return k % (B + 1) != B


def battery_after(action: np.ndarray, battery_steps: int) -> np.ndarray:
    """int (D, K): eq. (5), B after a recharge, else the previous value minus 1 (B before step 0)."""
    D, K = action.shape
    out = np.empty((D, K), dtype=np.int32)
    b = np.full(D, int(battery_steps), dtype=np.int64)
    for k in range(K):  # K vectorised passes over the fleet
        b = np.where(action[:, k] == RECHARGE, int(battery_steps), b - 1)
        out[:, k] = b
    return out


def stay_plan(instance: Instance) -> Plan:
    """Every UAV at its start site, covering or recharging (module rule)."""
    D, K, B = instance.drones, instance.steps, instance.battery_steps
    sites = start_sites(instance)
    action = np.full((D, K), RECHARGE, dtype=np.int8)
    for s in np.unique(sites):
        members = np.flatnonzero(sites == s)
        for rank, d in enumerate(members):
            action[d, stay_covers(rank, len(members), K, B)] = COVER
    zone = np.repeat(sites[:, None], K, axis=1).astype(np.int32)
    return Plan(action=action, zone=zone, to_zone=zone.copy(), battery_after=battery_after(action, B))


def plan_stay(instance: Instance, *, objective: Any = None, time_limit_s: float | None = None) -> PlanResult:
    """The ``stay`` strategy: :func:`stay_plan`, then the allocation stage every strategy
    ends with (:func:`~pipeline.planning.exact.final_allocation`)."""
    t0 = time.perf_counter()
    plan = stay_plan(instance)
    left = None if time_limit_s is None else max(time_limit_s - (time.perf_counter() - t0), 0.01)
    alloc = final_allocation(instance, plan, objective, time_limit_s=left)
    return PlanResult(
        plan=plan,
        allocation=alloc.allocation,
        objective=alloc.objective,
        upper_bound=None,
        gap=float("nan"),
        solve_seconds=time.perf_counter() - t0,
        status="reference",
        total_throughput_mbps=alloc.total_throughput_mbps,
        levels=list(alloc.levels),
        bound_reason="stay is a reference plan: it computes no bound",
        objective_name=alloc.objective_name,
        objective_value=alloc.objective_value,
        report={"method": "stay-at-start-sites", "allocation_seconds": alloc.solve_seconds,
                "allocation_status": alloc.status, "allocation_lp": alloc.size},
    )
