"""The radio presets against hand-computed values, preset/override precedence, bad values.

Every expected number is derived in the comments from the formulas of the references
(ITU-R M.2135-1 Table A1-2; Al-Hourani et al. 2014; ns-3's CQI rule), with the paper's
geometry: a UAV 50 m above flat ground, a user 1.5 m above it (vertical gap 48.5 m), 1.8 GHz.
The CQI thresholds used below are SNR_k = 10 log10(Γ (2^eff_k − 1)), Γ = −ln(5·5e-5)/1.5 =
5.529366 and eff_k of TS 36.213 Table 7.2.3-1:
CQI 1: −2.1067 dB, 2: −0.1078, 4: 4.5650, 5: 6.6517, 12: 18.8732, 13: 20.8505, 15: 24.0547;
T(CQI) = eff × 168 RE × 100 RB / 1000: CQI 1 2.55864, 4 10.10688, 5 14.7336,
12 65.55864, 15 93.31896 Mbit/s.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.config import RadioSettings, load_scenario
from pipeline.coverage import radio
from pipeline.errors import ConfigError

T_CQI = {1: 2.55864, 4: 10.10688, 5: 14.7336, 12: 65.55864, 15: 93.31896}


def _t(d_m, model: str, **overrides) -> np.ndarray:
    return radio.throughput_at_distance_mbps(np.asarray(d_m, dtype=float), radio.preset(model, **overrides))


# ------------------------------------------------------------- m2135-umi-los
def test_m2135_preset_constants():
    p = radio.preset("m2135-umi-los")
    assert p == radio.RadioParameters()  # the default
    assert (p.effective_heights, p.breakpoint, p.max_range_m) == (True, True, 5000.0)
    assert (p.tx_power_per_rb, p.noise_figure_db) == (False, 9.0)
    # 30 dBm shared by 100 RBs: 30 − 10 log10(100) = 10 dBm per RB
    assert p.tx_power_per_rb_dbm == pytest.approx(10.0)


def test_m2135_below_the_breakpoint_uses_the_near_range_formula():
    # d'BP = 4 h'BS h'UT f / c = 4 · 49 · 0.5 · 1.8e9 / 299792458 = 588.4071 m
    assert radio.breakpoint_distance_m(1.8, 50.0, 1.5) == pytest.approx(588.4071, abs=1e-4)
    p = radio.preset("m2135-umi-los")
    # d = 100 m: 22 log10(100) + 28 + 20 log10(1.8) = 44 + 28 + 5.105450 = 77.105450 dB
    # d = 500 m: 22 · 2.698970 + 33.105450 = 92.482790 dB
    pl = radio.path_loss_db(np.array([100.0, 500.0]), 50.0, p)
    np.testing.assert_allclose(pl, [77.105450, 92.482790], atol=1e-5)
    # SNR = 10 dBm − PL + 121.45 − 9 = 122.45 − PL: 45.34 and 29.97 dB, both CQI 15
    np.testing.assert_allclose(_t([100.0, 500.0], "m2135-umi-los"), [T_CQI[15]] * 2)


def test_m2135_above_the_breakpoint_uses_eq_11_with_effective_heights():
    p = radio.preset("m2135-umi-los")
    # d = 1000 m: 40·3 + 7.8 − 18 log10(49) − 18 log10(0.5) + 2 log10(1.8)
    #           = 120 + 7.8 − 30.423530 + 5.418539 + 0.510545 = 103.305555 dB
    # d = 2000 m: + 40 log10(2) = + 12.041200 → 115.346755 dB
    pl = radio.path_loss_db(np.array([1000.0, 2000.0]), 50.0, p)
    np.testing.assert_allclose(pl, [103.305555, 115.346755], atol=1e-5)
    # SNR 19.1444 dB → CQI 12 (18.8732 ≤ s < 20.8505); 7.1032 dB → CQI 5 (6.6517 ≤ s < 8.4276)
    np.testing.assert_allclose(_t([1000.0, 2000.0], "m2135-umi-los"), [T_CQI[12], T_CQI[5]])


def test_m2135_no_service_beyond_5_km_even_with_a_strong_link():
    # with the paper's power per RB and no noise figure (explicit overrides) the SNR at
    # 4999 m is 30 + 121.45 − (103.305555 + 40 log10(4.999)) = 151.45 − 131.260881 = 20.1891
    # dB (CQI 12); at 5001 m the model does not apply: T = 0
    t = _t([4999.0, 5001.0], "m2135-umi-los", tx_power_per_rb=True, noise_figure_db=0.0)
    np.testing.assert_allclose(t, [T_CQI[12], 0.0])
    # and the preset itself: SNR at 4999 m = 122.45 − 131.260881 = −8.81 dB, under CQI 1
    assert _t([4999.0], "m2135-umi-los").tolist() == [0.0]


def test_m2135_radii_of_cqi_15_and_cqi_1():
    # above d'BP, PL = 40 log10(d) − 16.694445.  CQI 15 needs PL ≤ 122.45 − 24.0547 = 98.3953:
    # log10 d ≤ 115.0897 / 40, d ≤ 753.9 m.  CQI 1 needs PL ≤ 122.45 + 2.1067 = 124.5567:
    # log10 d ≤ 141.2511 / 40, d ≤ 3398.3 m.  At 750 m SNR = 24.142 (CQI 15), at 760 m 23.912
    # (CQI 14); at 3390 m −2.064 (CQI 1), at 3410 m −2.166 (none).
    assert _t([750.0, 760.0], "m2135-umi-los").tolist() == [T_CQI[15], pytest.approx(85.93536)]
    assert _t([3390.0], "m2135-umi-los")[0] == pytest.approx(T_CQI[1])
    assert _t([3410.0], "m2135-umi-los")[0] == 0.0


# ------------------------------------------------------------- paper-literal
def test_paper_literal_is_flat_to_kilometres():
    p = radio.preset("paper-literal")
    assert (p.tx_power_per_rb, p.noise_figure_db, p.effective_heights, p.breakpoint, p.max_range_m) == (
        True, 0.0, False, False, None)
    # d = 1000 m: 120 + 7.8 − 18 log10(50) − 18 log10(1.5) + 2 log10(1.8) = 94.559442 dB,
    # SNR = 30 − 94.559442 + 121.45 = 56.8906 → CQI 15; d = 6000 m: + 31.126050 → SNR
    # 25.7645 → CQI 15; d = 20 km: + 52.041200 → SNR 4.8494 → CQI 4 (4.5650 ≤ s < 6.6517)
    np.testing.assert_allclose(radio.path_loss_db(1000.0, 50.0, p), 94.559442, atol=1e-5)
    np.testing.assert_allclose(_t([1000.0, 6000.0, 20000.0], "paper-literal"),
                               [T_CQI[15], T_CQI[15], T_CQI[4]])


# ------------------------------------------------------------------ a2g-urban
def test_a2g_los_probability_and_elevation():
    # straight below: θ = 90°; P = 1 / (1 + 9.61 exp(−0.16 (90 − 9.61))) = 0.999975
    # 1 km away: θ = asin(48.5/1000) = 2.7799°; P = 1 / (1 + 9.61 e^{1.092822}) = 0.033712
    theta = radio.a2g.elevation_angle_deg(np.array([48.5, 1000.0]), 48.5)
    np.testing.assert_allclose(theta, [90.0, 2.7799], atol=1e-4)
    np.testing.assert_allclose(radio.a2g.los_probability(theta, 9.61, 0.16), [0.999975, 0.033712], atol=1e-6)
    # the S-curve's midpoint: at θ = a, P = 1 / (1 + a)
    assert radio.a2g.los_probability(9.61, 9.61, 0.16) == pytest.approx(1 / 10.61)


def test_a2g_path_loss_and_throughput_hand_values():
    p = radio.preset("a2g-urban")
    assert (p.a2g_a, p.a2g_b, p.a2g_eta_los_db, p.a2g_eta_nlos_db) == (9.61, 0.16, 1.0, 20.0)
    # FSPL = 20 log10(4π f d / c): 4π · 1.8e9 / 299792458 = 75.4499 per metre
    # d = 100 m:  FSPL 77.5532, θ = 29.0125°, P_LOS = 0.698803: PL = 77.5532 + 0.6988 + 0.3012·20 = 84.2760
    # d = 1000 m: FSPL 97.5532, P_LOS = 0.033712: PL = 97.5532 + 0.0337 + 0.9663·20 = 116.9127
    # d = 2000 m: FSPL 103.5738, θ = 1.3896°, P_LOS = 0.027171: PL = 123.0576
    pl = radio.path_loss_db(np.array([100.0, 1000.0, 2000.0]), 50.0, p)
    np.testing.assert_allclose(pl, [84.2760, 116.9127, 123.0576], atol=1e-4)
    # SNR = 10 − PL + 121.45 − 9 = 122.45 − PL: 38.17 (CQI 15), 5.5373 (CQI 4), −0.6076 (CQI 1)
    np.testing.assert_allclose(_t([100.0, 1000.0, 2000.0], "a2g-urban"), [T_CQI[15], T_CQI[4], T_CQI[1]])
    # beyond: 3 km gives FSPL 107.0956 and P_LOS ≈ 0.0251, SNR < −4 dB: no service
    assert _t([3000.0], "a2g-urban").tolist() == [0.0]


def test_a2g_is_not_monotone_only_in_distance_but_in_elevation():
    # the same 3-D distance seen from higher up has a larger elevation, more LOS, less loss
    p = radio.preset("a2g-urban")
    low = radio.path_loss_db(500.0, 50.0, p)
    high = radio.path_loss_db(500.0, 300.0, p)
    assert high < low - 5.0


def test_every_preset_is_non_increasing_with_distance_and_zero_far_away():
    d = np.geomspace(48.5, 50_000.0, 2000)
    for model in radio.MODELS:
        t = _t(d, model)
        assert np.all(np.diff(t) <= 1e-12), model
        assert t[0] == pytest.approx(T_CQI[15]) and t[-1] == 0.0, model


# ------------------------------------------------------------- the table
def test_throughput_table_leaves_out_pairs_under_cqi_1_and_beyond_range():
    # areas 0.1, 1, 3.5 and 6 km east of a zone at 50 m: under m2135 only the first two
    # are served (3.5 km is under CQI 1, 6 km beyond the model's range)
    areas = np.array([[100.0, 0.0], [1000.0, 0.0], [3500.0, 0.0], [6000.0, 0.0]])
    zones = np.array([[0.0, 0.0, 50.0]])
    tab = radio.throughput_table(areas, zones, radio.preset("m2135-umi-los"))
    assert tab["area_id"].tolist() == [0, 1]
    d1 = math.hypot(1000.0, 48.5)  # 1001.175 m: PL = 103.305555 + 40 log10(1.001175) = 103.3259
    assert tab["distance_m"].iloc[1] == pytest.approx(d1)
    assert tab["path_loss_db"].iloc[1] == pytest.approx(103.305555 + 40 * math.log10(d1 / 1000), abs=1e-5)
    assert tab["snr_db"].iloc[1] == pytest.approx(122.45 - tab["path_loss_db"].iloc[1])
    assert tab["cqi"].tolist() == [15, 12]
    paper = radio.throughput_table(areas, zones, radio.preset("paper-literal"))
    assert paper["area_id"].tolist() == [0, 1, 2, 3] and (paper["cqi"] == 15).all()


def test_radio_parameters_record_every_constant():
    m = radio.radio_parameters(radio.preset("m2135-umi-los"), uav_altitude_m=50.0)
    for key in ("radio_model", "uav_altitude_m", "ue_height_m", "frequency_ghz", "tx_power_dbm",
                "tx_power_per_rb_dbm", "noise_dbm", "noise_figure_db", "resource_blocks", "cqi_mapping",
                "cqi_efficiency", "cqi_snr_thresholds_db", "effective_heights", "breakpoint", "max_range_m",
                "ber", "overhead_fraction", "re_per_rb_ms", "path_loss_model"):
        assert key in m, key
    assert m["radio_model"] == "m2135-umi-los"
    assert (m["tx_power_dbm"], m["tx_power_per_rb_dbm"], m["noise_dbm"], m["noise_figure_db"]) == (
        30.0, 10.0, -121.45, 9.0)
    assert m["breakpoint_distance_m"] == pytest.approx(588.4071, abs=1e-4)
    assert m["cqi_efficiency"][-1] == 5.5547 and len(m["cqi_snr_thresholds_db"]) == 15
    assert "a2g_a" not in m
    a = radio.radio_parameters(radio.preset("a2g-urban"), uav_altitude_m=50.0)
    assert (a["a2g_a"], a["a2g_b"], a["a2g_eta_los_db"], a["a2g_eta_nlos_db"]) == (9.61, 0.16, 1.0, 20.0)
    assert "breakpoint_distance_m" not in a
    p = radio.radio_parameters(radio.preset("paper-literal"))
    assert (p["tx_power_per_rb_dbm"], p["noise_figure_db"], p["max_range_m"]) == (30.0, 0.0, None)


# ------------------------------------------------ precedence and bad values
def test_settings_take_the_preset_and_explicit_keys_override_it():
    assert RadioSettings.model_validate({}).parameters() == radio.preset("m2135-umi-los")
    assert RadioSettings.model_validate({"model": "paper-literal"}).parameters() == radio.preset("paper-literal")
    # an explicit key wins, even one equal to the dataclass default (0 dB under a 9 dB preset)
    s = RadioSettings.model_validate({"model": "m2135-umi-los", "noise_figure_db": 0.0, "breakpoint": False})
    assert s.parameters() == radio.preset("m2135-umi-los", noise_figure_db=0.0, breakpoint=False)
    s = RadioSettings.model_validate({"model": "paper-literal", "max_range_m": 5000.0})
    assert s.parameters().max_range_m == 5000.0 and s.parameters().tx_power_per_rb is True
    # the settings hold the resolved values: the model changes what the cache keys see
    dumps = {m: RadioSettings.model_validate({"model": m}).model_dump() for m in radio.MODELS}
    assert dumps["paper-literal"]["noise_figure_db"] == 0.0 and dumps["m2135-umi-los"]["noise_figure_db"] == 9.0


def test_settings_offer_exactly_the_presets_and_their_keys():
    import typing

    assert typing.get_args(RadioSettings.model_fields["model"].annotation) == radio.MODELS
    fields = {f for f in RadioSettings.model_fields if f != "snr_table"}
    assert fields == set(radio.RadioParameters().as_dict())


def test_preset_function_overrides_and_refuses_unknown_keys():
    assert radio.preset("a2g-urban", tx_power_dbm=27.0).tx_power_per_rb_dbm == pytest.approx(7.0)
    with pytest.raises(ConfigError, match="model"):
        radio.preset("free-space")
    with pytest.raises(ConfigError, match="noise_fig"):
        radio.preset("m2135-umi-los", noise_fig=3.0)


MINIMAL = """
name = "t"
[hazard]
method = "layer"
flood_layer = "f.gpkg"
[people]
tracts = "t.gpkg"
[roads]
path = "r.osm"
[region]
bbox = [0, 0, 1, 1]
"""


@pytest.mark.parametrize(
    ("radio_toml", "key", "words"),
    [
        ("model = 'free-space'", "radio.model", "paper-literal"),
        ("model = 'a2g-urban'\nbreakpoint = true", "radio.breakpoint", "only to the M.2135 models"),
        ("model = 'a2g-urban'\neffective_heights = true", "radio.effective_heights", "only to the M.2135"),
        ("a2g_a = 9.61", "radio.a2g_a", "only to model 'a2g-urban'"),
        ("model = 'paper-literal'\na2g_eta_nlos_db = 20.0", "radio.a2g_eta_nlos_db", "a2g-urban"),
        ("model = 'a2g-urban'\na2g_b = -0.16", "radio.a2g_b", "greater than 0"),
        ("noise_figure_db = -3.0", "radio.noise_figure_db", "greater than or equal to 0"),
        ("max_range_m = 0.0", "radio.max_range_m", "greater than 0"),
        ("ue_height_m = 0.8", "radio.ue_height_m", "effective heights"),
        ("resource_blocks = 0", "radio.resource_blocks", "greater than or equal to 1"),
    ],
)
def test_bad_radio_values_are_named_in_one_line(tmp_path: Path, radio_toml: str, key: str, words: str):
    path = tmp_path / "s.toml"
    path.write_text(MINIMAL + "[radio]\n" + radio_toml + "\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert "s.toml" in msg and key in msg and words in msg, msg
    assert "\n" not in msg


def test_scenario_files_name_their_radio_model():
    root = Path(__file__).resolve().parents[1] / "scenarios"
    for name in ("default.toml", "san-francisco.toml"):
        s = load_scenario(root / name).scenario
        assert s.radio.model == "m2135-umi-los"
        assert s.manifest_parameters()["radio_model"] == "m2135-umi-los"
        assert s.manifest_parameters()["tx_power_per_rb_dbm"] == pytest.approx(10.0)


def test_radio_parameters_refuse_bad_values_naming_the_field():
    with pytest.raises(ConfigError, match="a2g_a"):
        radio.RadioParameters(model="a2g-urban", effective_heights=False, breakpoint=False)
    with pytest.raises(ConfigError, match="resource_blocks"):
        radio.RadioParameters(resource_blocks=0)
    with pytest.raises(ConfigError, match="max_range_m"):
        radio.preset("paper-literal", max_range_m=float("inf"))


# ------------------------------------------- the planners' instances take T(d)
def test_random_instance_takes_the_coverage_radio_as_a_function_of_distance():
    from pipeline.errors import InstanceError
    from pipeline.planning.random_instance import random_instance

    args = dict(n_areas=30, n_zones=9, n_sites=2, steps=6, drones=2, battery_steps=4, window_steps=2, seed=4,
                spacing_m=1500.0)
    m2135 = radio.distance_throughput(radio.preset("m2135-umi-los"), h_bs_m=50.0)
    seen = []

    def recording(d3: np.ndarray) -> np.ndarray:
        seen.append(d3.copy())
        return m2135(d3)

    inst = random_instance(**args, radio=recording)
    # called once with the (A, Z) 3-D distances (never under the 48.5 m vertical gap) ...
    assert len(seen) == 1 and seen[0].shape == (30, 9) and seen[0].min() >= 48.5
    # ... and T is the coverage chain there, rounded to 1e-3 Mbit/s
    d3 = seen[0]
    np.testing.assert_allclose(inst.T_mbps, np.round(radio.throughput_at_distance_mbps(d3), 3))
    assert (inst.T_mbps[d3 > 3400.0] == 0).all() and (inst.T_mbps[d3 < 750.0] == round(T_CQI[15], 3)).all()
    assert (inst.T_mbps > 0).any() and (inst.T_mbps == 0).any()
    flat = random_instance(**args, radio=radio.distance_throughput(radio.preset("paper-literal")))
    assert (flat.T_mbps == round(T_CQI[15], 3)).all()  # the same square, flat under the paper's reading
    with pytest.raises(InstanceError, match="radio"):
        random_instance(**args, radio="paper")
