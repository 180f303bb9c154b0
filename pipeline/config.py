"""Scenario settings: one TOML file holding every parameter, parsed into typed settings.

A scenario file (``scenarios/default.toml``, ``scenarios/san-francisco.toml``) has a few
top-level keys (``name``, ``crs``, ``data_dir``, ``output_root``) and one table per stage.
Without ``crs`` a build works in the WGS 84 UTM zone of its region's centre (recorded in
the manifest as ``crs`` and ``crs_source``); a given ``crs`` must be projected and in
metres (EPSG:2227, in US survey feet, is refused).
Every value has the paper's default (Malandrino et al., "Reference scenario" and
"Numerical results"): 500 areas, 100 zones, 7 recharge sites, zone links under 1000 m,
20 UAVs, battery 20 steps, 150 steps of 10 minutes, H = 30, UAV altitude 50 m, user
height 1.5 m, 1.8 GHz, 30 dBm, noise -121.45 dBm.  The radio model is a preset
(``radio.model``, default ``m2135-umi-los``; the paper's own reading is ``paper-literal``)
whose constants any ``[radio]`` key overrides.

An unknown key, a wrong type or an out-of-range value raises :class:`ConfigError` naming
the file and the key (``radio.frequency_ghz``), in one line.

Paths: ``data_dir`` and ``output_root`` are relative to the scenario file's folder (or
absolute); input file names inside the stage tables are relative to ``data_dir`` and must
stay inside it (no ``..`` escaping it).
"""

from __future__ import annotations

import difflib
import hashlib
import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pipeline.coverage.radio import parameters as radio_presets
from pipeline.errors import ConfigError, InputError

PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Share = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class _KeyedValueError(ValueError):
    """A check across a section's keys that names the one key at fault (``section.key``)."""

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        super().__init__(message)


class SyntheticSettings(_Section):
    """The embedded synthetic city (``uavcover generate``); used when ``enabled``."""

    enabled: bool = False
    seed: Annotated[int, Field(ge=0)] = 0
    scale: Annotated[float, Field(gt=0, le=4, allow_inf_nan=False)] = 1.0


class RegionSettings(_Section):
    """The study region: a bbox (in ``bbox_crs``) or a polygon layer (relative to data_dir)."""

    bbox: tuple[Finite, Finite, Finite, Finite] | None = None
    bbox_crs: str = "EPSG:4326"
    polygon: str | None = None

    @model_validator(mode="after")
    def _one_of(self) -> RegionSettings:
        # neither: the data's own extent (the synthetic city's bbox from city.json)
        if self.bbox is not None and self.polygon is not None:
            raise ValueError("give only one of 'bbox' or 'polygon'")
        if self.bbox is not None and not (self.bbox[0] < self.bbox[2] and self.bbox[1] < self.bbox[3]):
            raise ValueError("bbox must be [minx, miny, maxx, maxy] with min < max")
        return self


class HazardSettings(_Section):
    """Stage 1: a flood layer (Hazus/FIT export), or FIT level 1 from a DEM."""

    method: Literal["dem", "layer"] = "dem"
    dem: str | None = None
    #: the SRTM tile a ``.hgt`` not named after it covers ("N37W123": its south-west corner)
    dem_tile: Annotated[str, Field(pattern=r"^[NSns]\d{2}[EWew]\d{3}$")] | None = None
    #: working-grid cell size of the DEM (m); None: the DEM's own, at most 30 m
    resolution_m: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)] | None = None
    flood_elevation_m: Finite | None = 3.0
    water_surface: str | None = None
    sea_level_m: Finite = 0.0
    source_polygon: str | None = None
    flood_layer: str | None = None
    flood_layer_name: str | None = None
    depth_column: str | None = None

    @model_validator(mode="after")
    def _inputs(self) -> HazardSettings:
        if self.method == "dem":
            if self.dem is None:
                raise ValueError("method 'dem' needs 'dem' (a ground-elevation raster)")
            if self.flood_elevation_m is None and self.water_surface is None:
                raise ValueError("method 'dem' needs 'flood_elevation_m' or 'water_surface'")
        if self.method == "layer" and self.flood_layer is None:
            raise ValueError("method 'layer' needs 'flood_layer'")
        return self


