"""label_02 / label_2 readers and writers, typed records, and camera <-> lidar label conversion."""

from __future__ import annotations

from pathlib import Path

import hypothesis.strategies as st
import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings

from dft_data.errors import DftInputError
from dft_data.geometry import box_corners, points_in_boxes
from dft_data.kitti.calib import read_calib
from dft_data.kitti.labels import (
    LABEL_COLUMNS,
    OBJECT_COLUMNS,
    TRACKING_TYPES,
    labels_to_lidar_boxes,
    lidar_boxes_to_labels,
    read_object_labels,
    read_tracking_labels,
    write_object_labels,
    write_tracking_labels,
)
from dft_data.kitti.root import ObjectRoot

CLASS_COUNTS = {"Car": 27300, "DontCare": 18039, "Pedestrian": 11470, "Van": 3301, "Cyclist": 1938,
                "Truck": 1189, "Misc": 793, "Person": 676, "Tram": 595}
FRAMES = [154, 447, 233, 144, 314, 297, 270, 800, 390, 803, 294, 373, 78, 340, 106, 376, 209, 145, 339,
          1059, 837]
NUMERIC = [c for c in LABEL_COLUMNS if c != "type"]

GOOD = "0 1 Car 0 1 -1.5 100.0 120.5 200.25 180.0 1.5 1.6 3.9 2.0 1.7 15.0 -1.4\n"


def _assert_labels_close(a: pd.DataFrame, b: pd.DataFrame, tol: float = 1e-6) -> None:
    assert list(a.columns) == list(b.columns)
    assert len(a) == len(b)
    assert (a["type"].to_numpy() == b["type"].to_numpy()).all()
    num = [c for c in a.columns if c != "type"]
    np.testing.assert_allclose(a[num].to_numpy(np.float64), b[num].to_numpy(np.float64), atol=tol, rtol=0)


@pytest.fixture(scope="module")
def real_labels(kitti_tracking: Path) -> dict[str, pd.DataFrame]:
    return {p.stem: read_tracking_labels(p) for p in sorted((kitti_tracking / "label_02").glob("*.txt"))}


def test_real_labels_counts(real_labels: dict[str, pd.DataFrame]) -> None:
    assert sorted(real_labels) == [f"{i:04d}" for i in range(21)]
    df = pd.concat(real_labels.values())
    assert len(df) == 65301
    assert df["type"].value_counts().to_dict() == CLASS_COUNTS
    assert [int(d["frame"].max()) + 1 for d in real_labels.values()] == FRAMES
    for col in ("frame", "track_id", "occluded"):
        assert df[col].dtype == np.int64
    for col in NUMERIC:
        if col not in ("frame", "track_id", "occluded"):
            assert df[col].dtype == np.float64
    dontcare = df[df["type"] == "DontCare"]
    assert (dontcare["track_id"] == -1).all()
    assert (df[df["type"] != "DontCare"]["track_id"] >= 0).all()


def test_real_labels_round_trip(real_labels: dict[str, pd.DataFrame], tmp_path: Path) -> None:
    for seq in ("0001", "0013", "0020"):  # 0013 holds the Person rows
        write_tracking_labels(tmp_path / f"{seq}.txt", real_labels[seq])
        _assert_labels_close(read_tracking_labels(tmp_path / f"{seq}.txt"), real_labels[seq])


def test_first_line_values(kitti_tracking: Path) -> None:
    row = read_tracking_labels(kitti_tracking / "label_02" / "0000.txt").iloc[2]
    assert row.to_dict() == dict(frame=0, track_id=0, type="Van", truncated=0.0, occluded=0, alpha=-1.793451,
                                 x1=296.744956, y1=161.752147, x2=455.226042, y2=292.372804, h=2.0,
                                 w=1.823255, l=4.433886, x=-4.552284, y=1.858523, z=13.410495, ry=-2.115488)
    assert tuple(row[["x", "y", "z"]]) == (-4.552284, 1.858523, 13.410495)
    assert tuple(row[["h", "w", "l"]]) == (2.0, 1.823255, 4.433886)
    assert tuple(row[["x1", "y1", "x2", "y2"]]) == (296.744956, 161.752147, 455.226042, 292.372804)


