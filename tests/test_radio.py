"""The radio chain's steps: M.2135 path loss, SNR, CQI, T(a,z), the table, a measured SNR table.

The presets themselves (and the settings that build them) are in test_radio_presets.py.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline.coverage import radio
from pipeline.errors import ConfigError, InputError

#: the paper's reading: the chain's options are switched on one at a time from it
PAPER = radio.preset("paper-literal")


# --------------------------------------------------------------- path loss
def test_path_loss_paper_formula_hand_value():
    # d = 100 m, f = 1.8 GHz, h_BS = 50 m, h_UE = 1.5 m:
    # 40·2 + 7.8 − 18·log10(50) − 18·log10(1.5) + 2·log10(1.8)
    # = 80 + 7.8 − 30.581460 − 3.169643 + 0.510545 = 54.559442 dB
    pl = radio.m2135.path_loss_db(100.0, 1.8, 50.0, 1.5)
    assert pl == pytest.approx(54.559442, abs=1e-5)
    # 40 dB per decade of distance
    assert radio.m2135.path_loss_db(1000.0, 1.8, 50.0, 1.5) - pl == pytest.approx(40.0)


def test_path_loss_effective_heights_hand_value():
    # h' = 49 m, 0.5 m: 80 + 7.8 − 18·log10(49) − 18·log10(0.5) + 0.510545
    # = 80 + 7.8 − 30.423530 + 5.418539 + 0.510545 = 63.305554 dB
    pl = radio.m2135.path_loss_db(100.0, 1.8, 50.0, 1.5, effective_heights=True)
    assert pl == pytest.approx(63.305554, abs=1e-5)


def test_path_loss_breakpoint_near_and_far():
    # d'_BP = 4·49·0.5·1.8e9 / 299792458 = 588.41 m
    assert radio.breakpoint_distance_m(1.8, 50.0, 1.5) == pytest.approx(588.4074, abs=1e-3)
    # below: 22·log10(100) + 28 + 20·log10(1.8) = 44 + 28 + 5.105450 = 77.105450 dB
    near = radio.m2135.path_loss_db(100.0, 1.8, 50.0, 1.5, breakpoint=True)
    assert near == pytest.approx(77.105450, abs=1e-5)
    # beyond: the paper's formula unchanged
    d = np.array([600.0, 2000.0])
    np.testing.assert_allclose(
        radio.m2135.path_loss_db(d, 1.8, 50.0, 1.5, breakpoint=True),
        radio.m2135.path_loss_db(d, 1.8, 50.0, 1.5),
    )


def test_path_loss_max_range_gives_no_service():
    d = np.array([4000.0, 5000.0, 5000.1, 8000.0])
    pl = radio.m2135.path_loss_db(d, 1.8, 50.0, 1.5, max_range_m=radio.M2135_MAX_RANGE_M)
    assert np.all(np.isfinite(pl[:2])) and np.all(np.isinf(pl[2:]))
    assert radio.cqi_from_snr(radio.snr_db(30.0, pl, -121.45))[2:].tolist() == [0, 0]


def test_path_loss_rejects_bad_input():
    with pytest.raises(InputError, match="distance_m"):
        radio.m2135.path_loss_db(np.array([10.0, 0.0]), 1.8, 50.0, 1.5)
    with pytest.raises(ConfigError, match="h_bs_m"):
        radio.m2135.path_loss_db(10.0, 1.8, 1.0, 1.5, effective_heights=True)


# --------------------------------------------------------------------- SNR
def test_snr_paper_values_and_options():
    pl = 54.559442
    # 30 − 54.559442 − (−121.45) = 96.890558 dB
    assert radio.snr_db(30.0, pl, -121.45) == pytest.approx(96.890558, abs=1e-6)
    # shared power over 100 RBs: −10·log10(100) = −20 dB; noise figure 7 dB
    shared = radio.shared_power_offset_db(100)
    assert shared == pytest.approx(-20.0)
    assert radio.snr_db(30.0, pl, -121.45, per_rb_power_db=shared, noise_figure_db=7.0) == (
        pytest.approx(96.890558 - 27.0, abs=1e-6)
    )


# --------------------------------------------------------------------- CQI
def test_snr_gap_and_first_threshold_hand_value():
    # Γ = −ln(5·5e-5)/1.5 = 8.294050/1.5 = 5.529367
    assert radio.snr_gap(5e-5) == pytest.approx(5.529367, abs=1e-6)
    # CQI 1: 10·log10(5.529367·(2^0.1523 − 1)) = 10·log10(5.529367·0.111397) = 10·log10(0.615955)
    # = −2.1067 dB
    th = radio.cqi_snr_thresholds_db()
    assert th[0] == pytest.approx(10 * math.log10(5.529367 * (2**0.1523 - 1)), abs=1e-5)
    assert th[0] == pytest.approx(-2.1067, abs=1e-3)
    assert np.all(np.diff(th) > 0)


def test_cqi_exact_at_threshold_and_just_below():
    th = radio.cqi_snr_thresholds_db()
    at = radio.cqi_from_snr(th)
    below = radio.cqi_from_snr(np.nextafter(th, -np.inf))
    assert at.tolist() == list(range(1, 16))
    assert below.tolist() == list(range(0, 15))
    assert radio.cqi_from_snr(np.array([-np.inf, -50.0, 200.0])).tolist() == [0, 0, 15]
    assert radio.cqi_from_snr(th).dtype == np.int8


def test_cqi_matches_spectral_efficiency_rule():
    # CQI = the highest level whose efficiency does not exceed s = log2(1 + SNR/Γ)
    snr = np.random.default_rng(1).uniform(-10, 40, 5000)
    s = radio.spectral_efficiency(snr)
    expected = (radio.CQI_EFFICIENCY[1:][None, :] <= s[:, None]).sum(axis=1)
    np.testing.assert_array_equal(radio.cqi_from_snr(snr), expected)


def test_rb_bits_and_throughput_hand_values():
    # CQI 15: 5.5547 bits/RE × 168 RE = 933.1896 bits per RB per ms; × 100 RB = 93.31896 Mbit/s
    assert radio.rb_bits_per_ms(15) == pytest.approx(933.1896)
    assert radio.throughput_T_mbps(15) == pytest.approx(93.31896)
    # CQI 1, 25 RBs, 25 % overhead: 0.1523·168·0.75·25/1000 = 0.479745
    assert radio.throughput_T_mbps(1, 25, 0.25) == pytest.approx(0.479745)
    assert radio.throughput_T_mbps(0) == 0.0
    with pytest.raises(InputError, match="cqi"):
        radio.rb_bits_per_ms(16)


# ------------------------------------------------------------------ T(a,z)
@pytest.mark.parametrize(
    "options",
    [{}, {"tx_power_per_rb": False}, {"breakpoint": True, "effective_heights": True},
     {"max_range_m": 5000.0, "noise_figure_db": 9.0}],
)
def test_throughput_non_increasing_in_distance(options):
    x = np.geomspace(1.0, 50000.0, 400)
    areas = np.c_[x, np.zeros_like(x)]
    params = radio.preset("paper-literal", **options)
    tab = radio.throughput_table(areas, np.array([[0.0, 0.0, 50.0]]), params)
    t = np.zeros(len(x))
    t[tab["area_id"].to_numpy()] = tab["throughput_mbps"].to_numpy()
    assert np.all(np.diff(t) <= 1e-12)
    assert t[0] > 0 and t[-1] == 0  # served near, not at 50 km (paper's CQI 1 reach: ~30 km)


def test_shared_power_reading_shrinks_the_range():
    x = np.linspace(0.0, 12000.0, 241)
    areas = np.c_[x, np.zeros_like(x)]
    z = np.array([[0.0, 0.0, 50.0]])
    per_rb = radio.throughput_table(areas, z, PAPER)
    shared = radio.throughput_table(areas, z, PAPER.replace(tx_power_per_rb=False))
    assert set(shared["area_id"]) < set(per_rb["area_id"])
    # 20 dB less SNR at 40 dB/decade: the same CQI at 10^(-0.5) of the distance
    d15 = per_rb.loc[per_rb.cqi == 15, "distance_m"].max()
    s15 = shared.loc[shared.cqi == 15, "distance_m"].max()
    assert s15 / d15 == pytest.approx(10**-0.5, rel=0.03)


def test_throughput_table_contract_and_values():
    rng = np.random.default_rng(3)
    areas = rng.uniform(0, 30000, (40, 2))
    zones = np.c_[rng.uniform(0, 30000, (7, 2)), np.full(7, 50.0)]
    tab = radio.throughput_table(areas, zones, PAPER)
    assert list(tab.columns) == ["area_id", "zone_id", "distance_m", "path_loss_db", "snr_db",
                                 "cqi", "throughput_mbps"]
    assert tab.dtypes.astype(str).tolist() == ["int32", "int32", "float64", "float64", "float64",
                                               "int8", "float64"]
    assert 0 < len(tab) < 40 * 7  # far pairs left out
    assert tab["cqi"].between(1, 15).all() and (tab["throughput_mbps"] > 0).all()
    keys = tab[["area_id", "zone_id"]].to_numpy()
    assert np.all(np.lexsort((keys[:, 1], keys[:, 0])) == np.arange(len(tab)))
    row = tab.iloc[len(tab) // 2]
    a, z = int(row.area_id), int(row.zone_id)
    d = math.sqrt(((areas[a] - zones[z, :2]) ** 2).sum() + (50.0 - 1.5) ** 2)
    assert row.distance_m == pytest.approx(d)
    pl = 40 * math.log10(d) + 7.8 - 18 * math.log10(50) - 18 * math.log10(1.5) + 2 * math.log10(1.8)
    assert row.path_loss_db == pytest.approx(pl)
    assert row.snr_db == pytest.approx(30 - pl + 121.45)
    assert row.throughput_mbps == pytest.approx(radio.CQI_EFFICIENCY[int(row.cqi)] * 168 * 100 / 1000)
    # every pair not listed has T = 0: recompute densely
    far = np.hypot(*(areas[:, None, :] - zones[None, :, :2]).transpose(2, 0, 1))
    far_snr = 30 + 121.45 - radio.m2135.path_loss_db(np.sqrt(far**2 + 48.5**2), 1.8, 50.0, 1.5)
    assert (radio.cqi_from_snr(far_snr) > 0).sum() == len(tab)


def test_ground_elevation_changes_the_3d_distance():
    areas = np.array([[0.0, 0.0]])
    zones = np.array([[300.0, 400.0, 50.0]])
    flat = radio.throughput_table(areas, zones, PAPER)
    # zone ground 100 m above the area's ground: vertical gap 148.5 m instead of 48.5 m
    hilly = radio.throughput_table(areas, zones, PAPER, area_ground_m=[0.0], zone_ground_m=[100.0])
    assert flat.distance_m.iloc[0] == pytest.approx(math.sqrt(500**2 + 48.5**2))
    assert hilly.distance_m.iloc[0] == pytest.approx(math.sqrt(500**2 + 148.5**2))


def test_throughput_table_rejects_bad_shapes():
    with pytest.raises(InputError, match="zones_xyz_m"):
        radio.throughput_table(np.zeros((3, 2)), np.zeros((2, 2)))


# ------------------------------------------------------------ measured table
def test_snr_table_replaces_the_mapping(tmp_path):
    csv = tmp_path / "measured.csv"
    pd.DataFrame({"snr_db": [0.0, 10.0, 20.0], "bits_per_rb": [100.0, 400.0, 900.0]}).to_csv(
        csv, index=False
    )
    table = radio.load_snr_table(csv)
    assert table.bits_per_rb_at([-1.0, 0.0, 9.99, 10.0, 50.0]).tolist() == [0, 100, 100, 400, 900]
    # SNR = 30 + 121.45 − PL; choose distances for SNR 15 dB and 5 dB and −5 dB
    z = np.array([[0.0, 0.0, 50.0]])
    pl_target = np.array([30 + 121.45 - 15, 30 + 121.45 - 5, 30 + 121.45 + 5])
    base = 7.8 - 18 * math.log10(50) - 18 * math.log10(1.5) + 2 * math.log10(1.8)
    d3 = 10 ** ((pl_target - base) / 40)
    areas = np.c_[np.sqrt(d3**2 - 48.5**2), np.zeros(3)]
    tab = radio.throughput_table(areas, z, PAPER, snr_table=table)
    assert tab["area_id"].tolist() == [0, 1]
    np.testing.assert_allclose(tab["throughput_mbps"], [400 * 100 / 1000, 100 * 100 / 1000])
    # equivalent CQI: 400/168 = 2.38 bits/RE → CQI 8 (1.9141 ≤ 2.38 < 2.4063); 100/168 → CQI 3
    assert tab["cqi"].tolist() == [8, 3]
    man = radio.radio_parameters(PAPER, snr_table=table)
    assert man["cqi_mapping"] == "table:measured.csv" and "cqi_efficiency" not in man
    assert man["snr_table"]["bits_per_rb"] == [100.0, 400.0, 900.0]


@pytest.mark.parametrize(
    "frame, field",
    [
        ({"snr_db": [0.0, 10.0], "bits": [1.0, 2.0]}, "bits_per_rb"),
        ({"snr_db": [0.0, 10.0], "bits_per_rb": [5.0, 2.0]}, "bits_per_rb"),
        ({"snr_db": [10.0, 0.0], "bits_per_rb": [1.0, 2.0]}, "snr_db"),
        ({"snr_db": [0.0, "x"], "bits_per_rb": [1.0, 2.0]}, "snr_db"),
    ],
)
def test_snr_table_validation(tmp_path, frame, field):
    csv = tmp_path / "bad.csv"
    pd.DataFrame(frame).to_csv(csv, index=False)
    with pytest.raises(InputError) as err:
        radio.load_snr_table(csv)
    msg = str(err.value)
    assert "bad.csv" in msg and field in msg and "\n" not in msg


def test_radio_parameters_for_manifest():
    p = radio.radio_parameters(PAPER.replace(tx_power_per_rb=False, noise_figure_db=5.0), uav_altitude_m=50.0)
    for key in ("uav_altitude_m", "ue_height_m", "frequency_ghz", "tx_power_dbm", "noise_dbm",
                "resource_blocks", "effective_heights", "breakpoint", "cqi_mapping"):
        assert key in p
    assert p["cqi_mapping"] == radio.DEFAULT_MAPPING_NAME
    assert p["snr_offset_db"] == pytest.approx(-25.0)
    assert p["effective_heights"] is False and p["breakpoint"] is False
