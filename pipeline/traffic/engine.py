"""The engine-neutral traffic interface: the road network as arrays, and the result type.

Both traffic engines (:func:`pipeline.traffic.queue_model.simulate_queue`, the MATSim-style queue
model, and :func:`pipeline.traffic.uxsim_engine.simulate_uxsim`, UXsim's kinematic-wave model)
take a :class:`Network` and a :class:`pipeline.traffic.demand.Demand` and return a
:class:`TrafficResult`, whose ``link_vehicles[l, k]`` is the time-average number of
vehicles on directed link ``l`` during recording step ``k`` (the paper's per-link counts,
later summed per area into N(a,k)).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.errors import InputError

ProgressCallback = Callable[[float], None]


class ConservationError(RuntimeError):
    """A simulation broke vehicle conservation or a capacity invariant (a bug, not bad input)."""


@dataclass(frozen=True)
class Network:
    """A directed road network as plain per-link arrays (dense node indices ``0..n_nodes-1``).

    Attributes
    ----------
    u, v:
        int32[L], tail and head node of each directed link.
    length_m:
        float64[L], link length (m), > 0.
    freespeed_mps:
        float64[L], free-flow speed (m/s), > 0.
    lanes:
        float64[L], number of lanes, > 0.
    capacity_veh_per_h:
        float64[L], flow capacity (vehicles per hour, all lanes), > 0.
    n_nodes:
        Number of nodes.
    """

    u: np.ndarray
    v: np.ndarray
    length_m: np.ndarray
    freespeed_mps: np.ndarray
    lanes: np.ndarray
    capacity_veh_per_h: np.ndarray
    n_nodes: int

    def __post_init__(self) -> None:
        u = np.ascontiguousarray(self.u, dtype=np.int32)
        v = np.ascontiguousarray(self.v, dtype=np.int32)
        n = len(u)
        arrays: dict[str, np.ndarray] = {"u": u, "v": v}
        for name in ("length_m", "freespeed_mps", "lanes", "capacity_veh_per_h"):
            arr = np.ascontiguousarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (n,):
                raise InputError(
                    f"expected {n} values (one per link, like 'u'), got shape {arr.shape}",
                    field=f"network.{name}",
                )
            if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
                bad = int(np.flatnonzero(~(np.isfinite(arr) & (arr > 0)))[0])
                raise InputError(
                    f"expected finite values > 0; link {bad} has {arr[bad]!r}",
                    field=f"network.{name}",
                )
            arrays[name] = arr
        if v.shape != (n,):
            raise InputError(f"expected {n} values like 'u', got shape {v.shape}", field="network.v")
        if n and (min(u.min(), v.min()) < 0 or max(u.max(), v.max()) >= self.n_nodes):
            raise InputError(
                f"node indices must lie in 0..{self.n_nodes - 1} (n_nodes={self.n_nodes})",
                field="network.u/v",
            )
        for name, arr in arrays.items():
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "n_nodes", int(self.n_nodes))

    @property
    def n_links(self) -> int:
        """Number of directed links L."""
        return len(self.u)

    @property
    def freeflow_time_s(self) -> np.ndarray:
        """Free-flow travel time length_m / freespeed_mps (s) per link."""
        return self.length_m / self.freespeed_mps


@dataclass
class TrafficResult:
    """What a traffic engine returns (the same for every engine).

    Attributes
    ----------
    link_vehicles:
        float64[L, K]: time-average number of vehicles on each link during each recording
        step (the integral of the link's occupancy over the step divided by its length).
    step_s:
        Recording step length (s); step k covers [k*step_s, (k+1)*step_s).
    departed, waiting, on_network, arrived:
        int64[K]: cumulative departed, currently waiting off-network, currently on a link,
        cumulative arrived, each at the end of step k. on_network + waiting + arrived ==
        departed at every step.
    waiting_mean, on_network_mean:
        float64[K]: their time-averages over each step.
    max_occupancy_ratio:
        float64[L]: peak number of vehicles on the link / its storage capacity (<= 1 for the
        queue model).
    max_outflow_ratio:
        float64[L]: peak vehicles leaving the link in one time step dt / max(1, capacity x dt)
        (<= 1 for the queue model; NaN where the engine does not report it).
    enter_time_s:
        Optional float64[len(demand.route_links)]: the time each vehicle entered each link of
        its route (aligned with ``demand.route_links``; NaN where never entered).
    arrive_time_s:
        Optional float64[V]: arrival time of each vehicle (NaN if it did not arrive).
    report:
        Engine, parameters, counts, wall time.
    """

    link_vehicles: np.ndarray
    step_s: float
    departed: np.ndarray
    waiting: np.ndarray
    on_network: np.ndarray
    arrived: np.ndarray
    waiting_mean: np.ndarray
    on_network_mean: np.ndarray
    max_occupancy_ratio: np.ndarray
    max_outflow_ratio: np.ndarray
    enter_time_s: np.ndarray | None = None
    arrive_time_s: np.ndarray | None = None
    report: dict[str, Any] = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of recording steps K."""
        return self.link_vehicles.shape[1]

    def vehicle_hours(self) -> float:
        """Total vehicle-hours on the network: sum of link_vehicles x step length / 3600."""
        return float(self.link_vehicles.sum() * self.step_s / 3600.0)

    def check_conservation(self) -> None:
        """Raise :class:`ConservationError` unless on_network + waiting + arrived == departed."""
        total = self.on_network + self.waiting + self.arrived
        bad = np.flatnonzero(total != self.departed)
        if bad.size:
            k = int(bad[0])
            raise ConservationError(
                f"vehicle conservation broken at step {k}: on_network={self.on_network[k]} + "
                f"waiting={self.waiting[k]} + arrived={self.arrived[k]} != "
                f"departed={self.departed[k]}"
            )