def test_column_types(real_labels: dict[str, pd.DataFrame], tmp_path: Path) -> None:
    df = real_labels["0013"]
    assert list(df.columns) == LABEL_COLUMNS  # ground truth: no score column
    ints = {"frame", "track_id", "occluded"}
    for c in LABEL_COLUMNS:
        if c == "type":
            assert pd.api.types.is_string_dtype(df[c]), c
        else:
            assert df[c].dtype == (np.int64 if c in ints else np.float64), c
    (tmp_path / "empty.txt").write_text("")
    empty = read_tracking_labels(tmp_path / "empty.txt")
    assert list(empty.columns) == LABEL_COLUMNS and len(empty) == 0
    assert all(empty[c].dtype == df[c].dtype for c in LABEL_COLUMNS)


def test_results_with_score(tmp_path: Path) -> None:
    p = tmp_path / "res.txt"
    second = GOOD.replace("0 1 Car", "3 2 Pedestrian").replace("\n", " 0.5\n")
    p.write_text(GOOD.replace("\n", " 0.875\n") + second)
    df = read_tracking_labels(p)
    assert list(df.columns) == [*LABEL_COLUMNS, "score"]
    assert df["score"].tolist() == [0.875, 0.5]
    assert df["frame"].tolist() == [0, 3]
    assert df.iloc[1]["type"] == "Pedestrian" and df.iloc[1]["score"] == 0.5
    write_tracking_labels(tmp_path / "again.txt", df)
    assert (tmp_path / "again.txt").read_text().splitlines()[0].split()[-1] == "0.875000"
    _assert_labels_close(read_tracking_labels(tmp_path / "again.txt"), df)


def test_empty_and_blank_lines(tmp_path: Path) -> None:
    p = tmp_path / "e.txt"
    p.write_text("")
    df = read_tracking_labels(p)
    assert len(df) == 0 and list(df.columns) == LABEL_COLUMNS
    write_tracking_labels(tmp_path / "e2.txt", df)
    assert (tmp_path / "e2.txt").read_text() == ""
    p.write_text("\n" + GOOD + "\n\n")
    assert len(read_tracking_labels(p)) == 1


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        (GOOD + "0 1 Car 0 1 -1.5 100 120 200 180 1.5 1.6 3.9 2.0 1.7 15.0\n", 2, "columns"),
        (GOOD + GOOD.replace("\n", " 0.5\n"), 2, "columns"),
        (GOOD + GOOD.replace("1.6", "wide"), 2, "non-numeric"),
        (GOOD + "\n" + GOOD.replace("1.6", "nan"), 3, "non-finite"),
        (GOOD.replace("1.6", "inf"), 1, "non-finite"),
        (GOOD + GOOD.replace("Car", "Bus"), 2, "unknown type"),
        (GOOD + GOOD.replace("0 1 Car", "0.5 1 Car"), 2, "frame must be an integer"),
        (GOOD + GOOD.replace("0 1 Car", "-2 1 Car"), 2, "frame must be >= 0"),
        (GOOD.replace("0 1 Car", "0 1.5 Car"), 1, "track_id"),
        (GOOD + GOOD.replace("0 1 Car", "1e30 1 Car"), 2, "frame must be an integer"),
    ],
)
def test_bad_tracking_labels(tmp_path: Path, text: str, line: int, words: str) -> None:
    p = tmp_path / "0007.txt"
    p.write_text(text)
    with pytest.raises(DftInputError) as e:
        read_tracking_labels(p)
    assert e.value.path == p and e.value.line == line
    assert words in str(e.value) and str(e.value).startswith(f"{p}:{line}: ")


def test_missing_label_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(DftInputError, match="cannot read") as e:
        read_tracking_labels(tmp_path / "none.txt")
    assert e.value.path == tmp_path / "none.txt"


_finite = st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False)
_size = st.floats(1e-3, 1e4, allow_nan=False, allow_infinity=False)


