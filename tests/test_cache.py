"""The stage cache is data, verified on load; its keys cover every file a reader opens.

Builds of the tiny synthetic city through :class:`flows.cache.CachingRunner` (no Prefect:
the cache is the same one the Prefect tasks use).  Planning is off where a test needs only
the stages before it.
"""

from __future__ import annotations

import json
import logging
import pickle
import shutil
from pathlib import Path

import geopandas as gpd
import numpy as np
import pandas as pd
import pytest
from conftest import write_small_scenario

from flows import stages
from flows.build import execute_build
from flows.cache import CACHE_DIRNAME, RECORD, CachingRunner, StageCache, stage_keys
from pipeline.config import load_scenario
from pipeline.errors import ConfigError, InputError
from pipeline.ingest.synthetic import generate_city

#: one worker runs the module: its module-scoped build is made once (under
#: ``--dist loadgroup`` a module split over both workers built it twice)
pytestmark = pytest.mark.xdist_group("cache")

COMPUTED = ["hazard", "people", "roads", "traffic", "areas", "zones", "radio", "plan"]


def _build(sf, cache_root=None):
    runner = CachingRunner(sf, StageCache(cache_root) if cache_root else None)
    summary = execute_build(sf, runner)
    return summary, runner


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """One cold and one warm build of the tiny scenario (same output root, same cache)."""
    folder = tmp_path_factory.mktemp("cache-build")
    sf = load_scenario(write_small_scenario(folder))
    cold, r1 = _build(sf)
    m1 = json.loads((Path(cold["path"]) / "manifest.json").read_text())
    warm, r2 = _build(sf)
    m2 = json.loads((Path(warm["path"]) / "manifest.json").read_text())
    return {"sf": sf, "cold": (cold, r1, m1), "warm": (warm, r2, m2)}


def test_a_rerun_is_all_cache_hits_and_publishes_the_same_tables(built):
    (_, r1, m1), (_, r2, m2) = built["cold"], built["warm"]
    assert r1.cached == [] and r2.cached == COMPUTED
    assert r1.keys == r2.keys
    # every table's content hash equal: a record reads back exactly what was computed
    assert {t: v["sha256"] for t, v in m2["tables"].items()} == {t: v["sha256"] for t, v in m1["tables"].items()}
    assert m2["figures"] == m1["figures"]


def test_no_cache_record_is_a_pickle(built):
    root = built["sf"].output_root / CACHE_DIRNAME
    assert not (built["sf"].output_root / ".prefect-results").exists()
    records = sorted(p for p in root.iterdir() if p.is_dir())
    assert sorted(p.name.split("-")[0] for p in records) == sorted(COMPUTED)
    kinds = set()
    for rec in records:
        meta = json.loads((rec / RECORD).read_text())
        for p in rec.iterdir():
            data = p.read_bytes()
            assert b"pickle" not in data.lower(), p
            assert not data.startswith(b"\x80"), p  # no pickle protocol header
            if p.name == RECORD:
                continue
            head = data[:6]
            kind = {b"PAR1": "parquet", b"\x93NUMPY": "npy"}.get(head[:4], {b"\x93NUMPY": "npy"}.get(head))
            if kind is None:  # WKB: byte order 0/1, then a geometry type
                assert p.suffix == ".wkb" and data[0] in (0, 1), p
                kind = "wkb"
            kinds.add(kind)
            assert meta["fields"][p.stem]["file"] == p.name
    assert kinds == {"parquet", "npy", "wkb"}


def _copy_sf(sf, tmp_path):
    """The same scenario publishing into a fresh output root, with a copy of the cache."""
    out = tmp_path / "out"
    shutil.copytree(sf.output_root / CACHE_DIRNAME, out / CACHE_DIRNAME)
    return sf.model_copy(update={"output_root": out}), out / CACHE_DIRNAME


