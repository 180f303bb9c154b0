"""T(a,z) of every (area, zone) pair, and of a distance, under one :class:`RadioParameters`.

The chain (each step a pure function of its own module):

1. path loss (:func:`path_loss_db`): ITU-R M.2135 UMi LOS for ``paper-literal`` and
   ``m2135-umi-los`` (:mod:`~pipeline.coverage.radio.m2135`, the paper's eq. 11), the
   air-to-ground model for ``a2g-urban`` (:mod:`~pipeline.coverage.radio.a2g`);
2. SNR of one resource block (:func:`~pipeline.coverage.radio.link.snr_db`);
3. CQI and T (:mod:`~pipeline.coverage.radio.cqi`), or a measured SNR table.

A pair whose SNR is under CQI 1 (or beyond the model's range) has T = 0 and is not listed.

Geometry: areas are on flat ground (height 0) unless per-area / per-zone ground
elevations are given; a zone's ``altitude_m`` is its height above the ground below it, and
that height is the h_BS of the M.2135 formula (paper: 50 m).  The distance d is the 3-D
distance from the UAV to a user standing ``ue_height_m`` above the area's ground; the
air-to-ground elevation angle uses the UAV's height above that user.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from pipeline.coverage.radio import a2g, m2135
from pipeline.coverage.radio.cqi import (
    CQI_EFFICIENCY,
    DEFAULT_MAPPING_NAME,
    RE_PER_RB_MS,
    SnrTable,
    cqi_from_snr,
    cqi_snr_thresholds_db,
    equivalent_cqi,
    throughput_from_bits_per_rb_mbps,
    throughput_T_mbps,
)
from pipeline.coverage.radio.link import snr_db
from pipeline.coverage.radio.parameters import M2135_MODELS, RadioParameters
from pipeline.errors import InputError

_THROUGHPUT_COLUMNS = [
    "area_id", "zone_id", "distance_m", "path_loss_db", "snr_db", "cqi", "throughput_mbps",
]

#: What each model's path loss is, for the manifest.
PATH_LOSS_NAMES = {
    "paper-literal": "ITU-R M.2135 UMi LOS as the paper writes it (eq. 11)",
    "m2135-umi-los": "ITU-R M.2135-1 UMi LOS, Table A1-2 (effective heights, breakpoint, 10 m - 5 km)",
    "a2g-urban": "Al-Hourani et al. 2014 air-to-ground, urban (LOS S-curve, excess loss over free space)",
}


def path_loss_db(
    distance_m, h_bs_m, params: RadioParameters, *, height_above_user_m=None
) -> np.ndarray:
    """The path loss (dB) of ``params.model`` at 3-D distance d from a UAV h_BS above its ground.

    ``height_above_user_m`` (the UAV's height above the user's antenna, for the
    air-to-ground elevation angle) defaults to h_BS - ``ue_height_m`` (flat ground).
    +inf beyond ``params.max_range_m``.
    """
    if params.model in M2135_MODELS:
        return m2135.path_loss_db(
            distance_m, params.frequency_ghz, h_bs_m, params.ue_height_m,
            effective_heights=params.effective_heights, breakpoint=params.breakpoint,
            max_range_m=params.max_range_m,
        )
    dh = np.asarray(h_bs_m, dtype=np.float64) - params.ue_height_m if height_above_user_m is None \
        else height_above_user_m
    return a2g.path_loss_db(
        distance_m, params.frequency_ghz, dh,
        a=float(params.a2g_a),  # type: ignore[arg-type]
        b=float(params.a2g_b),  # type: ignore[arg-type]
        eta_los_db=float(params.a2g_eta_los_db),  # type: ignore[arg-type]
        eta_nlos_db=float(params.a2g_eta_nlos_db),  # type: ignore[arg-type]
        max_range_m=params.max_range_m,
    )


def link_snr_db(path_loss, params: RadioParameters) -> np.ndarray:
    """SNR (dB) of one resource block at the given path loss: steps 2 of the chain."""
    return snr_db(params.tx_power_dbm, path_loss, params.noise_dbm,
                  per_rb_power_db=params.per_rb_power_db, noise_figure_db=params.noise_figure_db)


def cqi_and_throughput(snr, params: RadioParameters, snr_table: SnrTable | None = None):
    """(CQI int8, T Mbit/s) of each SNR: the ns-3 mapping, or a measured table's bits."""
    if snr_table is None:
        cqi = cqi_from_snr(snr, ber=params.ber)
        return cqi, throughput_T_mbps(cqi, params.resource_blocks, params.overhead_fraction)
    bits = snr_table.bits_per_rb_at(snr)
    cqi = equivalent_cqi(bits, overhead_fraction=params.overhead_fraction)
    return cqi, throughput_from_bits_per_rb_mbps(bits, params.resource_blocks)


