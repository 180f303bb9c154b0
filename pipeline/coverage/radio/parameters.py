"""The radio parameters: one frozen object, and the presets that fill it.

Every function of :mod:`pipeline.coverage.radio` that computes T(a,z) takes a
:class:`RadioParameters`; the scenario's ``[radio]`` section builds it
(``pipeline.config.RadioSettings.parameters``), the planners' random instances are given a
function of distance made from it.  The defaults of the dataclass are those of the default
preset, ``m2135-umi-los``; :data:`PRESETS` holds the three models by name:

- ``paper-literal``: the paper's reading (Malandrino et al., "Network capacity and
  topology"): eq. (11) with the actual heights at every distance, 30 dBm on every resource
  block against the noise of one block, no noise figure, no range limit [1]_.
- ``m2135-umi-los`` (default): ITU-R M.2135-1 UMi LOS as the recommendation specifies it
  [1]_: effective heights h' = h - 1 m, the breakpoint d'_BP, the near-range formula below
  it, valid to 5 km; the 30 dBm shared by the carrier's resource blocks (the total power of
  a small cell [2]_); a UE noise figure of 9 dB [2]_ [3]_.
- ``a2g-urban``: the air-to-ground model of Al-Hourani et al. [4]_ with its urban
  parameters; same power and noise terms as ``m2135-umi-los``.

References
----------
.. [1] Report ITU-R M.2135-1 (12/2009), "Guidelines for evaluation of radio interface
   technologies for IMT-Advanced", Annex 1, Table A1-2 (UMi, LOS) and its note 1.
.. [2] 3GPP TR 36.814 V9.0.0 (2010-03), "Further advancements for E-UTRA physical layer
   aspects", Annex A.2.1.1 (system simulation assumptions: UE noise figure 9 dB) and
   Table A.2.1.1.2-3 (pico/hotzone nodes: 24 or 30 dBm total transmit power).
.. [3] 3GPP TR 36.777 V15.0.0 (2017-12), "Enhanced LTE support for aerial vehicles",
   Table A.1-1 (evaluation assumptions: UE noise figure 9 dB, BS 5 dB).
.. [4] A. Al-Hourani, S. Kandeepan, S. Lardner, "Optimal LAP altitude for maximum
   coverage", IEEE Wireless Communications Letters 3(6):569-572, 2014: the LOS
   probability S-curve and the mean path loss over free space; urban (a, b) =
   (9.61, 0.16) and (eta_LOS, eta_NLOS) = (1, 20) dB.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from pipeline.errors import ConfigError

#: The radio models, by the name the scenario's ``radio.model`` and the manifest's
#: ``parameters.radio_model`` use.
MODELS = ("paper-literal", "m2135-umi-los", "a2g-urban")

#: The models whose path loss is ITU-R M.2135 UMi LOS (eq. 11 and its options).
M2135_MODELS = ("paper-literal", "m2135-umi-los")

#: The model a scenario gets when it names none.
DEFAULT_MODEL = "m2135-umi-los"

#: ITU-R M.2135-1 specifies UMi LOS path loss up to 5 km (Table A1-2).
M2135_MAX_RANGE_M = 5000.0

#: The keys that only the air-to-ground model uses.
A2G_KEYS = ("a2g_a", "a2g_b", "a2g_eta_los_db", "a2g_eta_nlos_db")

#: The switches that only the M.2135 models use.
M2135_SWITCHES = ("effective_heights", "breakpoint")


@dataclass(frozen=True)
class RadioParameters:
    """Every constant of the radio chain (defaults: the ``m2135-umi-los`` preset).

    Attributes
    ----------
    model:
        one of :data:`MODELS`; decides the path-loss formula.
    ue_height_m, frequency_ghz:
        user height above its ground (paper: 1.5 m) and carrier frequency (1.8 GHz).
    tx_power_dbm:
        the UAV's transmit power (paper: 30 dBm).
    tx_power_per_rb:
        True: ``tx_power_dbm`` is on every resource block (the paper's reading); False:
        it is the carrier's total, shared by its ``resource_blocks`` (-10 log10 N dB each).
    noise_dbm:
        thermal noise of one resource block (-174 dBm/Hz + 10 log10 180 kHz = -121.45 dBm).
    noise_figure_db:
        the UE receiver's noise figure (3GPP evaluation value: 9 dB).
    resource_blocks:
        resource blocks of the carrier (100: 20 MHz).
    effective_heights, breakpoint, max_range_m:
        M.2135's effective heights h - 1 m and breakpoint distance (M.2135 models only),
        and the distance beyond which a pair gets no service (None: no limit).
    ber, overhead_fraction:
        target BER of the CQI mapping and control/reference-signal share of the REs.
    a2g_a, a2g_b, a2g_eta_los_db, a2g_eta_nlos_db:
        Al-Hourani's S-curve parameters and mean excess losses (``a2g-urban`` only; None
        otherwise).
    """

    model: str = DEFAULT_MODEL
    ue_height_m: float = 1.5
    frequency_ghz: float = 1.8
    tx_power_dbm: float = 30.0
    tx_power_per_rb: bool = False
    noise_dbm: float = -121.45
    noise_figure_db: float = 9.0
    resource_blocks: int = 100
    effective_heights: bool = True
    breakpoint: bool = True
    max_range_m: float | None = M2135_MAX_RANGE_M
    ber: float = 5e-5
    overhead_fraction: float = 0.0
    a2g_a: float | None = None
    a2g_b: float | None = None
    a2g_eta_los_db: float | None = None
    a2g_eta_nlos_db: float | None = None

    def __post_init__(self) -> None:
        _check_ranges(self)
        _check_model_keys(self)

    # ------------------------------------------------------------------ derived terms
    @property
    def per_rb_power_db(self) -> float:
        """0 dB (power per RB) or -10 log10 N (the carrier's power shared by N RBs)."""
        return 0.0 if self.tx_power_per_rb else shared_power_offset_db(self.resource_blocks)

    @property
    def tx_power_per_rb_dbm(self) -> float:
        """The transmit power on one resource block, dBm (the SNR's power term)."""
        return self.tx_power_dbm + self.per_rb_power_db

    def replace(self, **changes: Any) -> RadioParameters:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        """The fields as plain JSON values."""
        return dataclasses.asdict(self)


def shared_power_offset_db(resource_blocks: int) -> float:
    """-10 log10(N) dB: the per-RB share of a transmit power spread over N resource blocks."""
    if resource_blocks < 1:
        raise ConfigError(f"must be >= 1; got {resource_blocks}", field="resource_blocks")
    return -10.0 * math.log10(resource_blocks)


def _check_ranges(p: RadioParameters) -> None:
    """Physical ranges of the numbers (the scenario file has tighter bounds)."""
    finite = {
        "ue_height_m": p.ue_height_m, "frequency_ghz": p.frequency_ghz,
        "tx_power_dbm": p.tx_power_dbm, "noise_dbm": p.noise_dbm,
        "noise_figure_db": p.noise_figure_db, "ber": p.ber, "overhead_fraction": p.overhead_fraction,
    }
    for key, value in finite.items():
        if not math.isfinite(value):
            raise ConfigError(f"must be a finite number; got {value}", field=key)
    positive = {"ue_height_m": p.ue_height_m, "frequency_ghz": p.frequency_ghz}
    for key, value in positive.items():
        if value <= 0:
            raise ConfigError(f"must be > 0; got {value}", field=key)
    if p.noise_figure_db < 0:
        raise ConfigError(f"must be >= 0 dB; got {p.noise_figure_db}", field="noise_figure_db")
    if int(p.resource_blocks) != p.resource_blocks or p.resource_blocks < 1:
        raise ConfigError(f"must be an integer >= 1; got {p.resource_blocks}", field="resource_blocks")
    if not 0.0 < p.ber < 0.2:
        raise ConfigError(f"must be in (0, 0.2); got {p.ber}", field="ber")
    if not 0.0 <= p.overhead_fraction < 1.0:
        raise ConfigError(f"must be in [0, 1); got {p.overhead_fraction}", field="overhead_fraction")
    if p.max_range_m is not None and not (math.isfinite(p.max_range_m) and p.max_range_m > 0):
        raise ConfigError(f"must be > 0 m and finite (or absent); got {p.max_range_m}", field="max_range_m")


def _check_model_keys(p: RadioParameters) -> None:
    """Each key belongs to the models that use it: one line naming the key otherwise."""
    if p.model not in MODELS:
        raise ConfigError(f"unknown radio model {p.model!r}; expected one of {list(MODELS)}", field="model")
    if p.model in M2135_MODELS:
        given = [k for k in A2G_KEYS if getattr(p, k) is not None]
        if given:
            raise ConfigError(
                f"applies only to model 'a2g-urban' (this scenario's model is {p.model!r})", field=given[0]
            )
        if p.effective_heights and p.ue_height_m <= 1.0:
            raise ConfigError(
                f"must be > 1 m with M.2135's effective heights (h' = h - 1 m); got {p.ue_height_m}",
                field="ue_height_m",
            )
        return
    on = [k for k in M2135_SWITCHES if getattr(p, k)]
    if on:
        raise ConfigError(f"applies only to the M.2135 models {list(M2135_MODELS)}; "
                          f"model {p.model!r} has no such option", field=on[0])
    missing = [k for k in A2G_KEYS if getattr(p, k) is None]
    if missing:
        raise ConfigError(f"model {p.model!r} needs it", field=missing[0])
    if not all(math.isfinite(getattr(p, k)) for k in A2G_KEYS):
        raise ConfigError("must be finite", field=next(k for k in A2G_KEYS if not math.isfinite(getattr(p, k))))
    if p.a2g_a <= 0 or p.a2g_b <= 0:  # type: ignore[operator]
        raise ConfigError("the S-curve parameters a and b must be > 0",
                          field="a2g_a" if p.a2g_a <= 0 else "a2g_b")  # type: ignore[operator]


#: The three models, each a complete set of parameters.
PRESETS: dict[str, RadioParameters] = {
    "paper-literal": RadioParameters(
        model="paper-literal", tx_power_per_rb=True, noise_figure_db=0.0,
        effective_heights=False, breakpoint=False, max_range_m=None,
    ),
    "m2135-umi-los": RadioParameters(),
    "a2g-urban": RadioParameters(
        model="a2g-urban", effective_heights=False, breakpoint=False, max_range_m=None,
        a2g_a=9.61, a2g_b=0.16, a2g_eta_los_db=1.0, a2g_eta_nlos_db=20.0,
    ),
}


def preset(model: str = DEFAULT_MODEL, **overrides: Any) -> RadioParameters:
    """The named preset, with ``overrides`` (keys of :class:`RadioParameters`) on top.

    Raises :class:`~pipeline.errors.ConfigError` naming ``model`` if it is unknown, or the
    key of an override that does not exist or does not apply to the model.
    """
    if model not in PRESETS:
        raise ConfigError(f"unknown radio model {model!r}; expected one of {list(MODELS)}", field="model")
    fields = {f.name for f in dataclasses.fields(RadioParameters)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ConfigError(f"not a radio parameter; expected one of {sorted(fields)}", field=unknown[0])
    return PRESETS[model].replace(**overrides) if overrides else PRESETS[model]
