"""Seeded random planning instances for tests and benchmarks.

Zones sit on a jittered square grid (spacing ``spacing_m``) so that the links
(zone pairs closer than ``link_max_m``, both directions) form a connected mesh like the
paper's Fig. zones; recharge sites are spread over the zones by farthest-point sampling;
areas are scattered uniformly over the same square.  T(a,z) follows from the 3-D
UAV-to-user distance either by a simple local decay (``radio="decay"``:
T = T_max·exp(−d/decay_m), 0 beyond ``cutoff_m``) or by a function of distance the caller
passes (``radio=f``, f(distance_m) -> Mbit/s): the planner never sees the geography, so
the radio chain comes from outside, e.g.
``pipeline.coverage.radio.distance_throughput(preset("paper-literal"), h_bs_m=50.0)``.
N(a,k) are a few Gaussian waves of vehicles that move across the square and decay over
time; small values are set to 0.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pipeline.errors import InstanceError
from pipeline.planning.instance import Instance


def random_instance(
    *,
    n_areas: int,
    n_zones: int,
    n_sites: int,
    steps: int,
    drones: int,
    battery_steps: int,
    window_steps: int,
    link_max_m: float = 1000.0,
    seed: int,
    spacing_m: float = 800.0,
    radio: str | Callable[[np.ndarray], np.ndarray] = "decay",
    decay_m: float = 1500.0,
    cutoff_m: float = 3000.0,
    altitude_m: float = 50.0,
    n_waves: int = 3,
    zero_below: float = 0.05,
) -> Instance:
    """A deterministic random :class:`Instance` (see the module docstring).

    ``radio`` is ``"decay"`` or a function T(d) of the 3-D distances (metres, the UAV
    ``altitude_m`` above a user 1.5 m above the ground: build it with the same altitude)
    giving Mbit/s, 0 where a pair has no service; T is rounded to 1e-3 Mbit/s.
    """
    if n_sites < 1 or n_sites > n_zones:
        raise InstanceError(f"n_sites = {n_sites} must be in 1..n_zones = {n_zones}", field="n_sites")
    if not (callable(radio) or radio == "decay"):
        raise InstanceError(
            f"radio={radio!r}; expected 'decay' or a function of the 3-D distance in metres giving T in "
            "Mbit/s (e.g. pipeline.coverage.radio.distance_throughput(preset('paper-literal')))",
            field="radio",
        )
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n_zones)))
    gx, gy = np.meshgrid(np.arange(side), np.arange(side))
    grid = np.column_stack([gx.ravel(), gy.ravel()])[:n_zones] * spacing_m
    zone_xy = grid + rng.uniform(-0.15, 0.15, size=grid.shape) * spacing_m
    width = spacing_m * (side - 1) + 1.0

    diff = zone_xy[:, None, :] - zone_xy[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    z1, z2 = np.nonzero((dist < link_max_m) & (dist > 0))
    links = np.column_stack([z1, z2]).astype(np.int32)

    # farthest-point sampling of the sites, from a random first one
    sites = [int(rng.integers(n_zones))]
    dmin = dist[sites[0]].copy()
    for _ in range(n_sites - 1):
        nxt = int(np.argmax(dmin))
        sites.append(nxt)
        dmin = np.minimum(dmin, dist[nxt])
    is_recharge = np.zeros(n_zones, dtype=bool)
    is_recharge[sites] = True

    area_xy = rng.uniform(0, width, size=(n_areas, 2))
    d2 = np.hypot(area_xy[:, None, 0] - zone_xy[None, :, 0], area_xy[:, None, 1] - zone_xy[None, :, 1])
    d3 = np.hypot(d2, altitude_m - 1.5)
    if callable(radio):
        T = np.asarray(radio(d3), dtype=np.float64)
        if T.shape != d3.shape or not np.all(np.isfinite(T)) or np.any(T < 0):
            raise InstanceError(f"radio(distance) must give finite T >= 0 of shape {d3.shape}", field="radio")
    else:
        T = 93.0 * np.exp(-d3 / decay_m)
        T[d3 > cutoff_m] = 0.0
    T = np.round(T, 3)

    # moving, decaying waves of vehicles
    k = np.arange(steps)
    N = np.zeros((n_areas, steps))
    for _ in range(n_waves):
        start = rng.uniform(0, width, size=2)
        vel = rng.normal(0, width / max(steps, 1), size=2)
        sigma = rng.uniform(0.15, 0.35) * width
        amp = rng.uniform(5.0, 40.0)
        tau = rng.uniform(0.5, 2.0) * steps
        centre = start[None, :] + k[:, None] * vel[None, :]  # (K, 2)
        dd = (area_xy[:, None, 0] - centre[None, :, 0]) ** 2 + (area_xy[:, None, 1] - centre[None, :, 1]) ** 2
        N += amp * np.exp(-dd / (2 * sigma**2)) * np.exp(-k / tau)[None, :]
    N = np.round(N, 2)
    N[N < zero_below] = 0.0
    return Instance(
        T_mbps=T,
        N=N,
        is_recharge=is_recharge,
        links=links,
        drones=int(drones),
        battery_steps=int(battery_steps),
        window_steps=int(window_steps),
        zone_xy_m=zone_xy,
    )