def test_a_tampered_table_is_refused_in_one_line_and_recomputed(built, tmp_path, caplog):
    sf, cache = _copy_sf(built["sf"], tmp_path)
    key = built["cold"][1].keys["people"]
    path = cache / f"people-{key}" / "tracts.parquet"
    forged = gpd.read_parquet(path)
    forged["evacuees"] = forged["evacuees"] * 10  # a forged result, hash left as it was
    forged.to_parquet(path)
    with caplog.at_level(logging.WARNING, logger="uavcover"):
        summary, runner = _build(sf)
    refused = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(refused) == 1 and "\n" not in refused[0]
    assert "stage people: cache record" in refused[0] and "tracts.parquet does not match its sha256" in refused[0]
    assert "people" not in runner.cached and "hazard" in runner.cached
    published = gpd.read_parquet(Path(summary["path"]) / "tracts.parquet")
    expected = gpd.read_parquet(Path(built["cold"][0]["path"]) / "tracts.parquet")
    assert published["evacuees"].tolist() == expected["evacuees"].tolist()
    assert StageCache(cache).load("people", key) is not None  # the record was written again


class _Marker:
    """A pickle that would create a file if it were ever unpickled."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def test_a_crafted_record_never_runs_code(built, tmp_path, caplog):
    sf, cache = _copy_sf(built["sf"], tmp_path)
    key = built["cold"][1].keys["traffic"]
    rec = cache / f"traffic-{key}"
    marker = tmp_path / "ran"
    bad = rec / "link_vehicles.npy"
    bad.write_bytes(pickle.dumps(_Marker(marker)))
    meta = json.loads((rec / RECORD).read_text())
    import hashlib

    meta["fields"]["link_vehicles"]["sha256"] = hashlib.sha256(bad.read_bytes()).hexdigest()  # consistent forgery
    (rec / RECORD).write_text(json.dumps(meta))
    # a record naming another class, and a record with an extra file
    zkey = built["cold"][1].keys["zones"]
    zmeta = json.loads((cache / f"zones-{zkey}" / RECORD).read_text())
    zmeta["class"] = "os.system"
    (cache / f"zones-{zkey}" / RECORD).write_text(json.dumps(zmeta))
    (cache / f"radio-{built['cold'][1].keys['radio']}" / "extra.pkl").write_bytes(pickle.dumps(_Marker(marker)))
    with caplog.at_level(logging.WARNING, logger="uavcover"):
        _, runner = _build(sf)
    assert not marker.exists()
    msgs = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert any("stage traffic" in m and "link_vehicles.npy unreadable" in m for m in msgs), msgs
    assert any("stage zones" in m and "class is 'os.system', expected 'ZonesOut'" in m for m in msgs), msgs
    assert any("stage radio" in m and "extra.pkl" in m for m in msgs), msgs
    assert runner.cached == ["hazard", "people", "roads", "areas", "plan"]


# --------------------------------------------------------------------------- every file a reader opens
@pytest.fixture()
def shp_city(tmp_path):
    """The tiny city with its tracts as a shapefile whose .dbf has the GEOIDs in the wrong order."""
    folder = tmp_path / "scn"
    city = folder / "city"
    generate_city(city, seed=0, scale=0.25)
    scn = write_small_scenario(folder)
    text = scn.read_text().replace('tracts = "tracts.gpkg"', 'tracts = "tracts.shp"')
    text = text.replace("[planning]\n", "[planning]\nenabled = false\n")
    scn.write_text(text)
    tracts = gpd.read_file(city / "tracts.gpkg")
    good, bad = tmp_path / "good", tmp_path / "bad"
    good.mkdir()
    bad.mkdir()
    tracts.to_file(good / "tracts.shp")
    tracts.assign(GEOID=tracts["GEOID"].to_numpy()[::-1]).to_file(bad / "tracts.shp")
    for part in ("shp", "shx", "prj", "cpg"):
        shutil.copy(good / f"tracts.{part}", city / f"tracts.{part}")
    shutil.copy(bad / "tracts.dbf", city / "tracts.dbf")
    assert (good / "tracts.shp").read_bytes() == (bad / "tracts.shp").read_bytes()  # only the .dbf differs
    return scn, city, good


def m_fixed_evacuees(summary) -> float:
    return json.loads((Path(summary["path"]) / "manifest.json").read_text())["figures"]["people"]["evacuees"]


def _evacuees(summary) -> list[float]:
    return gpd.read_parquet(Path(summary["path"]) / "tracts.parquet")["evacuees"].tolist()


def test_fixing_geoids_in_the_dbf_alone_reruns_people_and_publishes_the_right_evacuees(shp_city):
    scn, city, good = shp_city
    sf = load_scenario(scn)
    broken, _ = _build(sf)
    m_broken = json.loads((Path(broken["path"]) / "manifest.json").read_text())
    broken_evacuees = _evacuees(broken)  # before the rebuild replaces the dataset
    shp_hash = (city / "tracts.shp").read_bytes()
    shutil.copy(good / "tracts.dbf", city / "tracts.dbf")  # fix the GEOIDs: .dbf only
    assert (city / "tracts.shp").read_bytes() == shp_hash
    fixed, runner = _build(sf)
    assert runner.cached == ["hazard", "roads"]  # people and everything downstream re-ran
    hz = stages.stage_hazard(sf)
    expected = stages.stage_people(sf, hz).tracts["evacuees"].tolist()  # from scratch, no cache
    assert _evacuees(fixed) == expected != broken_evacuees
    assert sum(expected) == pytest.approx(m_fixed_evacuees(fixed))
    m_fixed = json.loads((Path(fixed["path"]) / "manifest.json").read_text())
    t0, t1 = m_broken["inputs"]["people.tracts"], m_fixed["inputs"]["people.tracts"]
    assert sorted(t1["parts"]) == ["tracts.cpg", "tracts.dbf", "tracts.prj", "tracts.shp", "tracts.shx"]
    assert t0["sha256"] == t1["sha256"]  # the .shp itself is unchanged ...
    assert t0["parts"]["tracts.dbf"] != t1["parts"]["tracts.dbf"]  # ... its attributes are not
    assert t0["parts_sha256"] != t1["parts_sha256"]


VRT = """<VRTDataset rasterXSize="{w}" rasterYSize="{h}">
  <SRS>{srs}</SRS>
  <GeoTransform>{gt}</GeoTransform>
  <VRTRasterBand dataType="Float32" band="1">
    <SimpleSource>
      <SourceFilename relativeToVRT="{rel}">{src}</SourceFilename>
      <SourceBand>1</SourceBand>
    </SimpleSource>
  </VRTRasterBand>
