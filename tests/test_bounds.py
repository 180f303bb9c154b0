"""pipeline/bounds.py: the floors and limits give one line with the numbers and the setting."""

from __future__ import annotations

import pytest

from pipeline import bounds
from pipeline.errors import InputError
from pipeline.ingest._xml import check_xml, detect_encoding
from pipeline.ingest.roads import parse_lanes


def test_floor_names_the_value_the_floor_and_the_setting() -> None:
    bounds.at_least(100.0, 100.0, what="evacuees", setting="people.min_evacuees")  # equal passes
    with pytest.raises(InputError) as err:
        bounds.at_least(5.8, 100.0, what="evacuees", setting="people.min_evacuees", detail="13 tracts")
    assert str(err.value) == ("people.min_evacuees: evacuees is 5.8, below the floor of 100 (people.min_evacuees): "
                              "the build would mean nothing; 13 tracts")
    with pytest.raises(InputError, match="is nan"):
        bounds.at_least(float("nan"), 0.0, what="x", setting="s")


def test_shares_in_percent() -> None:
    bounds.share_at_most(50, 100, 0.5, what="evacuees cannot be placed", setting="traffic.max_unplaced_share")
    with pytest.raises(InputError, match=r"^traffic.x: 51 of 100 evacuees cannot be placed \(51.0 %\), above the "
                                         r"50 % accepted \(traffic.x\)$"):
        bounds.share_at_most(51, 100, 0.5, what="evacuees cannot be placed", setting="traffic.x")
    with pytest.raises(InputError, match=r"only 2 of 12 zones are usable \(16.7 %\), below the floor of 50 %"):
        bounds.share_at_least(2, 12, 0.5, what="zones are usable", setting="zones.min_usable_share")
    bounds.share_at_least(6, 12, 0.5, what="zones are usable", setting="zones.min_usable_share")


def test_limit_names_the_constant() -> None:
    bounds.within_limit(bounds.MAX_VEHICLES, bounds.MAX_VEHICLES, what="vehicles", limit_name="MAX_VEHICLES")
    with pytest.raises(InputError) as err:
        bounds.within_limit(6e9, bounds.MAX_VEHICLES, what="vehicles", limit_name="MAX_VEHICLES", field="traffic")
    assert "6,000,000,000, above the limit of 5,000,000 (pipeline.bounds.MAX_VEHICLES)" in str(err.value)
    assert err.value.field == "traffic"


@pytest.mark.parametrize("enc", ["utf-8", "utf-16-le", "utf-16-be", "utf-32-le", "utf-32-be", "utf-16", "utf-32"])
def test_xml_encoding_found_before_the_dtd_check(tmp_path, enc: str) -> None:
    text = '<!DOCTYPE osm [ <!ENTITY x SYSTEM "file:///etc/passwd"> ]>\n<osm version="0.6">&x;</osm>\n'
    data = text.encode(enc)
    assert detect_encoding(data) == {"utf-16": "utf-16-le", "utf-32": "utf-32-le"}.get(enc, enc)
    p = tmp_path / "a.osm"
    p.write_bytes(data)
    with pytest.raises(InputError, match="declares <!DOCTYPE>"):
        check_xml(p, what="OSM XML")
    p.write_bytes(("  \n" + text).encode(enc.replace("utf-16", "utf-16-le") if enc == "utf-16" else enc))
    with pytest.raises(InputError, match="declares <!DOCTYPE>"):  # whitespace first: the NUL pattern tells
        check_xml(p, what="OSM XML")
    p.write_bytes('<?xml version="1.0"?>\n<osm version="0.6"/>\n'.encode(enc))
    check_xml(p, what="OSM XML")  # no DTD: accepted


def test_binary_is_not_xml(tmp_path) -> None:
    p = tmp_path / "b.osm"
    p.write_bytes(bytes(range(256)) * 16)
    with pytest.raises(InputError, match="not text XML") as err:
        check_xml(p, what="OSM XML")
    assert err.value.field == "encoding"


def test_lanes_beyond_any_road_are_unknown() -> None:
    got = parse_lanes(["2", "inf", "1e9", "21", "20", "0", "-1", None, "2;4"])
    assert got[[0, 4, 8]].tolist() == [2.0, 20.0, 3.0]
    assert all(v != v for v in got[[1, 2, 3, 5, 6, 7]])  # NaN: the class default applies
