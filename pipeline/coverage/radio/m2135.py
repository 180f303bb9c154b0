"""ITU-R M.2135-1 UMi LOS path loss, the paper's eq. (11), with the recommendation's options.

The paper (Malandrino et al., eq. 11) writes the far-range formula of ITU-R M.2135 UMi
LOS with the actual antenna heights at every distance [1]_::

    PL = 40 log10(d) + 7.8 - 18 log10(h_BS) - 18 log10(h_UE) + 2 log10(f)

d the 3-D distance in metres, f in GHz, heights in metres.  The recommendation itself
(Table A1-2 and its note 1 [2]_) uses effective heights h' = h - 1 m, the near-range
formula PL = 22.0 log10(d) + 28.0 + 20 log10(f) for 10 m < d < d'_BP, the formula above
(with h') for d'_BP < d < 5 km, and d'_BP = 4 h'_BS h'_UT f_c / c with f_c in Hz.  Each
of these is a switch of :func:`path_loss_db`; the presets of
:mod:`pipeline.coverage.radio.parameters` set them.

References
----------
.. [1] V. Malandrino et al., "Planning UAV activities for efficient user coverage in
   disaster areas", eq. (11).
.. [2] Report ITU-R M.2135-1 (12/2009), Annex 1, Table A1-2 (UMi, LOS), note 1.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.errors import ConfigError, InputError

#: Speed of light, m/s (M.2135's breakpoint distance).
SPEED_OF_LIGHT_MPS = 299_792_458.0

#: M.2135's near-range formula holds from 10 m (Table A1-2); d is clamped to it below.
M2135_MIN_RANGE_M = 10.0

#: The environment height M.2135 subtracts from both antennas (UMi: 1 m).
EFFECTIVE_HEIGHT_OFFSET_M = 1.0


def breakpoint_distance_m(frequency_ghz: float, h_bs_m, h_ue_m):
    """ITU-R M.2135-1 UMi breakpoint distance d'_BP = 4 h'_BS h'_UT f_c / c, in metres.

    h' = h - 1.0 m are M.2135's effective antenna heights (the environment height is
    1 m in UMi); f_c in Hz.  Reference: Report ITU-R M.2135-1, Annex 1, Table A1-2,
    note 1.  At 50 m, 1.5 m and 1.8 GHz: 4 x 49 x 0.5 x 1.8e9 / c = 588.41 m.
    """
    h_bs_eff = np.asarray(h_bs_m, dtype=np.float64) - EFFECTIVE_HEIGHT_OFFSET_M
    h_ue_eff = np.asarray(h_ue_m, dtype=np.float64) - EFFECTIVE_HEIGHT_OFFSET_M
    return 4.0 * h_bs_eff * h_ue_eff * (frequency_ghz * 1e9) / SPEED_OF_LIGHT_MPS


def far_range_db(distance_m, frequency_ghz: float, h_bs_m, h_ue_m) -> np.ndarray:
    """40 log10(d) + 7.8 - 18 log10(h_BS) - 18 log10(h_UE) + 2 log10(f): eq. (11)."""
    d = np.asarray(distance_m, dtype=np.float64)
    return np.asarray(
        40.0 * np.log10(d) + 7.8
        - 18.0 * np.log10(np.asarray(h_bs_m, dtype=np.float64))
        - 18.0 * np.log10(np.asarray(h_ue_m, dtype=np.float64))
        + 2.0 * math.log10(frequency_ghz),
        dtype=np.float64,
    )


def near_range_db(distance_m, frequency_ghz: float) -> np.ndarray:
    """22.0 log10(d) + 28.0 + 20 log10(f), M.2135 UMi LOS for 10 m < d < d'_BP (d clamped to 10 m)."""
    d = np.maximum(np.asarray(distance_m, dtype=np.float64), M2135_MIN_RANGE_M)
    return np.asarray(22.0 * np.log10(d) + 28.0 + 20.0 * math.log10(frequency_ghz), dtype=np.float64)


def path_loss_db(
    distance_m,
    frequency_ghz: float,
    h_bs_m,
    h_ue_m,
    *,
    effective_heights: bool = False,
    breakpoint: bool = False,
    max_range_m: float | None = None,
) -> np.ndarray:
    """Path loss PL in dB of ITU-R M.2135 UMi LOS; by default as the paper writes it (eq. 11).

    Parameters
    ----------
    distance_m:
        3-D UAV-to-user distance d, metres (> 0).
    frequency_ghz:
        carrier frequency f, GHz.
    h_bs_m, h_ue_m:
        UAV (h_BS) and user (h_UE) heights, metres.
    effective_heights:
        use h' = h - 1 m in the far-range formula, as M.2135 does.
    breakpoint:
        below M.2135's d'_BP (:func:`breakpoint_distance_m`, always from the effective
        heights, as M.2135 defines it) use :func:`near_range_db`.
    max_range_m:
        beyond it the model does not apply and the pair gets no service: PL = +inf
        (M.2135 is specified to 5 km).

    Returns
    -------
    float64 array broadcast over the inputs.
    """
    d = np.asarray(distance_m, dtype=np.float64)
    if not np.all(d > 0):
        raise InputError(
            "distances must be positive and finite metres; got a value <= 0 or NaN",
            field="distance_m",
        )
    if frequency_ghz <= 0:
        raise ConfigError(f"must be > 0 GHz; got {frequency_ghz}", field="frequency_ghz")
    h_bs = np.asarray(h_bs_m, dtype=np.float64)
    h_ue = np.asarray(h_ue_m, dtype=np.float64)
    if effective_heights:
        h_bs = h_bs - EFFECTIVE_HEIGHT_OFFSET_M
        h_ue = h_ue - EFFECTIVE_HEIGHT_OFFSET_M
    if not (np.all(h_bs > 0) and np.all(h_ue > 0)):
        raise ConfigError(
            "antenna heights used by the path-loss formula must be > 0 m "
            f"(effective heights subtract 1 m); got h_BS min {np.min(h_bs)}, "
            f"h_UE min {np.min(h_ue)}",
            field="h_bs_m/h_ue_m",
        )
    pl = far_range_db(d, frequency_ghz, h_bs, h_ue)
    if breakpoint:
        d_bp = breakpoint_distance_m(frequency_ghz, h_bs_m, h_ue_m)
        pl = np.where(d < d_bp, near_range_db(d, frequency_ghz), pl)
    if max_range_m is not None:
        pl = np.where(d > max_range_m, np.inf, pl)
    return np.asarray(pl, dtype=np.float64)