@st.composite
def label_frames(draw: st.DrawFn) -> pd.DataFrame:
    """Valid label rows: box dimensions > 0 and a track id at most once (the reader refuses the rest)."""
    n = draw(st.integers(0, 12))
    data = {
        "frame": draw(st.lists(st.integers(0, 5000), min_size=n, max_size=n)),
        "track_id": draw(st.lists(st.integers(-1, 10_000), min_size=n, max_size=n, unique=True)),
        "type": draw(st.lists(st.sampled_from(TRACKING_TYPES), min_size=n, max_size=n)),
        "occluded": draw(st.lists(st.integers(-1, 3), min_size=n, max_size=n)),
    }
    for c in ("h", "w", "l"):
        data[c] = draw(st.lists(_size, min_size=n, max_size=n))
    for c in NUMERIC:
        if c not in data:
            data[c] = draw(st.lists(_finite, min_size=n, max_size=n))
    df = pd.DataFrame(data)
    df = df.astype({"frame": np.int64, "track_id": np.int64, "occluded": np.int64})
    return df[LABEL_COLUMNS]


@settings(max_examples=40, deadline=None)
@given(df=label_frames(), with_score=st.booleans())
def test_round_trip_property(
    tmp_path_factory: pytest.TempPathFactory, df: pd.DataFrame, with_score: bool
) -> None:
    if with_score:
        df = df.assign(score=np.linspace(0.0, 1.0, len(df)))
    p = tmp_path_factory.mktemp("labels") / "l.txt"
    write_tracking_labels(p, df)
    back = read_tracking_labels(p)
    if len(df):
        _assert_labels_close(back, df)
        write_tracking_labels(p, back)
        _assert_labels_close(read_tracking_labels(p), back, tol=0.0)
    else:
        assert len(back) == 0


# --- object dataset (label_2) -------------------------------------------------------------------------


def test_real_object_labels(kitti_object: Path, tmp_path: Path) -> None:
    root = ObjectRoot(kitti_object)
    assert root.frames() == [0, 1, 2]
    types = [root.labels(f)["type"].tolist() for f in root.frames()]
    assert types[0] == ["Pedestrian"]
    assert types[1][:3] == ["Truck", "Car", "Cyclist"] and types[1][3:] == ["DontCare"] * (len(types[1]) - 3)
    df = root.labels(1)
    assert list(df.columns) == OBJECT_COLUMNS
    first = df.iloc[0][["h", "w", "l", "x", "y", "z", "ry"]].tolist()
    assert first == [2.85, 2.63, 12.34, 0.47, 1.49, 69.44, -1.56]
    for f in root.frames():
        write_object_labels(tmp_path / f"{f}.txt", root.labels(f), precision=2)  # KITTI's own precision
        _assert_labels_close(read_object_labels(tmp_path / f"{f}.txt"), root.labels(f), tol=1e-9)


def test_object_labels_score_and_errors(tmp_path: Path) -> None:
    p = tmp_path / "000005.txt"
    p.write_text("Person_sitting 0.25 1 0.5 1 2 3 4 1.2 0.5 0.6 1 1.5 6 0.1 0.75\n")
    df = read_object_labels(p)
    assert df["type"].tolist() == ["Person_sitting"] and df["score"].tolist() == [0.75]
    assert df["truncated"].tolist() == [0.25]
    write_object_labels(tmp_path / "b.txt", df)
    _assert_labels_close(read_object_labels(tmp_path / "b.txt"), df)
    p.write_text("Car 0 0 0 1 2 3 4 1 1 1 1 1 1\n")
    with pytest.raises(DftInputError, match="15 or 16 columns") as e:
        read_object_labels(p)
    assert e.value.line == 1


# --- camera <-> lidar ----------------------------------------------------------------------------------


