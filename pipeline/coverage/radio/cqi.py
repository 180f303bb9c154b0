"""SNR to CQI to T: the LTE link abstraction of ns-3 and the throughput of a carrier.

1. :func:`cqi_from_snr`: the SNR mapped to the LTE CQI as ns-3's LTE module does
   (``lte-amc.cc``, Piro et al. 2010 [1]_): spectral efficiency s = log2(1 + SNR/Γ),
   Γ = -ln(5 BER)/1.5, and the highest CQI whose efficiency in 3GPP TS 36.213 Table
   7.2.3-1 [2]_ does not exceed s;
2. :func:`throughput_T_mbps`: the CQI's efficiency times the 168 resource elements of one
   resource block per 1 ms subframe (3GPP TS 36.211 §6.2 [3]_) times the carrier's
   resource blocks.

A measured SNR to bits-per-RB table (:func:`load_snr_table`) may replace both steps.

References
----------
.. [1] G. Piro, L. A. Grieco, G. Boggia, P. Camarda, "A two-level scheduling algorithm for
   QoS support in the downlink of LTE cellular networks", European Wireless 2010,
   pp. 246-253 (ns-3 ``src/lte/model/lte-amc.cc``, AMC model ``PiroEW2010``).
.. [2] 3GPP TS 36.213, "E-UTRA; Physical layer procedures", Table 7.2.3-1 (4-bit CQI table).
.. [3] 3GPP TS 36.211, "E-UTRA; Physical channels and modulation", §6.2 (resource grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.errors import ConfigError, InputError

#: 3GPP TS 36.213 Table 7.2.3-1 (4-bit CQI table): efficiency, information bits per
#: resource element, of CQI 1..15 (index 0 = CQI 0, "out of range").
CQI_EFFICIENCY = np.array(
    [0.0, 0.1523, 0.2344, 0.3770, 0.6016, 0.8770, 1.1758, 1.4766, 1.9141,
     2.4063, 2.7305, 3.3223, 3.9023, 4.5234, 5.1152, 5.5547],
    dtype=np.float64,
)

#: One LTE resource block: 12 subcarriers x 14 OFDM symbols (normal cyclic prefix) in one
#: 1 ms subframe = 168 resource elements (3GPP TS 36.211 §6.2).
SUBCARRIERS_PER_RB = 12
SYMBOLS_PER_RB_MS = 14
RE_PER_RB_MS = SUBCARRIERS_PER_RB * SYMBOLS_PER_RB_MS

#: Name of the default SNR -> CQI mapping (written to the manifest).
DEFAULT_MAPPING_NAME = "ns3-lte-amc-piro2010-ts36213-table7.2.3-1"


def snr_gap(ber: float = 5e-5) -> float:
    """SNR gap Γ = −ln(5·BER)/1.5 of the M-QAM BER bound (Piro et al. 2010; ns-3 lte-amc.cc)."""
    if not 0.0 < ber < 0.2:
        raise ConfigError(f"must be in (0, 0.2); got {ber}", field="ber")
    return -math.log(5.0 * ber) / 1.5


def spectral_efficiency(snr_db, *, ber: float = 5e-5) -> np.ndarray:
    """s = log2(1 + SNR_lin / Γ), bits per resource element (ns-3 ``LteAmc::CreateCqiFeedbacks``)."""
    snr_lin = np.power(10.0, np.asarray(snr_db, dtype=np.float64) / 10.0)
    return np.log2(1.0 + snr_lin / snr_gap(ber))


def cqi_snr_thresholds_db(*, ber: float = 5e-5) -> np.ndarray:
    """SNR (dB) at which CQI 1..15 is first reached: 10 log10(Γ (2^eff − 1)), float64[15].

    The inverse of :func:`spectral_efficiency` at each TS 36.213 efficiency.
    """
    eff = CQI_EFFICIENCY[1:]
    return 10.0 * np.log10(snr_gap(ber) * (np.power(2.0, eff) - 1.0))


def cqi_from_snr(snr_db, *, ber: float = 5e-5) -> np.ndarray:
    """CQI (int8, 0..15) of each SNR, as ns-3's LTE module (lte-amc.cc, Piro et al. 2010).

    CQI = the highest of 1..15 whose efficiency in 3GPP TS 36.213 Table 7.2.3-1 does not
    exceed s = log2(1 + SNR_lin/Γ), Γ = −ln(5·BER)/1.5; 0 when none does.  Computed in
    the SNR domain against :func:`cqi_snr_thresholds_db` (the same comparison, exact at
    the thresholds).  (ns-3 compares with "<"; "does not exceed" here means an SNR
    exactly at a threshold gets that CQI.)
    """
    s = np.asarray(snr_db, dtype=np.float64)
    if np.any(np.isnan(s)):
        raise InputError("SNR must not be NaN", field="snr_db")
    thresholds = cqi_snr_thresholds_db(ber=ber)
    return np.searchsorted(thresholds, s, side="right").astype(np.int8)


def rb_bits_per_ms(cqi, *, overhead_fraction: float = 0.0) -> np.ndarray:
    """Bits one resource block carries in one 1 ms subframe at a CQI.

    efficiency(CQI) × 12 subcarriers × 14 symbols (168 resource elements) ×
    (1 − overhead_fraction), the overhead being the control/reference-signal share of
    the REs (0 by default, as the paper).  CQI 0 carries nothing.
    """
    if not 0.0 <= overhead_fraction < 1.0:
        raise ConfigError(f"must be in [0, 1); got {overhead_fraction}", field="overhead_fraction")
    c = np.asarray(cqi)
    if c.size and (c.min() < 0 or c.max() > 15):
        raise InputError("CQI must be in 0..15", field="cqi")
    return CQI_EFFICIENCY[c.astype(np.intp)] * RE_PER_RB_MS * (1.0 - overhead_fraction)


def throughput_from_bits_per_rb_mbps(bits_per_rb_ms, resource_blocks: int = 100) -> np.ndarray:
    """Mbit/s of ``resource_blocks`` RBs each carrying ``bits_per_rb_ms`` bits per 1 ms."""
    if resource_blocks < 1:
        raise ConfigError(f"must be >= 1; got {resource_blocks}", field="resource_blocks")
    return np.asarray(bits_per_rb_ms, dtype=np.float64) * resource_blocks / 1000.0


def throughput_T_mbps(cqi, resource_blocks: int = 100, overhead_fraction: float = 0.0) -> np.ndarray:
    """T(a,z) in Mbit/s: :func:`rb_bits_per_ms` × resource blocks / 1000.

    Paper: 100 RBs (a 20 MHz LTE carrier), so CQI 15 gives 5.5547·168·100/1000 ≈ 93.3 Mbit/s.
    """
    return throughput_from_bits_per_rb_mbps(
        rb_bits_per_ms(cqi, overhead_fraction=overhead_fraction), resource_blocks
    )


@dataclass(frozen=True)
class SnrTable:
    """A measured SNR → bits-per-RB step function (e.g. the experiments the paper cites).

    Row i applies from ``snr_db[i]`` (inclusive) up to ``snr_db[i+1]``; below the first
    row a resource block carries nothing.  ``bits_per_rb`` is per RB per 1 ms subframe.
    """

    snr_db: np.ndarray
    bits_per_rb: np.ndarray
    name: str

    def bits_per_rb_at(self, snr_db) -> np.ndarray:
        """Bits per RB per ms at each SNR (0 below the table's first SNR)."""
        s = np.asarray(snr_db, dtype=np.float64)
        i = np.searchsorted(self.snr_db, s, side="right") - 1
        out = np.where(i >= 0, self.bits_per_rb[np.clip(i, 0, None)], 0.0)
        return np.asarray(out, dtype=np.float64)


def load_snr_table(csv: str | PathLike[str]) -> SnrTable:
    """Read a measured SNR → bits-per-RB table (CSV columns ``snr_db``, ``bits_per_rb``).

    Validated: both columns present and finite, ``snr_db`` strictly increasing,
    ``bits_per_rb`` non-negative and non-decreasing (more SNR never carries less).
    Raises :class:`~pipeline.errors.InputError` naming the file and column.
    """
    path = Path(csv)
    try:
        df = pd.read_csv(path)
    except FileNotFoundError:
        raise InputError("SNR table file not found", path=path) from None
    except Exception as exc:  # parse errors of every kind
        raise InputError(f"not a readable CSV: {exc}", path=path) from None
    missing = [c for c in ("snr_db", "bits_per_rb") if c not in df.columns]
    if missing:
        raise InputError(
            f"missing columns {missing}; columns present: {list(df.columns)}",
            path=path, field=missing[0],
        )
    if len(df) == 0:
        raise InputError("table has no rows", path=path, field="snr_db")
    arrays = {}
    for col in ("snr_db", "bits_per_rb"):
        values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
        if not np.all(np.isfinite(values)):
            raise InputError("expected finite numbers in every row", path=path, field=col)
        arrays[col] = values
    if np.any(np.diff(arrays["snr_db"]) <= 0):
        raise InputError("expected strictly increasing SNR values", path=path, field="snr_db")
    if np.any(arrays["bits_per_rb"] < 0) or np.any(np.diff(arrays["bits_per_rb"]) < 0):
        raise InputError(
            "expected non-negative, non-decreasing bits per RB (a step function of SNR)",
            path=path, field="bits_per_rb",
        )
    return SnrTable(arrays["snr_db"], arrays["bits_per_rb"], name=f"table:{path.name}")


def equivalent_cqi(bits_per_rb_ms, *, overhead_fraction: float = 0.0) -> np.ndarray:
    """The highest CQI whose :func:`rb_bits_per_ms` does not exceed the given bits (int8).

    Used to fill the contract's ``cqi`` column when a measured table replaces the CQI
    mapping; a pair with bits > 0 gets at least CQI 1.
    """
    bits = np.asarray(bits_per_rb_ms, dtype=np.float64)
    levels = rb_bits_per_ms(np.arange(1, 16), overhead_fraction=overhead_fraction)
    c = np.searchsorted(levels, bits, side="right")
    return np.where(bits > 0, np.maximum(c, 1), 0).astype(np.int8)
