"""Link-count tables: reading, validation, alignment onto a network's links."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import InputError
from pipeline.traffic.link_counts import align_counts, counts_on_roads, read_link_counts
from pipeline.traffic.matsim import matsim_counts, read_network


def _csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_read_csv_sorted_and_typed(tmp_path: Path) -> None:
    path = _csv(tmp_path / "c.csv", "link_id,step,vehicles,note\n20,1,2.5,x\n007,0,1,y\n20,0,0,z\n")
    counts = read_link_counts(path)
    assert counts.columns.tolist() == ["link_id", "step", "vehicles"]
    assert counts["link_id"].dtype == "string"
    assert counts["step"].dtype == np.int32 and counts["vehicles"].dtype == np.float64
    assert counts["link_id"].tolist() == ["007", "20", "20"]  # leading zero kept, sorted
    assert counts["step"].tolist() == [0, 0, 1]
    assert counts["vehicles"].tolist() == [1.0, 0.0, 2.5]


def test_time_s_needs_step_and_alignment(tmp_path: Path) -> None:
    path = _csv(tmp_path / "t.csv", "link_id,time_s,vehicles\na,0,1\na,600,2\nb,1200,3\n")
    with pytest.raises(InputError, match="pass step_s"):
        read_link_counts(path)
    counts = read_link_counts(path, step_s=600)
    assert counts["step"].tolist() == [0, 1, 2]
    off = _csv(tmp_path / "off.csv", "link_id,time_s,vehicles\na,0,1\na,650,2\n")
    with pytest.raises(InputError, match=r"not a multiple of step_s=600.* data rows 2"):
        read_link_counts(off, step_s=600)


def test_missing_columns_listed(tmp_path: Path) -> None:
    path = _csv(tmp_path / "m.csv", "link,step,count\n1,0,3\n")
    with pytest.raises(InputError) as err:
        read_link_counts(path)
    msg = str(err.value)
    assert str(path) in msg and "link_id" in msg and "vehicles" in msg
    assert "columns present: ['link', 'step', 'count']" in msg


def test_negative_vehicles_rows_named(tmp_path: Path) -> None:
    path = _csv(tmp_path / "n.csv", "link_id,step,vehicles\na,0,1\na,1,-2\nb,0,3\nb,1,-0.5\n")
    with pytest.raises(InputError, match=r"vehicles: vehicles is negative in 2 row\(s\): data rows 2, 4"):
        read_link_counts(path)


@pytest.mark.parametrize("value", ["nan", "inf", "", "lots"])
def test_nan_inf_and_text_vehicles(tmp_path: Path, value: str) -> None:
    path = _csv(tmp_path / "v.csv", f"link_id,step,vehicles\na,0,1\na,1,{value}\n")
    with pytest.raises(InputError, match=r"data rows 2$") as err:
        read_link_counts(path)
    assert err.value.field == "vehicles"


def test_duplicates_and_bad_steps(tmp_path: Path) -> None:
    dup = _csv(tmp_path / "d.csv", "link_id,step,vehicles\na,0,1\nb,0,1\na,0,2\n")
    with pytest.raises(InputError, match=r"duplicate \(link_id, step\) in 2 row\(s\): data rows 1, 3, e.g. \(a, 0\)"):
        read_link_counts(dup)
    neg = _csv(tmp_path / "s.csv", "link_id,step,vehicles\na,-1,1\n")
    with pytest.raises(InputError, match="step is negative"):
        read_link_counts(neg)
    frac = _csv(tmp_path / "f.csv", "link_id,step,vehicles\na,1.5,1\n")
    with pytest.raises(InputError, match="not a whole number"):
        read_link_counts(frac)
    with pytest.raises(InputError, match="unknown table format"):
        read_link_counts(_csv(tmp_path / "x.txt", "link_id,step,vehicles\n"))


def test_align_counts_dense_and_unknown_links(tmp_path: Path) -> None:
    counts = pd.DataFrame(
        {"link_id": pd.array(["b", "a", "b"], dtype="string"), "step": np.array([0, 2, 1], dtype=np.int32),
         "vehicles": [1.0, 2.0, 3.0]}
    )
    dense = align_counts(counts, ["a", "b", "c"])
    assert dense.dtype == np.float64 and dense.shape == (3, 3)
    np.testing.assert_array_equal(dense, [[0, 0, 2], [1, 3, 0], [0, 0, 0]])
    assert align_counts(counts, ["a", "b"], steps=5).shape == (2, 5)
    with pytest.raises(InputError, match=r"step >= steps=2"):
        align_counts(counts, ["a", "b"], steps=2)
    with pytest.raises(InputError, match=r"2 link id\(s\) not in the network \(3 rows\), e.g. \['b', 'zz'\]") as err:
        align_counts(
            pd.concat([counts, pd.DataFrame({"link_id": ["zz"], "step": [0], "vehicles": [1.0]})]),
            ["a", "c"],
            source="counts.csv",
        )
    assert str(err.value).startswith("counts.csv: link_id:")


def test_matsim_counts_round_trip(shared_data: Path, tmp_path: Path) -> None:
    """The Parquet the matsim-counts verb writes is a valid link-count table for its network."""
    equil = shared_data / "matsim" / "equil"
    out = tmp_path / "equil.parquet"
    matsim_counts(equil / "network.xml.gz", equil / "events.xml.gz", step_minutes=15, out_path=out)
    counts = read_link_counts(out)
    network = read_network(equil / "network.xml.gz")
    dense = align_counts(counts, network.link_ids)
    assert dense.shape == (23, 54)  # last event 48419 s -> step 53 of 900 s
    raw = pd.read_parquet(out)
    np.testing.assert_array_equal(dense.ravel(), raw["vehicles"].to_numpy())  # both in network link order
    assert dense.sum() * 900 == pytest.approx((raw["vehicles"] * 900).sum())


# --------------------------------------------------------------------------------------
# Counts matched to the roads by source_id (an id the user controls), never by link_id
# --------------------------------------------------------------------------------------
def _counts(rows) -> pd.DataFrame:
    return pd.DataFrame({"link_id": pd.array([r[0] for r in rows], dtype="string"),
                         "step": np.array([r[1] for r in rows], dtype=np.int32),
                         "vehicles": np.array([r[2] for r in rows], dtype=np.float64)})


# five road links: way 7 cut into 100 m + 300 m forward and one 400 m link backward, way 9
# forward (200 m) and a link running along the end of way 7 and the start of way 9
SOURCE = ["7:forward", "7:forward", "7:backward", "9:forward", "7:forward;9:forward"]
LENGTH = [100.0, 300.0, 400.0, 200.0, 50.0]


def test_counts_spread_over_a_way_by_length():
    """'7:forward' (12 vehicles) covers links 0, 1 and 4 (450 m): 12 x 100/450, 12 x
    300/450, 12 x 50/450; the bare '9' (both directions) links 3 and 4 (250 m): 5 x
    200/250 and 5 x 50/250; step 1 '7:backward' 3 vehicles all on link 2."""
    counts = _counts([("7:forward", 0, 12.0), ("9", 0, 5.0), ("7:backward", 1, 3.0)])
    n, rep = counts_on_roads(counts, SOURCE, LENGTH, steps=2)
    expected = np.array([
        [12 * 100 / 450, 0.0],
        [12 * 300 / 450, 0.0],
        [0.0, 3.0],
        [5 * 200 / 250, 0.0],
        [12 * 50 / 450 + 5 * 50 / 250, 0.0],
    ])
    np.testing.assert_allclose(n, expected, rtol=1e-12)
    np.testing.assert_allclose(n.sum(axis=0), [17.0, 3.0])  # every count conserved
    assert rep == {"ids": 3, "links_counted": 5, "ids_on_several_links": 2}


def test_our_link_ids_are_not_ids_and_unknown_ids_are_named(tmp_path: Path):
    """'0'..'4' are roads.link_id here, not source ids: refused, examples named."""
    counts = _counts([("0", 0, 1.0), ("3", 0, 1.0), ("7:forward", 0, 1.0), ("8", 1, 2.0), ("8", 0, 2.0)])
    with pytest.raises(InputError) as err:
        counts_on_roads(counts, SOURCE, LENGTH, steps=2, source=tmp_path / "c.csv")
    msg = str(err.value)
    assert msg.startswith(f"{tmp_path / 'c.csv'}: link_id: 3 link id(s) match no road (4 rows), e.g. ['0', '3', '8']")
    assert "here like '7:forward', '7:forward', '7:backward'" in msg


def test_bare_and_directed_id_of_one_way_would_count_twice():
    counts = _counts([("7", 0, 1.0), ("7:forward", 0, 1.0)])
    with pytest.raises(InputError, match=r"1 way id\(s\) given both alone and with a direction, e.g. \['7'\]"):
        counts_on_roads(counts, SOURCE, LENGTH, steps=1)
    with pytest.raises(InputError, match=r"step outside 0..0"):
        counts_on_roads(_counts([("9", 1, 1.0)]), SOURCE, LENGTH, steps=1)


def test_osm_roads_carry_way_and_direction(shared_data: Path):
    """Real OSM XML: every link's source_id is '<way>:forward|backward' (';'-joined when it
    runs along several ways), a two-way way has links both ways, and a count by the bare
    way id lands on exactly those links."""
    from pipeline.ingest.roads import load_roads

    net = load_roads(shared_data / "osm" / "West-Oakland.osm.bz2", crs="EPSG:32610")
    ids = net.links["source_id"]
    assert ids.notna().all()
    tokens = ids.str.split(";").explode()
    assert tokens.str.fullmatch(r"\d+:(forward|backward)").all()
    way = tokens.str.split(":").str[0]
    both = way.groupby(way).size()
    w = next(x for x in both.index if {f"{x}:forward", f"{x}:backward"} <= set(tokens))
    n, _ = counts_on_roads(_counts([(w, 0, 10.0)]), ids.to_numpy(), net.links["length_m"].to_numpy(), steps=1)
    on_way = ids.str.split(";").map(lambda ts: any(t.split(":")[0] == w for t in ts)).to_numpy()
    assert (n[on_way, 0] > 0).all() and (n[~on_way, 0] == 0).all()
    assert n.sum() == pytest.approx(10.0)