</VRTDataset>
"""


def _vrt_for(tif: Path, src: str, rel: int = 1, extra: str = "") -> str:
    import rasterio

    with rasterio.open(tif) as ds:
        gt = ", ".join(str(v) for v in ds.transform.to_gdal())
        text = VRT.format(w=ds.width, h=ds.height, srs=ds.crs.to_wkt(), gt=gt, rel=rel, src=src)
    return text.replace("</VRTRasterBand>", extra + "</VRTRasterBand>") if extra else text


@pytest.fixture(scope="module")
def vrt_city(tmp_path_factory):
    folder = tmp_path_factory.mktemp("vrt")
    city = folder / "scn" / "city"
    generate_city(city, seed=0, scale=0.25)
    (city / "dem").mkdir()
    shutil.move(city / "dem.tif", city / "dem" / "source.tif")
    (city / "dem.vrt").write_text(_vrt_for(city / "dem" / "source.tif", "dem/source.tif"))
    scn = write_small_scenario(folder / "scn")
    scn.write_text(scn.read_text().replace('dem = "dem.tif"', 'dem = "dem.vrt"'))
    return scn, city


def test_a_vrt_dem_hashes_its_sources(vrt_city, tmp_path):
    scn, city = vrt_city
    sf = load_scenario(scn)
    files = stages.input_files(sf)
    base = stage_keys(sf, files)
    hz = stages.stage_hazard(sf)  # the DEM is read through the VRT
    assert hz.figures["flood_polygons"] >= 1
    src = city / "dem" / "source.tif"
    saved = src.read_bytes()
    import rasterio

    with rasterio.open(src, "r+") as ds:  # the source raised by 1 m: the VRT file itself unchanged
        ds.write(ds.read(1) + 1.0, 1)
    try:
        after = stage_keys(sf, files)
    finally:
        src.write_bytes(saved)
    assert sorted(k for k in base if base[k] != after[k]) == sorted(COMPUTED)
    assert stage_keys(sf, files) == base


@pytest.mark.parametrize(
    ("source", "rel", "extra", "error", "message"),
    [
        ("../outside.tif", 1, "", ConfigError, "names source .* which leaves the data folder"),
        ("{outside}", 0, "", ConfigError, "which leaves the data folder"),
        ("/vsicurl/http://example.org/dem.tif", 0, "", InputError, "is remote"),
        ("dem/source.tif", 1, "<PixelFunctionLanguage>Python</PixelFunctionLanguage>", InputError,
         "Python pixel function"),
        ("dem/missing.tif", 1, "", InputError, "virtual file source missing.tif not found"),
    ],
)
def test_a_vrt_source_obeys_the_data_dir_rule(vrt_city, tmp_path, source, rel, extra, error, message):
    from flows.inputs import resolve_inputs

    scn, city = vrt_city
    outside = city.parent / "outside.tif"
    shutil.copy(city / "dem" / "source.tif", outside)
    bad = city / "bad.vrt"
    bad.write_text(_vrt_for(city / "dem" / "source.tif", source.format(outside=outside), rel=rel, extra=extra))
    text = scn.read_text().replace('dem = "dem.vrt"', 'dem = "bad.vrt"')
    scn2 = scn.parent / "bad.toml"
    scn2.write_text(text)
    sf = load_scenario(scn2)
    with pytest.raises(error, match=message) as exc:
        resolve_inputs(sf, stages.input_files(sf))
    assert exc.value.field == "hazard.dem"
    assert "\n" not in str(exc.value)


def test_a_folder_input_hashes_every_file_in_it(tmp_path):
    from flows.inputs import InputFile, input_parts

    d = tmp_path / "layer"
    (d / "sub").mkdir(parents=True)
    (d / "a.shp").write_bytes(b"1")
    (d / "sub" / "b.dbf").write_bytes(b"2")
    f = InputFile("roads.path", d, input_parts(d, key="roads.path", within=tmp_path))
    h0 = f.sha256()
    assert sorted(f.digests()) == ["a.shp", "sub/b.dbf"]
    (d / "sub" / "b.dbf").write_bytes(b"3")
    assert f.sha256() != h0


def test_records_of_concurrent_writers_do_not_clash(built, tmp_path):
    cache = StageCache(tmp_path / "c")
    value = stages.RadioOut(throughput=pd.DataFrame({"a": np.arange(3)}), parameters={"x": 1},
                            figures={"n": np.int64(3)})
    first = cache.store("radio", "k", value)
    again = cache.store("radio", "k", value)  # already there: kept
    assert first == again and sorted(p.name for p in first.iterdir()) == ["record.json", "throughput.parquet"]
    got = cache.load("radio", "k")
    assert got.figures == {"n": 3} and type(got.figures["n"]) is int
    assert not list((tmp_path / "c").glob(".tmp-*"))


def test_a_cache_that_cannot_be_written_does_not_fail_the_build(tmp_path, caplog, monkeypatch):
    cache = StageCache(tmp_path / "c")
    value = stages.RadioOut(throughput=pd.DataFrame({"a": np.arange(3)}), parameters={}, figures={})

    def full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full)
    with caplog.at_level(logging.WARNING, logger="uavcover"):
        assert cache.store("radio", "k", value) is None
    assert [r.getMessage() for r in caplog.records] == [
        f"stage radio: result not cached (cannot write {tmp_path / 'c'}: No space left on device)"]
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == []  # no partial record, no temporary folder
    assert cache.load("radio", "k") is None
