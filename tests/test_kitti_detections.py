"""AB3DMOT detection files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dft_data.errors import DftInputError
from dft_data.kitti.detections import DETECTION_COLUMNS, read_ab3dmot_detections, write_ab3dmot_detections

# Two lines in AB3DMOT's published layout (PointRCNN detections, KITTI val).
SAMPLE = (
    "0,2,298.3125,165.1800,458.2292,293.4391,8.2981,1.9605,1.8137,4.5321,-4.7107,1.6935,13.8157,-2.1056,-1.8061\n"
    "1,1,712.4,143.0,810.73,307.92,3.25,1.89,0.48,1.2,1.84,1.47,8.41,0.01,-0.2\n"
)


def test_read_sample(tmp_path: Path) -> None:
    p = tmp_path / "0000.txt"
    p.write_text(SAMPLE)
    df = read_ab3dmot_detections(p)
    assert list(df.columns) == DETECTION_COLUMNS
    assert df["type"].tolist() == ["Car", "Pedestrian"] and df["type_id"].tolist() == [2, 1]
    assert df["frame"].dtype == np.int64 and df["frame"].tolist() == [0, 1]
    row = df.iloc[0]
    assert [row["x1"], row["score"], row["h"], row["l"], row["z"], row["ry"], row["alpha"]] == [
        298.3125, 8.2981, 1.9605, 4.5321, 13.8157, -2.1056, -1.8061]


def test_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng([5, 0])
    n = 50
    df = pd.DataFrame({c: rng.normal(size=n) * 10 for c in DETECTION_COLUMNS[3:]})
    df.insert(0, "frame", rng.integers(0, 300, n))
    df.insert(1, "type", rng.choice(["Car", "Pedestrian", "Cyclist"], n))
    write_ab3dmot_detections(tmp_path / "a.txt", df)  # no type_id column: names are mapped
    back = read_ab3dmot_detections(tmp_path / "a.txt")
    assert back["type"].tolist() == df["type"].tolist()
    assert back["frame"].tolist() == df["frame"].tolist()
    num = DETECTION_COLUMNS[3:]
    np.testing.assert_allclose(back[num].to_numpy(), df[num].to_numpy(), atol=1e-6)
    write_ab3dmot_detections(tmp_path / "b.txt", back)
    assert (tmp_path / "b.txt").read_text() == (tmp_path / "a.txt").read_text()


def test_empty(tmp_path: Path) -> None:
    (tmp_path / "e.txt").write_text("")
    df = read_ab3dmot_detections(tmp_path / "e.txt")
    assert len(df) == 0 and list(df.columns) == DETECTION_COLUMNS
    write_ab3dmot_detections(tmp_path / "e2.txt", df)
    assert (tmp_path / "e2.txt").read_text() == ""


@pytest.mark.parametrize(
    ("line", "words"),
    [("0,4,1,2,3,4,0.5,1,1,1,1,1,1,0,0", "type 4"), ("0,2,1,2,3,4,0.5,1,1,1,1,1,1,0", "15 comma-separated"),
     ("0,2,1,2,3,4,high,1,1,1,1,1,1,0,0", "non-numeric"), ("0,2,1,2,3,4,nan,1,1,1,1,1,1,0,0", "non-finite"),
     ("0.5,2,1,2,3,4,0.5,1,1,1,1,1,1,0,0", "frame must be an integer"),
     ("-1,2,1,2,3,4,0.5,1,1,1,1,1,1,0,0", "frame must be >= 0")],
)
def test_bad_lines(tmp_path: Path, line: str, words: str) -> None:
    p = tmp_path / "0003.txt"
    p.write_text(SAMPLE + line + "\n")
    with pytest.raises(DftInputError, match=words) as e:
        read_ab3dmot_detections(p)
    assert e.value.path == p and e.value.line == 3


def test_write_rejects_other_classes(tmp_path: Path) -> None:
    df = pd.DataFrame({c: [1.0] for c in DETECTION_COLUMNS[3:]}).assign(frame=[0], type=["Van"])
    with pytest.raises(ValueError, match="Van"):
        write_ab3dmot_detections(tmp_path / "x.txt", df)


@settings(max_examples=30, deadline=None)
@given(
    frames=st.lists(st.integers(0, 10_000), max_size=15),
    data=st.data(),
)
def test_round_trip_property(
    tmp_path_factory: pytest.TempPathFactory, frames: list[int], data: st.DataObject
) -> None:
    n = len(frames)
    finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
    df = pd.DataFrame({c: data.draw(st.lists(finite, min_size=n, max_size=n)) for c in DETECTION_COLUMNS[3:]},
                      dtype=np.float64)
    df.insert(0, "frame", np.array(frames, dtype=np.int64))
    df.insert(1, "type_id", np.array(data.draw(st.lists(st.sampled_from([1, 2, 3]), min_size=n, max_size=n)),
                                     dtype=np.int64))
    p = tmp_path_factory.mktemp("det") / "d.txt"
    write_ab3dmot_detections(p, df)
    back = read_ab3dmot_detections(p)
    assert back["frame"].tolist() == frames and back["type_id"].tolist() == df["type_id"].tolist()
    assert back["type"].tolist() == [{1: "Pedestrian", 2: "Car", 3: "Cyclist"}[t] for t in df["type_id"]]
    np.testing.assert_allclose(back[DETECTION_COLUMNS[3:]].to_numpy(), df[DETECTION_COLUMNS[3:]].to_numpy(),
                               atol=1e-6, rtol=0)