class PeopleSettings(_Section):
    """Stage 2: census tracts and their population."""

    tracts: str
    layer: str | None = None
    geoid_column: str = "GEOID"
    population: str | None = None
    population_column: str = "P001001"
    population_geoid_column: str = "GEOID"
    geoid_prefix: str = ""
    geoid_width: Annotated[int, Field(ge=1, le=32)] | None = None
    #: the build stops when more than this share of the tracts, or of the people, is left unjoined
    max_unjoined_share: Share = 0.05
    #: ... when tracts overlap by more than this share of their area (people counted twice)
    max_overlap_share: Share = 0.01
    #: ... when fewer people than this evacuate (a flood that reaches no one plans nothing)
    min_evacuees: NonNegFloat = 100.0


class RoadsSettings(_Section):
    """Stage 3: the drivable network and the safe destinations."""

    path: str
    layer: str | None = None
    encoding: str | None = None
    snap_tolerance_m: Annotated[float, Field(gt=0, le=50, allow_inf_nan=False)] = 1.0
    safe_margin_m: NonNegFloat = 2.0
    min_distance_from_flood_m: NonNegFloat = 200.0
    destinations: str | None = None


class TrafficSettings(_Section):
    """Stage 4: the evacuation (queue model or UXsim) or traffic brought in."""

    engine: Literal["queue", "uxsim", "matsim", "counts"] = "queue"
    persons_per_vehicle: Annotated[float, Field(ge=1, le=10, allow_inf_nan=False)] = 1.67
    departure: Literal["alarm", "rayleigh", "logistic"] = "alarm"
    mean_response_min: PositiveFloat = 60.0
    dt_s: Annotated[float, Field(gt=0, le=60, allow_inf_nan=False)] = 1.0
    effective_vehicle_length_m: PositiveFloat = 7.5
    flow_capacity_factor: PositiveFloat = 1.0
    storage_capacity_factor: PositiveFloat = 1.0
    uxsim_deltan: Annotated[int, Field(ge=1, le=50)] = 5
    matsim_network: str | None = None
    matsim_events: str | None = None
    counts: str | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    #: the build stops with fewer vehicles than this ...
    min_vehicles: Annotated[int, Field(ge=0)] = 10
    #: ... or when more than this share of the evacuees cannot be put on a flooded road
    max_unplaced_share: Share = 0.5

    @model_validator(mode="after")
    def _inputs(self) -> TrafficSettings:
        if self.engine == "matsim" and (self.matsim_network is None or self.matsim_events is None):
            raise ValueError("engine 'matsim' needs 'matsim_network' and 'matsim_events'")
        if self.engine == "counts" and self.counts is None:
            raise ValueError("engine 'counts' needs 'counts' (a link-count table)")
        return self


class TimeSettings(_Section):
    """Steps k = 0..K-1 of ``step_minutes`` each (paper: K = 150, 10 minutes).

    ``horizon = "fixed"`` (default): K = ``steps``.  ``horizon = "clearance"``: the traffic
    is simulated over ``steps`` steps and the horizon ends H (``fleet.window_steps``) steps
    after the last step with a vehicle in an area, K = min(``steps``, k_last + 1 + H), so
    that no build plans over hours of empty roads.  The manifest's ``parameters.steps`` is
    the K the build resolved.
    """

    steps: Annotated[int, Field(ge=1, le=10_000)] = 150
    step_minutes: Annotated[float, Field(gt=0, le=1440, allow_inf_nan=False)] = 10.0
    horizon: Literal["fixed", "clearance"] = "fixed"


class AreasSettings(_Section):
    """k-means areas (paper: 500)."""

    n_areas: Annotated[int, Field(ge=1, le=100_000)] = 500
    seed: Annotated[int, Field(ge=0)] = 0