def throughput_at_distance_mbps(
    distance_m, params: RadioParameters | None = None, *, h_bs_m: float = 50.0
) -> np.ndarray:
    """T (Mbit/s) at each 3-D distance from a UAV ``h_bs_m`` above flat ground: the whole chain.

    0 below CQI 1 and beyond the model's range.  ``params`` defaults to the default preset.
    """
    p = RadioParameters() if params is None else params
    d = np.asarray(distance_m, dtype=np.float64)
    snr = link_snr_db(path_loss_db(d, h_bs_m, p), p)
    return np.asarray(cqi_and_throughput(snr, p)[1], dtype=np.float64)


def distance_throughput(
    params: RadioParameters | None = None, *, h_bs_m: float = 50.0
) -> Callable[[np.ndarray], np.ndarray]:
    """T as a function of the 3-D distance alone (what a planning instance generator takes)."""

    def t_of_distance(distance_m: np.ndarray) -> np.ndarray:
        return throughput_at_distance_mbps(distance_m, params, h_bs_m=h_bs_m)

    return t_of_distance


def _pair_geometry(areas, zones, ue_height_m: float, area_ground_m, zone_ground_m):
    """3-D distance and the UAV's height above the user for every (area, zone) pair."""
    n_a, n_z = len(areas), len(zones)
    a_ground = np.zeros(n_a) if area_ground_m is None else np.asarray(area_ground_m, np.float64)
    z_ground = np.zeros(n_z) if zone_ground_m is None else np.asarray(zone_ground_m, np.float64)
    if a_ground.shape != (n_a,) or z_ground.shape != (n_z,):
        raise InputError(
            f"ground elevations must have one value per area ({n_a}) / zone ({n_z})",
            field="area_ground_m/zone_ground_m",
        )
    dx = areas[:, None, 0] - zones[None, :, 0]
    dy = areas[:, None, 1] - zones[None, :, 1]
    dz = (z_ground + zones[:, 2])[None, :] - (a_ground + ue_height_m)[:, None]
    return np.sqrt(dx * dx + dy * dy + dz * dz), dz


def _check_coordinates(areas: np.ndarray, zones: np.ndarray) -> None:
    if areas.ndim != 2 or areas.shape[1] != 2:
        raise InputError(f"expected shape (A, 2); got {areas.shape}", field="areas_xy_m")
    if zones.ndim != 2 or zones.shape[1] != 3:
        raise InputError(f"expected shape (Z, 3); got {zones.shape}", field="zones_xyz_m")
    if not (np.all(np.isfinite(areas)) and np.all(np.isfinite(zones))):
        raise InputError("coordinates must be finite", field="areas_xy_m/zones_xyz_m")


