"""Seeded random planning instances for tests and benchmarks.

Zones sit on a jittered square grid (spacing ``spacing_m``) so that the links
(zone pairs closer than ``link_max_m``, both directions) form a connected mesh like the
paper's Fig. zones; recharge sites are spread over the zones by farthest-point sampling;
areas are scattered uniformly over the same square.  T(a,z) follows from the 3-D
UAV-to-user distance either by the contract's radio chain (``radio="paper"``: ITU-R
M.2135 UMi LOS path loss as the paper writes it, SNR, a 15-level CQI table, 100 resource
blocks — nearly flat within ~6 km) or by a simple local decay (``radio="decay"``:
T = T_max·exp(−d/decay_m), 0 beyond ``cutoff_m``).  N(a,k) are a few Gaussian waves of
vehicles that move across the square and decay over time; small values are set to 0.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import InstanceError
from pipeline.planning.instance import Instance

#: CQI 1..15 efficiencies (bit/s/Hz, 3GPP TS 36.213 Table 7.2.3-1) and SNR thresholds (dB).
CQI_EFFICIENCY = np.array(
    [0.1523, 0.2344, 0.3770, 0.6016, 0.8770, 1.1758, 1.4766, 1.9141,
     2.4063, 2.7305, 3.3223, 3.9023, 4.5234, 5.1152, 5.5547]
)
CQI_SNR_DB = np.array(
    [-6.7, -4.7, -2.3, 0.2, 2.4, 4.3, 5.9, 8.1, 10.3, 11.7, 14.1, 16.3, 18.7, 21.0, 22.7]
)


def paper_throughput_mbps(
    distance_m: np.ndarray,
    *,
    h_bs_m: float = 50.0,
    h_ue_m: float = 1.5,
    frequency_ghz: float = 1.8,
    tx_power_dbm: float = 30.0,
    noise_dbm: float = -121.45,
    resource_blocks: int = 100,
) -> np.ndarray:
    """T from the 3-D distance by the paper's chain (eq. att; 180 kHz per RB); 0 below CQI 1."""
    d = np.maximum(distance_m, 1.0)
    pl_db = 40 * np.log10(d) + 7.8 - 18 * np.log10(h_bs_m) - 18 * np.log10(h_ue_m) + 2 * np.log10(frequency_ghz)
    snr_db = tx_power_dbm - pl_db - noise_dbm
    cqi = np.searchsorted(CQI_SNR_DB, snr_db, side="right")  # 0..15
    eff = np.where(cqi > 0, CQI_EFFICIENCY[np.maximum(cqi - 1, 0)], 0.0)
    return eff * 0.18 * resource_blocks  # Mbit/s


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
    radio: str = "decay",
    decay_m: float = 1500.0,
    cutoff_m: float = 3000.0,
    altitude_m: float = 50.0,
    n_waves: int = 3,
    zero_below: float = 0.05,
) -> Instance:
    """A deterministic random :class:`Instance` (see the module docstring)."""
    if n_sites < 1 or n_sites > n_zones:
        raise InstanceError(f"n_sites = {n_sites} must be in 1..n_zones = {n_zones}", field="n_sites")
    if radio not in ("decay", "paper"):
        raise InstanceError(f"radio={radio!r}; expected 'decay' or 'paper'", field="radio")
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
    if radio == "paper":
        T = paper_throughput_mbps(d3, h_bs_m=altitude_m)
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
