"""Air-to-ground path loss of Al-Hourani, Kandeepan and Lardner (2014), the ``a2g-urban`` model.

A low-altitude platform reaches a ground user in line of sight (LOS) with a probability
that grows with the elevation angle θ (degrees) as an S-curve, and each kind of link adds a
mean excess loss η to the free-space loss [1]_::

    P_LOS(θ) = 1 / (1 + a exp(-b (θ - a)))
    FSPL(d)  = 20 log10(4 π f d / c)                         (f in Hz, d in metres)
    PL(d, θ) = FSPL(d) + P_LOS(θ) η_LOS + (1 - P_LOS(θ)) η_NLOS

the mean path loss over the two kinds of link.  Urban environment: (a, b) = (9.61, 0.16),
(η_LOS, η_NLOS) = (1, 20) dB [1]_.  θ = asin(Δh / d), Δh the UAV's height above the
user (h_BS - h_UE on flat ground) and d the 3-D distance, so
that a UAV at 50 m sees a user 48.5 m below at θ = 90° straight down and at 2.8° from
1 km away.

References
----------
.. [1] A. Al-Hourani, S. Kandeepan, S. Lardner, "Optimal LAP altitude for maximum
   coverage", IEEE Wireless Communications Letters 3(6):569-572, 2014.
"""

from __future__ import annotations

import numpy as np

from pipeline.coverage.radio.m2135 import SPEED_OF_LIGHT_MPS
from pipeline.errors import ConfigError, InputError


def elevation_angle_deg(distance_m, height_above_user_m) -> np.ndarray:
    """θ = asin(Δh / d) in degrees: Δh the UAV's height above the user, d the 3-D distance."""
    d = np.asarray(distance_m, dtype=np.float64)
    dh = np.asarray(height_above_user_m, dtype=np.float64)
    return np.asarray(np.degrees(np.arcsin(np.clip(dh / d, -1.0, 1.0))), dtype=np.float64)


def los_probability(elevation_deg, a: float, b: float) -> np.ndarray:
    """P_LOS(θ) = 1 / (1 + a exp(-b (θ - a))), θ in degrees (Al-Hourani et al. 2014)."""
    if not (a > 0 and b > 0):
        raise ConfigError(f"the S-curve needs a > 0 and b > 0; got a = {a}, b = {b}", field="a2g_a/a2g_b")
    theta = np.asarray(elevation_deg, dtype=np.float64)
    return np.asarray(1.0 / (1.0 + a * np.exp(-b * (theta - a))), dtype=np.float64)


def free_space_path_loss_db(distance_m, frequency_ghz: float) -> np.ndarray:
    """FSPL = 20 log10(4 π f d / c), f in Hz, d in metres (Friis)."""
    d = np.asarray(distance_m, dtype=np.float64)
    return np.asarray(20.0 * np.log10(4.0 * np.pi * frequency_ghz * 1e9 * d / SPEED_OF_LIGHT_MPS),
                      dtype=np.float64)


def path_loss_db(
    distance_m,
    frequency_ghz: float,
    height_above_user_m,
    *,
    a: float,
    b: float,
    eta_los_db: float,
    eta_nlos_db: float,
    max_range_m: float | None = None,
) -> np.ndarray:
    """Mean air-to-ground path loss FSPL + P_LOS η_LOS + (1 - P_LOS) η_NLOS, in dB.

    Parameters
    ----------
    distance_m:
        3-D UAV-to-user distance d, metres (> 0).
    frequency_ghz:
        carrier frequency, GHz.
    height_above_user_m:
        Δh, the UAV's height above the user's antenna (h_BS - h_UE on flat ground), metres:
        with d it gives the elevation angle θ (:func:`elevation_angle_deg`).
    a, b, eta_los_db, eta_nlos_db:
        the environment's S-curve parameters and mean excess losses.
    max_range_m:
        beyond it the pair gets no service (PL = +inf); None: no limit.
    """
    d = np.asarray(distance_m, dtype=np.float64)
    if not np.all(d > 0):
        raise InputError("distances must be positive and finite metres; got a value <= 0 or NaN",
                         field="distance_m")
    if frequency_ghz <= 0:
        raise ConfigError(f"must be > 0 GHz; got {frequency_ghz}", field="frequency_ghz")
    p_los = los_probability(elevation_angle_deg(d, height_above_user_m), a, b)
    pl = free_space_path_loss_db(d, frequency_ghz) + p_los * eta_los_db + (1.0 - p_los) * eta_nlos_db
    if max_range_m is not None:
        pl = np.where(d > max_range_m, np.inf, pl)
    return np.asarray(pl, dtype=np.float64)