def test_lidar_boxes_to_labels_inverts_real_labels(
    real_labels: dict[str, pd.DataFrame], kitti_tracking: Path
) -> None:
    for seq in ("0000", "0013", "0019"):
        calib = read_calib(kitti_tracking / "calib" / f"{seq}.txt")
        df = real_labels[seq]
        df = df[df["type"] != "DontCare"].reset_index(drop=True)
        boxes = labels_to_lidar_boxes(df, calib)
        back = lidar_boxes_to_labels(boxes, calib, df["type"].to_numpy(), df["track_id"].to_numpy(),
                                     df["frame"].to_numpy())
        for c in ("x", "y", "z", "h", "w", "l"):
            np.testing.assert_allclose(back[c], df[c], atol=1e-9)
        dry = np.angle(np.exp(1j * (back["ry"].to_numpy() - df["ry"].to_numpy())))
        assert np.abs(dry).max() < 1e-9
        assert back["frame"].tolist() == df["frame"].tolist()
        assert back["track_id"].tolist() == df["track_id"].tolist()
        # KITTI's alpha uses the same definition up to annotation rounding.
        dalpha = np.angle(np.exp(1j * (back["alpha"].to_numpy() - df["alpha"].to_numpy())))
        assert np.median(np.abs(dalpha)) < 0.02
        # Projected 2D boxes agree with the annotated ones for most objects (drawn boxes differ a little).
        err = np.abs(back[["x1", "y1", "x2", "y2"]].to_numpy() - df[["x1", "y1", "x2", "y2"]].to_numpy())
        assert np.median(err) < 2.0


def test_lidar_boxes_to_labels_hand_case(kitti_tracking: Path) -> None:
    calib = read_calib(kitti_tracking / "calib" / "0000.txt")
    cam = calib.cam_from_lidar
    # A 4 x 2 x 1.5 m car 20 m ahead, heading along +x (lidar): camera ry = -pi/2.
    box = np.array([[20.0, 0.0, -0.8, 4.0, 2.0, 1.5, 0.0]])
    df = lidar_boxes_to_labels(box, calib, "Car", [7], 3, scores=[0.9])
    centre_cam = cam[:3, :3] @ box[0, :3] + cam[:3, 3]
    assert df["x"][0] == pytest.approx(centre_cam[0]) and df["z"][0] == pytest.approx(centre_cam[2])
    assert df["y"][0] == pytest.approx(centre_cam[1] + 0.75)
    assert df[["h", "w", "l"]].iloc[0].tolist() == pytest.approx([1.5, 2.0, 4.0])
    assert df["ry"][0] == pytest.approx(-np.pi / 2, abs=1e-12)
    assert df["alpha"][0] == pytest.approx(-np.pi / 2 - np.arctan2(centre_cam[0], centre_cam[2]))
    assert df["frame"][0] == 3 and df["track_id"][0] == 7 and df["type"][0] == "Car" and df["score"][0] == 0.9
    assert df["truncated"][0] == 0.0 and df["occluded"][0] == 0
    # The 2D box spans the projections of the 8 corners.
    uv = calib.lidar_to_image(box_corners(box)[0])
    assert df["x1"][0] == pytest.approx(uv[:, 0].min()) and df["x2"][0] == pytest.approx(uv[:, 0].max())
    assert df["y1"][0] == pytest.approx(uv[:, 1].min()) and df["y2"][0] == pytest.approx(uv[:, 1].max())
    # A box behind the camera is invisible: zero 2D box, fully truncated.
    behind = lidar_boxes_to_labels(np.array([[-20.0, 0, -0.8, 4, 2, 1.5, 0]]), calib, ["Car"])
    assert behind[["x1", "y1", "x2", "y2"]].iloc[0].tolist() == [0, 0, 0, 0] and behind["truncated"][0] == 1.0
    assert behind["track_id"][0] == -1 and behind["frame"][0] == 0
    empty = lidar_boxes_to_labels(np.zeros((0, 7)), calib, [], scores=np.zeros(0))
    assert len(empty) == 0 and list(empty.columns) == [*LABEL_COLUMNS, "score"]
    assert labels_to_lidar_boxes(empty, calib).shape == (0, 7)
    assert empty.dtypes.equals(df.dtypes)  # the same dtypes as a filled frame