class ZonesSettings(_Section):
    """Zones where UAVs hover (paper: 100), recharge sites (7), links (< 1 km)."""

    n_zones: Annotated[int, Field(ge=1, le=10_000)] = 100
    n_recharge: Annotated[int, Field(ge=1, le=1000)] = 7
    zone_link_max_m: PositiveFloat = 1000.0
    altitude_m: Annotated[float, Field(gt=0, le=5000, allow_inf_nan=False)] = 50.0  # m above ground
    rule: Literal["kmeans", "grid"] = "kmeans"
    recharge_sites: str | None = None
    seed: Annotated[int, Field(ge=0)] = 0
    #: the build stops when fewer than this share of the zones is usable (2 e(z) + 1 <= B)
    min_usable_share: Share = 0.5

    @model_validator(mode="after")
    def _sites(self) -> ZonesSettings:
        if self.n_recharge > self.n_zones:
            raise ValueError(f"n_recharge ({self.n_recharge}) exceeds n_zones ({self.n_zones})")
        return self


class RadioSettings(_Section):
    """T(a,z): a radio model (``model``, a preset) and any of its constants set explicitly.

    The preset named by ``model`` (:data:`pipeline.coverage.radio.parameters.PRESETS`:
    ``paper-literal``, ``m2135-umi-los``, the default, or ``a2g-urban``) fills every key
    the scenario does not give; a key given explicitly overrides the preset.  The filling
    happens before validation, so the settings (and the cache keys made from them) hold
    the values the build uses.  :meth:`parameters` is the frozen object the radio
    functions take.  A key that does not apply to the model (``breakpoint`` with
    ``a2g-urban``, ``a2g_a`` with an M.2135 model) is refused, naming the key.
    """

    model: Literal["paper-literal", "m2135-umi-los", "a2g-urban"]
    ue_height_m: Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)]
    frequency_ghz: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)]
    # physical bounds: 1 µW .. 1 kW transmitters, thermal noise far below 0 dBm (1 mW)
    tx_power_dbm: Annotated[float, Field(ge=-30, le=60, allow_inf_nan=False)]
    tx_power_per_rb: bool
    noise_dbm: Annotated[float, Field(ge=-250, le=0, allow_inf_nan=False)]
    noise_figure_db: Annotated[float, Field(ge=0, le=60, allow_inf_nan=False)]
    resource_blocks: Annotated[int, Field(ge=1, le=1000)]
    effective_heights: bool
    breakpoint: bool
    max_range_m: PositiveFloat | None
    ber: Annotated[float, Field(gt=0, lt=0.2, allow_inf_nan=False)]
    overhead_fraction: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)]
    a2g_a: PositiveFloat | None
    a2g_b: PositiveFloat | None
    a2g_eta_los_db: Annotated[float, Field(ge=0, le=200, allow_inf_nan=False)] | None
    a2g_eta_nlos_db: Annotated[float, Field(ge=0, le=200, allow_inf_nan=False)] | None
    snr_table: str | None = None

    @model_validator(mode="before")
    @classmethod
    def _preset(cls, data: Any) -> Any:
        """Fill the keys not given from the preset named by ``model`` (default m2135-umi-los)."""
        if not isinstance(data, dict):
            return data
        model = data.get("model", radio_presets.DEFAULT_MODEL)
        base = radio_presets.PRESETS.get(model) if isinstance(model, str) else None
        if base is None:
            return data  # the Literal check names radio.model
        return {**base.as_dict(), **data}

    @model_validator(mode="after")
    def _applies_to_model(self) -> RadioSettings:
        try:
            self.parameters()
        except ConfigError as exc:
            raise _KeyedValueError(exc.field or "model", exc.message) from None
        return self

    def parameters(self) -> radio_presets.RadioParameters:
        """The frozen :class:`~pipeline.coverage.radio.parameters.RadioParameters` of these settings."""
        return radio_presets.RadioParameters(**self.model_dump(exclude={"snr_table"}))


class FleetSettings(_Section):
    """D UAVs, battery B steps, window H steps (paper: 20, 20, 30)."""

    drones: Annotated[int, Field(ge=1, le=10_000)] = 20
    battery_steps: Annotated[int, Field(ge=2, le=10_000)] = 20
    window_steps: Annotated[int, Field(ge=1, le=10_000)] = 30


#: contract 2's strategy names (pipeline.planning.run.STRATEGIES; tests keep them equal)
StrategyName = Literal["exact", "relaxed", "baseline", "optimized", "stay"]
#: contract 2's objectives (``parameters.objective``; pipeline.planning.objectives.OBJECTIVES)
ObjectiveName = Literal["leximin", "paper", "alpha-fair"]


