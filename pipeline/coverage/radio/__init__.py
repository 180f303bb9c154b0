"""The radio model: path loss, SNR, CQI and the best-case throughput T(a,z).

A family of models, one module each (pvlib style), all driven by one frozen
:class:`RadioParameters` that the scenario's ``[radio]`` section builds:

- :mod:`.parameters`: :class:`RadioParameters`, the presets ``paper-literal``,
  ``m2135-umi-los`` (default) and ``a2g-urban`` (:data:`PRESETS`, :func:`preset`);
- :mod:`.m2135`: ITU-R M.2135 UMi LOS path loss, the paper's eq. (11), with the
  recommendation's effective heights, breakpoint and range;
- :mod:`.a2g`: the air-to-ground path loss of Al-Hourani et al. 2014;
- :mod:`.link`: the SNR of one resource block;
- :mod:`.cqi`: SNR to CQI (ns-3's LTE AMC) and CQI to T, or a measured SNR table;
- :mod:`.table`: the chain over every (area, zone) pair (:func:`throughput_table`, the
  contract's ``throughput`` table), over distances (:func:`throughput_at_distance_mbps`),
  and every constant for the manifest (:func:`radio_parameters`).
"""

from pipeline.coverage.radio import a2g, cqi, link, m2135, parameters
from pipeline.coverage.radio.cqi import (
    CQI_EFFICIENCY,
    DEFAULT_MAPPING_NAME,
    RE_PER_RB_MS,
    SnrTable,
    cqi_from_snr,
    cqi_snr_thresholds_db,
    equivalent_cqi,
    load_snr_table,
    rb_bits_per_ms,
    snr_gap,
    spectral_efficiency,
    throughput_from_bits_per_rb_mbps,
    throughput_T_mbps,
)
from pipeline.coverage.radio.link import shared_power_offset_db, snr_db
from pipeline.coverage.radio.m2135 import SPEED_OF_LIGHT_MPS, breakpoint_distance_m
from pipeline.coverage.radio.parameters import (
    DEFAULT_MODEL,
    M2135_MAX_RANGE_M,
    MODELS,
    PRESETS,
    RadioParameters,
    preset,
)
from pipeline.coverage.radio.table import (
    distance_throughput,
    path_loss_db,
    radio_parameters,
    throughput_at_distance_mbps,
    throughput_table,
)

__all__ = [
    "a2g", "cqi", "link", "m2135", "parameters",
    "CQI_EFFICIENCY", "DEFAULT_MAPPING_NAME", "DEFAULT_MODEL", "M2135_MAX_RANGE_M", "MODELS", "PRESETS",
    "RE_PER_RB_MS", "SPEED_OF_LIGHT_MPS", "RadioParameters", "SnrTable",
    "breakpoint_distance_m", "cqi_from_snr", "cqi_snr_thresholds_db", "distance_throughput",
    "equivalent_cqi", "load_snr_table", "path_loss_db", "preset", "radio_parameters", "rb_bits_per_ms",
    "shared_power_offset_db", "snr_db", "snr_gap", "spectral_efficiency", "throughput_at_distance_mbps",
    "throughput_from_bits_per_rb_mbps", "throughput_T_mbps", "throughput_table",
]