@settings(max_examples=60, deadline=None)
@given(
    xyz=st.tuples(st.floats(-60, 60), st.floats(-40, 40), st.floats(-3, 2)),
    lwh=st.tuples(st.floats(0.3, 15), st.floats(0.3, 4), st.floats(0.5, 4)),
    yaw=st.floats(-np.pi, np.pi),
)
def test_camera_lidar_round_trip_property(kitti_tracking: Path, xyz: tuple, lwh: tuple, yaw: float) -> None:
    calib = read_calib(kitti_tracking / "calib" / "0005.txt")
    box = np.array([[*xyz, *lwh, yaw]])
    back = labels_to_lidar_boxes(lidar_boxes_to_labels(box, calib, ["Car"]), calib)
    np.testing.assert_allclose(back[0, :6], box[0, :6], atol=1e-9)
    assert abs(np.angle(np.exp(1j * (back[0, 6] - yaw)))) < 1e-9


def test_real_object_points_lie_in_converted_boxes(kitti_object: Path) -> None:
    """The real scans, labels and calibrations agree: a box's lidar points project into its 2D box."""
    root = ObjectRoot(kitti_object)
    total, total_wrong = 0, 0
    for f in root.frames():
        pts = np.asarray(root.read_scan(f))
        assert 115_000 <= len(pts) <= 127_000 and pts.dtype == np.float32
        calib, df = root.calib(f), root.labels(f)
        df = df[df["type"] != "DontCare"].reset_index(drop=True)
        boxes = labels_to_lidar_boxes(df, calib)
        idx = points_in_boxes(pts[:, :3], boxes)
        for j, row in df.iterrows():
            inside = pts[idx == j, :3]
            assert len(inside) >= 5, (f, row["type"])
            uv = calib.lidar_to_image(inside)
            ok = (uv[:, 0] >= row["x1"] - 5) & (uv[:, 0] <= row["x2"] + 5)
            ok &= (uv[:, 1] >= row["y1"] - 5) & (uv[:, 1] <= row["y2"] + 5)
            assert ok.mean() > 0.95
        total += int((idx >= 0).sum())
        # The same boxes turned by 90 degrees (a wrong yaw convention) hold far fewer points.
        wrong = boxes.copy()
        wrong[:, 6] += np.pi / 2
        total_wrong += int((points_in_boxes(pts[:, :3], wrong) >= 0).sum())
    assert total > 1.5 * total_wrong


def _first_repeat(rows: list[tuple[int, int, str]], per_type: bool) -> tuple[int, int] | None:
    """(line of the first repeated key, line of its first occurrence), 1-based, by a plain scan."""
    seen: dict[tuple, int] = {}
    for line, (frame, track, kind) in enumerate(rows, start=1):
        if kind == "DontCare" or track < 0:
            continue
        key = (frame, track, kind) if per_type else (frame, track)
        if key in seen:
            return line, seen[key]
        seen[key] = line
    return None


@settings(max_examples=200, deadline=None)
@given(
    rows=st.lists(
        st.tuples(st.integers(0, 2), st.integers(-1, 3), st.sampled_from(["Car", "Van", "DontCare"])),
        min_size=1, max_size=12,
    ),
    per_type=st.booleans(),
)
def test_duplicate_track_rule_matches_a_plain_scan(tmp_path_factory: pytest.TempPathFactory,
                                                   rows: list[tuple[int, int, str]], per_type: bool) -> None:
    """The vectorised rule (a track id once a frame; within a type for results) names the same two lines
    as a line-by-line scan, for any rows (repeats of 3 and more, DontCare and untracked rows mixed in)."""
    path = tmp_path_factory.mktemp("dup") / "0000.txt"
    score = " 0.5" if per_type else ""
    path.write_text("".join(f"{f} {t} {k} 0 0 0 0 0 10 10 1.5 1.6 3.9 1 1 10 0{score}\n" for f, t, k in rows))
    expected = _first_repeat(rows, per_type)
    if expected is None:
        assert len(read_tracking_labels(path)) == len(rows)
        return
    with pytest.raises(DftInputError) as e:
        read_tracking_labels(path)
    second, first = expected
    frame, track, _ = rows[second - 1]
    assert e.value.line == second
    assert e.value.message == f"track id {track} appears twice in frame {frame} (first on line {first})"