#: the largest ``planning.workers`` a setting may ask for (threads of one process)
WORKERS_CAP = 64


def valid_workers(value: Any) -> bool:
    """Whether ``value`` is a ``workers`` setting (``planning.workers``, ``uavcover plan
    --workers``): ``"auto"`` or an int from 1 to :data:`WORKERS_CAP`."""
    return value == "auto" or (isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= WORKERS_CAP)


class PlanningSettings(_Section):
    """Stage 7: which strategies run, for which objective, and their limits.

    ``objective``: ``leximin`` (default: the sorted μ̄ vector, lexicographically),
    ``paper`` (eq. 10 alone) or ``alpha-fair`` (Σ μ̄^(1−α)/(1−α), Σ log μ̄ at
    ``alpha`` = 1); ``time_limit_s`` is per strategy, allocation included.  ``workers``:
    the LPs the ``optimized`` planner solves side by side (threads; ``"auto"``: the
    environment's ``UAVCOVER_PLAN_WORKERS`` when set, else 2 on a machine with 2 cores or
    more, :func:`pipeline.planning.workers.resolve_workers`); 1 for a build that
    shares its cores, e.g. several builds at once."""

    strategies: list[StrategyName] = ["optimized", "relaxed", "baseline", "stay"]
    objective: ObjectiveName = "leximin"
    alpha: NonNegFloat = 1.0
    time_limit_s: PositiveFloat = 600.0
    workers: int | Literal["auto"] = "auto"
    enabled: bool = True

    @field_validator("workers", mode="before")
    @classmethod
    def _workers(cls, value: Any) -> int | str:
        if valid_workers(value):
            return value
        raise ValueError(f"expected \"auto\" or an integer from 1 to {WORKERS_CAP}")


class PublishSettings(_Section):
    """Stage 8: what happens to the previous build, how long to wait for the lock."""

    keep_history: bool = True
    lock_timeout_s: NonNegFloat = 0.0


class Scenario(_Section):
    """A whole scenario: every parameter of a build."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")]
    description: str = ""
    #: a projected CRS in metres; None: the UTM zone of the region (:func:`load_scenario`)
    crs: str | None = None
    data_dir: str = "."
    output_root: str = "../out"
    synthetic: SyntheticSettings = SyntheticSettings()
    region: RegionSettings = RegionSettings()
    hazard: HazardSettings
    people: PeopleSettings
    roads: RoadsSettings
    traffic: TrafficSettings = TrafficSettings()
    time: TimeSettings = TimeSettings()
    areas: AreasSettings = AreasSettings()
    zones: ZonesSettings = ZonesSettings()
    radio: RadioSettings = Field(default_factory=lambda: RadioSettings.model_validate({}))
    fleet: FleetSettings = FleetSettings()
    planning: PlanningSettings = PlanningSettings()
    publish: PublishSettings = PublishSettings()

    @field_validator("crs")
    @classmethod
    def _metric_crs(cls, value: str | None) -> str | None:
        if value is None:
            return None
        from pyproj import CRS
        from pyproj.exceptions import CRSError

        try:
            crs = CRS.from_user_input(value)
        except CRSError:
            raise ValueError(f"not a coordinate reference system pyproj knows ({value!r})") from None
        if not crs.is_projected:
            raise ValueError(f"{value} is geographic (degrees); expected a projected CRS in metres such as "
                             "EPSG:32610, or leave crs out to use the region's UTM zone")
        feet = sorted({a.unit_name for a in crs.axis_info if abs(a.unit_conversion_factor - 1.0) > 1e-12})
        if feet:
            raise ValueError(f"{value} is in {', '.join(feet)}, not metres; every _m column would be in those "
                             "units: use a metre-based CRS (e.g. its UTM zone), or leave crs out")
        return value

    @model_validator(mode="after")
    def _fleet_time(self) -> Scenario:
        if self.region.bbox is None and self.region.polygon is None and not self.synthetic.enabled:
            raise ValueError("[region] needs 'bbox' or 'polygon' (only a synthetic city has a default)")
        if self.fleet.window_steps > self.time.steps:
            raise ValueError(
                f"fleet.window_steps (H = {self.fleet.window_steps}) exceeds "
                f"time.steps (K = {self.time.steps})"
            )
        return self

    # ------------------------------------------------------------------ manifest helpers
    def manifest_parameters(self, steps: int | None = None) -> dict[str, Any]:
        """The flat parameter names the contract requires under ``parameters``.

        ``steps`` is the horizon K the build resolved (``time.horizon = "clearance"`` cuts
        it); default ``time.steps``.
        """
        radio = self.radio.parameters()
        return {
            "steps": self.time.steps if steps is None else int(steps),
            "step_minutes": self.time.step_minutes,
            "drones": self.fleet.drones,
            "battery_steps": self.fleet.battery_steps,
            "window_steps": self.fleet.window_steps,
            "zone_link_max_m": self.zones.zone_link_max_m,
            "uav_altitude_m": self.zones.altitude_m,
            "ue_height_m": self.radio.ue_height_m,
            "frequency_ghz": self.radio.frequency_ghz,
            "radio_model": radio.model,
            "tx_power_dbm": radio.tx_power_dbm,
            "tx_power_per_rb_dbm": radio.tx_power_per_rb_dbm,
            "noise_dbm": radio.noise_dbm,
            "noise_figure_db": radio.noise_figure_db,
            "resource_blocks": radio.resource_blocks,
            "n_areas": self.areas.n_areas,
            "n_zones": self.zones.n_zones,
            "n_recharge": self.zones.n_recharge,
            "objective": self.planning.objective,
            "alpha": float(self.planning.alpha),
        }

    def section_digest(self, *sections: str) -> str:
        """sha256 of the named sections' settings (cache keys for the stages)."""
        dump = {s: getattr(self, s).model_dump(mode="json") for s in sections}
        if "crs" in sections or not sections:
            dump["crs"] = self.crs
        return hashlib.sha256(json.dumps(dump, sort_keys=True).encode()).hexdigest()


