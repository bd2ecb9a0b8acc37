"""Import formats: the example files parse, and bad files name the file, row/column and the fix."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ccong.io.corridor import load_corridor_csv, load_corridor_json
from ccong.io.errors import DataFormatError
from ccong.io.observed import load_observed, save_observed
from ccong.io.params import load_params

from .conftest import EXAMPLES, I24


def test_corridor_json_example_loads() -> None:
    s = load_corridor_json(EXAMPLES / "corridor.json")
    assert s.n_segments == 6 and s.steps == 12
    assert s.control_zone.first_segment == 2
    assert s.arrays.ramp_inflow_veh_h[:, 2].tolist()[4] == 400.0


def test_corridor_csv_matches_json_with_unit_conversion() -> None:
    s = load_corridor_csv(EXAMPLES / "corridor-segments.csv", EXAMPLES / "corridor-series.csv")
    j = load_corridor_json(EXAMPLES / "corridor.json")
    assert s.n_segments == j.n_segments and s.steps == j.steps and s.step_s == 10.0
    assert s.segments[0].length_km == pytest.approx(0.4)
    assert s.segments[0].v_free_kmh == pytest.approx(110.0, abs=0.01)  # 68.35 mph
    assert s.demand_veh_h == j.demand_veh_h
    assert (s.control_zone.first_segment, s.control_zone.last_segment) == (2, 5)
    assert s.downstream != "free" and s.downstream[0] == 20.0
    assert s.off_ramps[0].segment == 4 and s.off_ramps[0].split_ratio[0] == pytest.approx(0.05)


def _write(tmp: Path, name: str, text: str) -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def test_corridor_json_errors_name_file_field_and_fix(tmp_path: Path) -> None:
    bad = _write(tmp_path, "c.json", '{"segments": [}')
    with pytest.raises(DataFormatError) as e:
        load_corridor_json(bad)
    assert "c.json" in str(e.value) and e.value.row == 1 and "Fix:" in str(e.value)

    data = json.loads((EXAMPLES / "corridor.json").read_text())
    data["segments"][3]["tau_s"] = -1
    with pytest.raises(DataFormatError) as e:
        load_corridor_json(_write(tmp_path, "c2.json", json.dumps(data)))
    assert e.value.column == "segments[3].tau_s"

    data = json.loads((EXAMPLES / "corridor.json").read_text())
    data["demand_veh_h"] = data["demand_veh_h"][:5]
    with pytest.raises(DataFormatError) as e:
        load_corridor_json(_write(tmp_path, "c3.json", json.dumps(data)))
    assert "one value per step" in e.value.fix

    data = json.loads((EXAMPLES / "corridor.json").read_text())
    data["segmentz"] = []
    with pytest.raises(DataFormatError) as e:
        load_corridor_json(_write(tmp_path, "c4.json", json.dumps(data)))
    assert "segmentz" in str(e.value)


def test_segment_csv_errors(tmp_path: Path) -> None:
    text = (EXAMPLES / "corridor-segments.csv").read_text()
    series = EXAMPLES / "corridor-series.csv"
    bad = _write(tmp_path, "seg.csv", text.replace("0,400,3,68.35", "0,4x0,3,68.35", 1))
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(bad, series)
    assert e.value.row == 1 and e.value.column == "length_m" and "seg.csv" in str(e.value)

    bad = _write(tmp_path, "seg2.csv", text.replace("v_free_mph", "v_free_knots"))
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(bad, series)
    assert e.value.column == "v_free_knots" and "v_free_kmh" in e.value.fix

    bad = _write(tmp_path, "seg3.csv", text.replace("1,400,3,68.35,33.5,1.8,18,30,40,0", "1,400,3,68.35,33.5,1.8,18,30,40,1"))
    bad = _write(tmp_path, "seg3.csv", bad.read_text().replace("3,400,3,68.35,33.5,1.8,18,30,40,1", "3,400,3,68.35,33.5,1.8,18,30,40,0"))
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(bad, series)
    assert "contiguous" in e.value.problem and e.value.row == 4

    bad = _write(tmp_path, "seg4.csv", text.replace("0,400,3,68.35,33.5", "0,400,0,68.35,33.5", 1))
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(bad, series)
    assert e.value.row == 1 and e.value.column == "lanes"


def test_series_csv_errors(tmp_path: Path) -> None:
    seg = EXAMPLES / "corridor-segments.csv"
    text = (EXAMPLES / "corridor-series.csv").read_text()
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(seg, _write(tmp_path, "s.csv", text.replace("off_ramp_4_share", "off_ramp_9_share")))
    assert "outside the corridor" in e.value.problem and e.value.column == "off_ramp_9_share"
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(seg, _write(tmp_path, "s2.csv", text.replace(",0.05", ",1.5", 1)))
    assert e.value.row == 1 and e.value.column == "off_ramp_4_share"
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(seg, _write(tmp_path, "s3.csv", text.replace("\n30,", "\n35,")))
    assert e.value.column == "time_s" and e.value.row is not None
    lines = text.splitlines()
    lines[3] = lines[3] + ",7"
    with pytest.raises(DataFormatError) as e:
        load_corridor_csv(seg, _write(tmp_path, "s4.csv", "\n".join(lines)))
    assert e.value.row == 2


def test_observed_npy_layout_of_i24() -> None:
    obs = load_observed(I24)
    assert (obs.steps, obs.cells, obs.n_segments) == (360, 16, 14)
    assert obs.cell_km == 0.4 and obs.step_s == 10.0
    assert obs.on_ramp.sum() == 3 and obs.off_ramp.sum() == 3
    assert np.allclose(obs.flow_veh_h, obs.density_veh_km * obs.speed_kmh, rtol=1e-6)


def test_observed_csv_long_equals_matrices_and_parquet(tmp_path: Path) -> None:
    obs = load_observed(EXAMPLES / "observed-small")
    assert (obs.steps, obs.cells) == (30, 7) and obs.meta["posted_speed_limit_kmh"] == 105
    assert obs.on_ramp.tolist() == [False, False, True, False, False, False, False]
    npy = save_observed(obs, tmp_path / "npy")
    again = load_observed(npy)
    assert np.array_equal(again.speed_kmh, obs.speed_kmh) and np.array_equal(again.lanes, obs.lanes)
    par = tmp_path / "parquet"
    par.mkdir()
    for name, arr in (("q_hat", obs.flow_veh_h), ("rho_hat", obs.density_veh_km), ("v_hat", obs.speed_kmh)):
        pq.write_table(pa.table({f"cell{c}": arr[:, c] for c in range(arr.shape[1])}), par / f"{name}.parquet")
    for name, vec in (("lane_mapping", obs.lanes), ("on_ramp_mapping", obs.on_ramp), ("off_ramp_mapping", obs.off_ramp)):
        pq.write_table(pa.table({"value": np.asarray(vec, dtype=float)}), par / f"{name}.parquet")
    from_parquet = load_observed(par)
    assert np.array_equal(from_parquet.density_veh_km, obs.density_veh_km)
    assert from_parquet.off_ramp.tolist() == obs.off_ramp.tolist()


def test_observed_errors(tmp_path: Path) -> None:
    d = tmp_path / "obs"
    shutil.copytree(I24, d)
    (d / "off_ramp_mapping.npy").unlink()
    with pytest.raises(DataFormatError) as e:
        load_observed(d)
    assert "off_ramp_mapping" in e.value.problem and "observed.csv" in e.value.fix

    shutil.copy(I24 / "off_ramp_mapping.npy", d)
    v = np.load(d / "v_hat.npy")
    v[17, 5] = np.nan
    np.save(d / "v_hat.npy", v)
    with pytest.raises(DataFormatError) as e:
        load_observed(d)
    assert e.value.row == 18 and e.value.column == "5" and "interpolate" in e.value.fix
    assert e.value.file.endswith("v_hat.npy")  # the file, not only the directory

    np.save(d / "v_hat.npy", v[:, :12])
    with pytest.raises(DataFormatError) as e:
        load_observed(d)
    assert "shape" in e.value.problem

    small = tmp_path / "small"
    shutil.copytree(EXAMPLES / "observed-small", small)
    text = (small / "observed.csv").read_text().splitlines()
    del text[5]
    (small / "observed.csv").write_text("\n".join(text))
    with pytest.raises(DataFormatError) as e:
        load_observed(small)
    assert "no row for time 0 s and cell 4" in e.value.problem
    (small / "observed.csv").write_text((EXAMPLES / "observed-small" / "observed.csv").read_text()
                                        .replace("speed_kmh", "speed_knots"))
    with pytest.raises(DataFormatError) as e:
        load_observed(small)
    assert e.value.column == "speed_knots" and "speed_mph" in e.value.fix
    (small / "observed.csv").write_text((EXAMPLES / "observed-small" / "observed.csv").read_text())
    (small / "cells.csv").unlink()
    with pytest.raises(DataFormatError) as e:
        load_observed(small)
    assert "cells.csv" in str(e.value)


@pytest.mark.parametrize("content", ["empty", "text", "truncated", "npz", "strings", "complex", "pickle"])
def test_a_damaged_npy_matrix_names_its_file(tmp_path: Path, content: str) -> None:
    import io

    d = tmp_path / "obs"
    shutil.copytree(I24, d)
    good = (d / "rho_hat.npy").read_bytes()
    buf = io.BytesIO()
    if content == "npz":
        np.savez(buf, rho=np.load(d / "rho_hat.npy"))
    elif content in ("strings", "complex", "pickle"):
        arr = {"strings": np.array([["a", "b"]]), "complex": np.ones((360, 16)) * (1 + 1j),
               "pickle": np.array([{"a": 1}], dtype=object)}[content]
        np.save(buf, arr, allow_pickle=True)
    else:
        buf.write({"empty": b"", "text": b"time,cell\n0,1\n", "truncated": good[:300]}[content])
    (d / "rho_hat.npy").write_bytes(buf.getvalue())
    with pytest.raises(DataFormatError) as e:
        load_observed(d)
    assert e.value.file.endswith("rho_hat.npy") and "numpy.save" in e.value.fix


def test_params_errors(tmp_path: Path) -> None:
    p = load_params(EXAMPLES / "params-i24-handwritten.json")
    assert len(p.segment_list(14)) == 14 and p.on_ramps[0].inflow_veh_h == 400
    data = json.loads((EXAMPLES / "params-i24-handwritten.json").read_text())
    data["off_ramps"][1]["split_ratio"] = 1.2
    bad = _write(tmp_path, "p.json", json.dumps(data))
    with pytest.raises(DataFormatError) as e:
        load_params(bad)
    assert e.value.column == "off_ramps[1].split_ratio" and "p.json" in str(e.value)