def throughput_table(
    areas_xy_m,
    zones_xyz_m,
    params: RadioParameters | None = None,
    *,
    snr_table: SnrTable | None = None,
    area_ground_m=None,
    zone_ground_m=None,
) -> pd.DataFrame:
    """The contract's ``throughput`` table: T(a,z) for every (area, zone) pair with T > 0.

    Parameters
    ----------
    areas_xy_m:
        (A, 2) area centroids, metres; row a is ``area_id`` a.
    zones_xyz_m:
        (Z, 3) zone x, y and altitude above ground (h_BS), metres; row z is ``zone_id`` z.
    params:
        the radio model and its constants (default: the ``m2135-umi-los`` preset).
    snr_table:
        a measured table (:func:`~pipeline.coverage.radio.cqi.load_snr_table`) replacing the
        CQI mapping; ``cqi`` is then the equivalent CQI of its bits.
    area_ground_m, zone_ground_m:
        optional ground elevation (metres) below each area / zone; default 0 (flat).

    Returns
    -------
    DataFrame with ``area_id``, ``zone_id`` (int32), ``distance_m``, ``path_loss_db``,
    ``snr_db`` (float64), ``cqi`` (int8, 1..15), ``throughput_mbps`` (float64), sorted by
    (area_id, zone_id).  Vectorised over all A x Z pairs.
    """
    p = RadioParameters() if params is None else params
    areas = np.asarray(areas_xy_m, dtype=np.float64)
    zones = np.asarray(zones_xyz_m, dtype=np.float64)
    _check_coordinates(areas, zones)
    distance, dz = _pair_geometry(areas, zones, p.ue_height_m, area_ground_m, zone_ground_m)
    pl = path_loss_db(distance, zones[None, :, 2], p, height_above_user_m=dz)
    snr = link_snr_db(pl, p)
    cqi, t = cqi_and_throughput(snr, p, snr_table)
    a_idx, z_idx = np.nonzero(t > 0)  # row-major: sorted by (area, zone)
    return pd.DataFrame(
        {
            "area_id": a_idx.astype(np.int32),
            "zone_id": z_idx.astype(np.int32),
            "distance_m": distance[a_idx, z_idx],
            "path_loss_db": pl[a_idx, z_idx],
            "snr_db": snr[a_idx, z_idx],
            "cqi": cqi[a_idx, z_idx].astype(np.int8),
            "throughput_mbps": t[a_idx, z_idx],
        },
        columns=_THROUGHPUT_COLUMNS,
    )


def radio_parameters(
    params: RadioParameters | None = None,
    *,
    uav_altitude_m: float | None = None,
    snr_table: SnrTable | None = None,
    ground_elevation: bool = False,
) -> dict[str, Any]:
    """Every radio constant a build used, for the manifest (JSON-serialisable).

    The contract's keys (``radio_model``, ``uav_altitude_m``, ``ue_height_m``,
    ``frequency_ghz``, ``tx_power_dbm``, ``tx_power_per_rb_dbm``, ``noise_dbm``,
    ``noise_figure_db``, ``resource_blocks``), every field of :class:`RadioParameters`
    (the air-to-ground ones only for that model), the path-loss formula's name, the
    breakpoint distance, the SNR offset, the CQI mapping's name with its efficiencies and
    SNR thresholds, and the resource elements per RB and ms.
    """
    p = RadioParameters() if params is None else params
    fields = p.as_dict()
    if p.model in M2135_MODELS:
        for key in ("a2g_a", "a2g_b", "a2g_eta_los_db", "a2g_eta_nlos_db"):
            fields.pop(key)
    out: dict[str, Any] = {
        "radio_model": p.model,
        **{k: v for k, v in fields.items() if k != "model"},
        "uav_altitude_m": None if uav_altitude_m is None else float(uav_altitude_m),
        "path_loss_model": PATH_LOSS_NAMES[p.model],
        "tx_power_per_rb_dbm": p.tx_power_per_rb_dbm,
        "per_rb_power_db": p.per_rb_power_db,
        "snr_offset_db": p.per_rb_power_db - p.noise_figure_db,
        "cqi_mapping": DEFAULT_MAPPING_NAME if snr_table is None else snr_table.name,
        "re_per_rb_ms": RE_PER_RB_MS,
        "ground_elevation": "per-area/zone" if ground_elevation else "flat",
    }
    if p.model in M2135_MODELS and p.breakpoint and uav_altitude_m is not None:
        out["breakpoint_distance_m"] = float(m2135.breakpoint_distance_m(p.frequency_ghz, uav_altitude_m,
                                                                          p.ue_height_m))
    if snr_table is None:
        out["cqi_efficiency"] = CQI_EFFICIENCY[1:].tolist()
        out["cqi_snr_thresholds_db"] = cqi_snr_thresholds_db(ber=p.ber).tolist()
    else:
        out["snr_table"] = {"snr_db": snr_table.snr_db.tolist(), "bits_per_rb": snr_table.bits_per_rb.tolist()}
    return out