class ScenarioFile(BaseModel):
    """A parsed scenario with the folder its relative paths resolve against."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)

    scenario: Scenario
    path: Path
    data_dir: Path
    output_root: Path
    #: where ``scenario.crs`` comes from: ``"scenario"`` or how it was derived (the manifest's ``crs_source``)
    crs_source: str = "scenario"

    @property
    def crs(self) -> str:
        """The scenario's projected CRS (always set once loaded: given, or derived)."""
        if self.scenario.crs is None:
            raise ConfigError("crs is not set (load the scenario with load_scenario)", path=self.path, field="crs")
        return self.scenario.crs

    def input_path(self, name: str | None, key: str) -> Path | None:
        """Resolve an input file name against ``data_dir``; refuse names escaping it."""
        if name is None:
            return None
        p = Path(name)
        resolved = (p if p.is_absolute() else self.data_dir / p).resolve()
        if not p.is_absolute():
            try:
                resolved.relative_to(self.data_dir.resolve())
            except ValueError:
                raise ConfigError(
                    f"input path {name!r} leaves the data folder {self.data_dir} "
                    "(give an absolute path or change data_dir)",
                    path=self.path,
                    field=key,
                ) from None
        return resolved


def _loc(err: Mapping[str, Any]) -> str:
    return ".".join(str(p) for p in err.get("loc", ()) if not isinstance(p, int)) or "<top>"


def _section_model(loc: tuple[Any, ...]) -> type[BaseModel] | None:
    """The settings model that holds the key at ``loc`` (``("fleet", "dronez")`` -> FleetSettings)."""
    model: type[BaseModel] = Scenario
    for part in loc[:-1]:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(str(part))
        ann = field.annotation if field is not None else None
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        model = ann
    return model


def did_you_mean(key: str, choices: list[str]) -> str:
    """``"; did you mean 'drones'?"`` for the closest of ``choices``, or the list of them."""
    close = difflib.get_close_matches(key, choices, n=1, cutoff=0.6)
    if close:
        return f"; did you mean {close[0]!r}?"
    return f"; keys here: {', '.join(choices)}"


def _unknown_key(err: Any) -> str:
    loc = tuple(err.get("loc", ()))
    model = _section_model(loc)
    if model is None or not loc:
        return "unknown key"
    return "unknown key" + did_you_mean(str(loc[-1]), list(model.model_fields))


def _describe(exc: ValidationError) -> tuple[str, str]:
    err = exc.errors()[0]
    key = _loc(err)
    kind = err.get("type", "")
    cause = (err.get("ctx") or {}).get("error")
    if isinstance(cause, _KeyedValueError):
        key = f"{key}.{cause.key}" if key != "<top>" else cause.key
        msg = str(cause)
    elif kind == "extra_forbidden":
        msg = _unknown_key(err)
    elif kind == "missing":
        msg = "required key missing"
    else:
        msg = err.get("msg", "invalid value")
        if "input" in err and not isinstance(err["input"], dict):
            msg += f" (got {err['input']!r})"
    more = len(exc.errors()) - 1
    if more:
        msg += f" [and {more} more problem(s)]"
    return key, msg


def load_scenario(
    path: str | Path,
    *,
    data_dir: str | Path | None = None,
    output_root: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
) -> ScenarioFile:
    """Read and validate a scenario TOML file.

    ``data_dir``/``output_root`` override the file's (relative to the current directory,
    as command-line options are). ``overrides`` is a nested dict merged over the file's
    content before validation (e.g. ``{"fleet": {"drones": 10}}``).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError("scenario file not found", path=path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"not UTF-8 text ({exc.reason})", path=path) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", path=path) from None
    except RecursionError:
        raise ConfigError("arrays or tables nested too deeply to read; a scenario file nests two levels "
                          "([section] and its keys)", path=path) from None
    if overrides:
        raw = _merge(raw, overrides)
    try:
        scenario = Scenario.model_validate(raw)
    except ValidationError as exc:
        key, msg = _describe(exc)
        if overrides and _given(overrides, key):
            key = f"--set {key}"
        raise ConfigError(msg, path=path, field=key) from None
    except RecursionError:
        raise ConfigError("values nested too deeply to check", path=path) from None
    base = path.resolve().parent
    dd = Path(data_dir).resolve() if data_dir is not None else (base / scenario.data_dir).resolve()
    out = (
        Path(output_root).resolve()
        if output_root is not None
        else (base / scenario.output_root).resolve()
    )
    sf = ScenarioFile(scenario=scenario, path=path.resolve(), data_dir=dd, output_root=out)
    return _with_crs(sf) if scenario.crs is None else sf


def _with_crs(sf: ScenarioFile) -> ScenarioFile:
    """``sf`` with ``crs`` set to the WGS 84 UTM zone of its region's centre.

    The region is the bbox (in ``bbox_crs``), the polygon file, or a synthetic city's
    extent (the CRS it is generated in, :data:`pipeline.ingest.synthetic.CRS_EPSG`).
    """
    from pipeline.ingest import region as rg

    s, r = sf.scenario, sf.scenario.region
    if r.bbox is not None:
        lon, lat = rg.bbox_centre_lonlat(r.bbox, r.bbox_crs)
        where = "region.bbox"
    elif r.polygon is not None:
        poly = sf.input_path(r.polygon, "region.polygon")
        assert poly is not None
        lon, lat = rg.polygon_centre_lonlat(poly)
        where = "region.polygon"
    else:  # a synthetic city: its own extent, in the CRS it is written in
        from pipeline.ingest.synthetic import CRS_EPSG, EXTENT_X_M, EXTENT_Y_M, ORIGIN_X_M, ORIGIN_Y_M

        k = s.synthetic.scale
        box = (ORIGIN_X_M, ORIGIN_Y_M, ORIGIN_X_M + EXTENT_X_M * k, ORIGIN_Y_M + EXTENT_Y_M * k)
        lon, lat = rg.bbox_centre_lonlat(box, f"EPSG:{CRS_EPSG}")
        where = "the synthetic city's extent"
    try:
        crs = rg.utm_crs(lon, lat)
    except InputError as exc:
        exc.path = exc.path or str(sf.path)
        raise
    source = f"UTM zone of {where} (centre {lon:.4f}, {lat:.4f}): {crs}"
    return sf.model_copy(update={"scenario": s.model_copy(update={"crs": crs}), "crs_source": source})


def _given(overrides: dict[str, Any], key: str) -> bool:
    """True if the dotted ``key`` was set by an override (``--set``)."""
    node: Any = overrides
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out
