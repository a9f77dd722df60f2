"""Hostile data files: each class of harm with several variants, written by the test.

Classes (README, Reliability): pickles that build hostile objects inside the allow-list; files
that are not regular or bigger than they say; readers that must validate; outputs that would
destroy inputs. Every case must end in a ``DataError`` naming the file and field (or a policy),
never a crash, a hang, code running or an allocation beyond what the recording can need.
"""

from __future__ import annotations

import os
import pickle
import stat
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError
from nemo_lab.data.recording import Recording, Track, check_recording
from nemo_lab.data.sources.hevi import HeviConfig, read_hevi
from nemo_lab.data.sources.kitti import KittiConfig, read_kitti
from nemo_lab.data.sources.safe_pickle import load_restricted_pickle
from nemo_lab.data.sources.store import read_dataset, write_dataset
from nemo_lab.data.sources.tables import read_imu_csv, read_tracks_csv, recording_from_tables
from tests.kitti_fixtures import write_derived

BUDGET = 1 << 20


def _recording(video_id: str = "v0", frames: int = 40) -> Recording:
    ids = np.arange(frames)
    boxes = np.column_stack([100 + ids, 200 + 0 * ids, 150 + ids, 260 + 0 * ids]).astype(float)
    track = Track("t0", ids[5:], boxes[5:], np.zeros((frames - 5, 5, 5, 2), np.float32))
    return Recording(
        video_id, ids, np.ones((frames, 2)), np.zeros((frames, 3)), (640, 480), 0.1, (track,)
    )


def _dataset(tmp_path: Path) -> Path:
    return write_dataset(tmp_path / "ds", [_recording()])


# ---- 1. pickles that stay inside the allow-list but build hostile objects ----------------


class _RawObjectArray:
    """Pickles as numpy's own array rebuild, but asks for an object array over raw bytes:
    turning it into floats would dereference the bytes as pointers."""

    def __reduce__(self):
        from numpy._core.multiarray import _reconstruct

        state = (1, (2,), np.dtype(object), False, b"\x41" * 16)
        return (_reconstruct, (np.ndarray, (0,), b"b"), state)


class _HugeBytes:
    def __reduce__(self):
        return (bytes, (10**12,))


class _ShapeLies:
    def __reduce__(self):
        from numpy._core.multiarray import _reconstruct

        state = (1, (10**9,), np.dtype("f8"), False, b"\x00" * 16)
        return (_reconstruct, (np.ndarray, (0,), b"b"), state)


HOSTILE_PICKLES = {
    "object array over raw bytes": lambda: {"bbox": _RawObjectArray()},
    "ordinary object array": lambda: {"bbox": np.array([1, "x", None], dtype=object)},
    "structured dtype": lambda: {"bbox": np.zeros(3, dtype=[("a", "f8"), ("b", "i4")])},
    "string array": lambda: {"bbox": np.array(["a", "b"])},
    "bytes of a huge count": lambda: {"bbox": _HugeBytes()},
    "shape that lies about its bytes": lambda: {"bbox": _ShapeLies()},
    "bare dtype object": lambda: {"bbox": np.dtype("f8")},
}


@pytest.mark.parametrize("case", list(HOSTILE_PICKLES))
@pytest.mark.parametrize("protocol", [2, 5])
def test_hostile_pickles_are_refused_without_building_them(tmp_path, case, protocol):
    path = tmp_path / "track.pkl"
    path.write_bytes(pickle.dumps(HOSTILE_PICKLES[case](), protocol=protocol))
    with pytest.raises(DataError, match=r"track\.pkl: (pickle|file):"):
        load_restricted_pickle(path, BUDGET)


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
def test_numeric_pickles_of_every_protocol_still_load(tmp_path, protocol):
    payload = {
        "frame_id": np.arange(5),
        "bbox": np.asfortranarray(np.ones((5, 4))),
        "flow": np.zeros((5, 5, 5, 2), np.float32),
        "big_endian": np.arange(3, dtype=">f8"),
        "scalar": np.float64(2.5),
        "meta": {"set": {1, 2}, "nested": [(1, 2.0, "x")]},
    }
    path = tmp_path / "ok.pkl"
    path.write_bytes(pickle.dumps(payload, protocol=protocol))
    loaded = load_restricted_pickle(path, BUDGET)
    for key in ("frame_id", "bbox", "flow", "big_endian"):
        np.testing.assert_array_equal(loaded[key], payload[key])
    assert loaded["scalar"] == 2.5 and loaded["meta"] == payload["meta"]


def test_hevi_reader_refuses_the_segfault_pickle_in_a_child_process(tmp_path):
    """Run in a child: a crash of the interpreter would show as a signal, not an exception."""
    _write_hevi(tmp_path / "hevi")
    (tmp_path / "hevi" / "v0" / "tracks" / "000.pkl").write_bytes(
        pickle.dumps({"frame_id": np.arange(2), "bbox": _RawObjectArray()})
    )
    code = (
        "from nemo_lab.data.sources.hevi import HeviConfig, read_hevi\n"
        "from nemo_lab.core.errors import DataError\n"
        f"try:\n    read_hevi({str(tmp_path / 'hevi')!r}, HeviConfig())\n"
        "except DataError as err:\n    print('refused:', err)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "refused:" in proc.stdout and "000.pkl: pickle" in proc.stdout


def test_legacy_pickle_track_in_our_layout_is_refused(tmp_path):
    root = _dataset(tmp_path)
    (root / "v0" / "tracks" / "t1.pkl").write_bytes(
        pickle.dumps({"frame_id": np.arange(2), "bbox": _RawObjectArray()})
    )
    with pytest.raises(DataError, match=r"t1\.pkl: pickle:"):
        read_dataset(root)


# ---- 2. files that are not regular files, or far bigger than they say ---------------------


def _run_child(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_fifo_among_the_track_files_is_refused_at_once(tmp_path):
    root = _dataset(tmp_path)
    os.mkfifo(root / "v0" / "tracks" / "t1.npz")
    proc = _run_child(
        "from nemo_lab.cli.main import main\n"
        f"raise SystemExit(main(['data', 'validate', 'root={root}']))"
    )
    assert proc.returncode == 1 and "t1.npz: file: is a FIFO" in proc.stderr


@pytest.mark.parametrize("target", ["tracks/t1.npz", "ego.npz", "tracks/t1.pkl"])
def test_symlink_to_dev_zero_is_refused(tmp_path, target):
    root = _dataset(tmp_path)
    path = root / "v0" / target
    path.unlink(missing_ok=True)
    path.symlink_to("/dev/zero")
    with pytest.raises(DataError, match="is a character device"):
        read_dataset(root)


def test_folder_named_like_a_track_file_is_refused(tmp_path):
    root = _dataset(tmp_path)
    (root / "v0" / "tracks" / "t1.npz").mkdir()
    with pytest.raises(DataError, match=r"t1\.npz: file: is a folder"):
        read_dataset(root)


def test_npz_that_would_inflate_beyond_the_recording_is_refused_before_inflating(tmp_path):
    root = _dataset(tmp_path)
    path = root / "v0" / "tracks" / "t0.npz"
    np.savez_compressed(path, frame_id=np.arange(35), bbox=np.zeros((2_000_000, 4)))
    assert path.stat().st_size < 100_000  # tiny on disk, 64 MB inflated
    with pytest.raises(DataError, match=r"t0\.npz: bbox: 8000000 elements \(expected at most"):
        read_dataset(root)


def test_npz_whose_members_together_would_inflate_beyond_the_recording_is_refused(tmp_path):
    """Each member within its bound, but many of them: the file as a whole is bounded too."""
    root = _dataset(tmp_path)
    path = root / "v0" / "tracks" / "t0.npz"
    pads = {f"pad{i}": np.zeros((40, 5, 5, 2)) for i in range(200)}
    np.savez_compressed(path, frame_id=np.arange(35), bbox=np.zeros((35, 4)), **pads)
    with pytest.raises(DataError, match=r"t0\.npz: pad\d+: takes the file past \d+ elements"):
        read_dataset(root)


def test_npz_with_a_member_name_stored_twice_is_refused(tmp_path):
    root = _dataset(tmp_path)
    path = root / "v0" / "tracks" / "t0.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("frame_id.npy", _npy(np.arange(35)))
        archive.writestr("bbox.npy", _npy(np.full((35, 4), 10.0)))
        with pytest.warns(UserWarning, match="Duplicate name"):
            archive.writestr("bbox.npy", _npy(np.full((35, 4), 20.0)))
    with pytest.raises(DataError, match=r"t0\.npz: bbox: stored twice"):
        read_dataset(root)


def test_npz_member_whose_header_lies_about_its_size_is_refused(tmp_path):
    root = _dataset(tmp_path)
    path = root / "v0" / "tracks" / "t0.npz"
    header = np.lib.format.header_data_from_array_1_0(np.zeros((35, 4)))
    with zipfile.ZipFile(path, "w") as archive:
        import io

        buffer = io.BytesIO()
        np.lib.format.write_array_header_1_0(buffer, header)
        archive.writestr("bbox.npy", buffer.getvalue() + b"\x00" * 16)  # 16 of 1120 bytes
        archive.writestr("frame_id.npy", _npy(np.arange(35)))
    with pytest.raises(DataError, match=r"t0\.npz: bbox: its size disagrees with its header"):
        read_dataset(root)


def _npy(array: np.ndarray) -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def test_track_file_bigger_than_its_video_can_need_is_refused_before_reading(tmp_path):
    root = _dataset(tmp_path)
    path = root / "v0" / "tracks" / "t1.pkl"
    path.write_bytes(pickle.dumps({"frame_id": np.arange(35), "pad": b"x" * 5_000_000}))
    with pytest.raises(DataError, match=r"t1\.pkl: file: \d+ bytes \(expected at most"):
        read_dataset(root)


def test_oversized_manifest_is_refused(tmp_path):
    root = _dataset(tmp_path)
    (root / "manifest.json").write_text('{"pad": "' + "x" * 2_000_000 + '"}')
    with pytest.raises(DataError, match=r"manifest\.json: file: \d+ bytes"):
        read_dataset(root)


@pytest.mark.parametrize("nested", [False, True], ids=["top level", "nested object"])
def test_a_manifest_naming_a_key_twice_is_refused(tmp_path, nested):
    """json keeps the last of two values without a word; which one was meant is not ours."""
    root = _dataset(tmp_path)
    path = root / "manifest.json"
    text = path.read_text()
    if nested:
        text = text.replace('"counts": {', '"counts": {"videos": 3, ', 1)
    else:
        text = text.replace('"dt": 0.1', '"dt": 0.1, "dt": 0.2', 1)
    assert text != path.read_text()
    path.write_text(text)
    key = "videos" if nested else "dt"
    with pytest.raises(DataError, match=rf"manifest\.json: {key}: given twice in one object"):
        read_dataset(root)


# ---- 3. every reader ends in the same validation -------------------------------------------


def _rewrite(path: Path, **arrays) -> None:
    with np.load(path) as data:
        current = {k: data[k] for k in data.files}
    current.update(arrays)
    np.savez(path, **{k: v for k, v in current.items() if v is not None})


OUR_LAYOUT = {
    "fractional frame ids": ("tracks/t0.npz", {"frame_id": np.arange(5, 40) + 0.5}, "frame_id"),
    "complex boxes": ("tracks/t0.npz", {"bbox": np.ones((35, 4)) * (1 + 1j)}, "bbox"),
    "frame ids that wrap int64": (
        "ego.npz",
        {"frame_id": np.array([0, 2**62, -(2**62), *range(3, 40)], dtype=np.int64)},
        "frame_id",
    ),
    "boolean frame ids": ("tracks/t0.npz", {"frame_id": np.ones(35, dtype=bool)}, "frame_id"),
    "string boxes": ("tracks/t0.npz", {"bbox": np.full((35, 4), "1.0")}, "bbox"),
    "box wholly outside the image": (
        "tracks/t0.npz",
        {"bbox": np.tile([700.0, 10.0, 760.0, 50.0], (35, 1))},
        "bbox",
    ),
    # Finite, so past the finiteness check, but no camera's: 1e39 is inf in float32, 1e30
    # overflows once a loss squares it.
    "box reaching 1e39 px": (
        "tracks/t0.npz",
        {"bbox": np.tile([0, 0, 1e39, 9.0], (35, 1))},
        "bbox",
    ),
    "box from -1e30 px": ("tracks/t0.npz", {"bbox": np.tile([-1e30, 0, 9, 9.0], (35, 1))}, "bbox"),
    "flow of 1e30 px a frame": ("tracks/t0.npz", {"flow": np.full((35, 5, 5, 2), 1e30)}, "flow"),
    "orb step of 1e30": (
        "ego.npz",
        {
            "orb": np.column_stack(
                [np.zeros(40), np.zeros(40), np.r_[np.zeros(20), np.full(20, 1e30)]]
            )
        },
        "orb translation",
    ),
    # The FOL key, not what is read: a track saying other than ego.npz had gone unnoticed.
    "a track's ego_motion other than the video's orb": (
        "tracks/t0.npz",
        {"ego_motion": np.full((35, 3), 0.1)},
        "ego_motion",
    ),
    "orb yaw change of 1e30 rad": (
        "ego.npz",
        {"orb": np.column_stack([np.full(40, 1e30), np.zeros((40, 2))])},
        "orb yaw change",
    ),
}


@pytest.mark.parametrize("case", list(OUR_LAYOUT))
def test_our_layout_rejects_bad_values_naming_file_and_field(tmp_path, case):
    file, arrays, field = OUR_LAYOUT[case]
    root = _dataset(tmp_path)
    _rewrite(root / "v0" / file, **arrays)
    with pytest.raises(DataError) as err:
        read_dataset(root)
    assert Path(file).name in str(err.value) and f": {field}:" in str(err.value), str(err.value)


def test_a_track_without_the_flow_its_manifest_promises_is_refused_or_dropped(tmp_path):
    """Else every row would train without flow, as if the dataset had none."""
    root = write_dataset(tmp_path / "ds", [_recording(), _recording("v1")])
    _rewrite(root / "v1" / "tracks" / "t0.npz", flow=None)
    with pytest.raises(DataError, match=r"v1/tracks/t0\.npz: flow: missing"):
        read_dataset(root)
    kept = read_dataset(root, drop_bad_tracks=True)
    assert kept.has_flow and len(kept.dropped) == 1


MANIFESTS = {
    "image size of the wrong type": ({"image_size": "1920x1200"}, "image_size"),
    "image size of the wrong shape": ({"image_size": [1920]}, "image_size"),
    "NaN dt, blamed on the manifest": ({"dt": float("nan")}, "dt"),
    "dt as text": ({"dt": "0.1"}, "dt"),
    "a frame interval of 1 ns (fps=1e9 had written it)": ({"dt": 1e-9}, "dt"),
    "counts that are not numbers": ({"counts": {"videos": "one"}}, "counts"),
    "counts that disagree with the files": (
        {"counts": {"videos": 1, "tracks": 7}},
        "counts.tracks",
    ),
    "not an object": ([1, 2], "file"),
    # Read as x1 y1 x2 y2 whatever they say, such boxes would be wrong without a word.
    "boxes of another format": ({"bbox_format": "xywh_px"}, "bbox_format"),
    "a flow flag as text": ({"has_flow": "false"}, "has_flow"),
}


@pytest.mark.parametrize("case", list(MANIFESTS))
def test_manifest_fields_are_checked(tmp_path, case):
    import json

    change, field = MANIFESTS[case]
    root = _dataset(tmp_path)
    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest = {**manifest, **change} if isinstance(change, dict) else change
    path.write_text(json.dumps(manifest))
    with pytest.raises(DataError) as err:
        read_dataset(root)
    assert "manifest.json" in str(err.value) and f": {field}:" in str(err.value), str(err.value)


def _kitti(tmp_path: Path) -> Path:
    return write_derived(tmp_path / "kitti", {0: 40, 1: 40})


def _edit_label(root: Path, line: int, change) -> None:
    path = root / "label_02" / "0000.txt"
    lines = path.read_text().splitlines()
    lines[line - 1] = change(lines[line - 1])
    path.write_text("\n".join(lines) + "\n")


def _col(index: int, value: str):
    def change(line: str) -> str:
        parts = line.split()
        parts[index] = value
        return " ".join(parts)

    return change


def _swap_x(line: str) -> str:
    parts = line.split()
    parts[6], parts[8] = parts[8], parts[6]
    return " ".join(parts)


KITTI_LABELS = {
    "NaN box": (lambda r: _edit_label(r, 2, _col(7, "nan")), r"0000\.txt:2: bbox:"),
    "swapped x1 and x2": (lambda r: _edit_label(r, 2, _swap_x), r"0000\.txt:2: bbox:.*x2 > x1"),
    "duplicated (frame, track)": (
        lambda r: _edit_label(r, 3, lambda _: (r / "label_02/0000.txt").read_text().split("\n")[1]),
        r"0000\.txt:3: frame: track 0 at frame 0 again \(first at line 2\)",
    ),
    "non-numeric track id": (
        lambda r: _edit_label(r, 2, _col(1, "car7")),
        r"0000\.txt:2: track_id",
    ),
    "fractional frame": (lambda r: _edit_label(r, 2, _col(0, "0.5")), r"0000\.txt:2: frame"),
    # before: a ValueError / OverflowError traceback from round()
    "NaN frame": (lambda r: _edit_label(r, 2, _col(0, "nan")), r"0000\.txt:2: frame: 'nan'"),
    "infinite track id": (lambda r: _edit_label(r, 2, _col(1, "inf")), r"0000\.txt:2: track"),
    "frame beyond the poses": (
        lambda r: _edit_label(r, 2, _col(0, "400")),
        r"0000\.txt:2: frame: 400, beyond the 40 frames",
    ),
    "non-UTF-8 bytes": (
        lambda r: (r / "label_02/0000.txt").write_bytes(
            (r / "label_02/0000.txt").read_bytes()[:200] + b"\xff\xfe garbage\n"
        ),
        r"0000\.txt:\d+: file: byte 0xff is not UTF-8",
    ),
    "pose files shorter than the labels": (
        lambda r: [
            (r / f"{d}/0000.txt").write_text(
                "\n".join((r / f"{d}/0000.txt").read_text().splitlines()[:20]) + "\n"
            )
            for d in ("poses_oxts", "poses_orbslam3")
        ],
        r"0000\.txt:\d+: frame: 2\d, beyond the 20 frames",
    ),
    "ORB poses of another length": (
        lambda r: (r / "poses_orbslam3/0000.txt").write_text(
            "\n".join((r / "poses_orbslam3/0000.txt").read_text().splitlines()[:30]) + "\n"
        ),
        r"poses_orbslam3/0000\.txt: poses: 30 lines",
    ),
    "short pose line": (
        lambda r: (r / "poses_oxts/0001.txt").write_text("1 0 0 0\n"),
        r"poses_oxts/0001\.txt:1: poses: 4 numbers",
    ),
}


@pytest.mark.parametrize("case", list(KITTI_LABELS))
def test_kitti_reader_validates_every_line(tmp_path, case):
    change, pattern = KITTI_LABELS[case]
    root = _kitti(tmp_path)
    change(root)
    with pytest.raises(DataError, match=pattern):
        read_kitti(root, KittiConfig())


def test_kitti_stray_files_are_skipped_and_a_clean_folder_reads(tmp_path):
    root = _kitti(tmp_path)
    (root / "label_02" / "._0000.txt").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    (root / "label_02" / "README.md").write_text("notes")
    recordings = read_kitti(root, KittiConfig())
    assert [r.video_id for r in recordings] == ["0000", "0001"]
    assert all(len(r.tracks) == 3 for r in recordings)


def _write_hevi(root: Path, frames: int = 40) -> None:
    video = root / "v0"
    (video / "tracks").mkdir(parents=True)
    lines = ["frame_id,speed_mps,yaw_rate_rps"] + [f"{f},8.0,0.01" for f in range(frames)]
    (video / "imu.csv").write_text("\n".join(lines) + "\n")
    ids = np.arange(frames)
    bbox = np.column_stack(
        [np.full(frames, 0.5), np.full(frames, 0.5), 0.1 + 0 * ids, 0.1 + 0 * ids]
    )
    (video / "tracks" / "000.pkl").write_bytes(pickle.dumps({"frame_id": ids, "bbox": bbox}))


HEVI = {
    "ragged boxes": {"frame_id": list(range(3)), "bbox": [[0.5, 0.5, 0.1, 0.1], [0.5, 0.5]]},
    "boxes as text": {"frame_id": list(range(3)), "bbox": [["a", "b", "c", "d"]] * 3},
    "frame ids as a dict": {"frame_id": {"a": 1}, "bbox": [[0.5, 0.5, 0.1, 0.1]]},
    "complex boxes": {"frame_id": [0], "bbox": [[0.5 + 1j, 0.5, 0.1, 0.1]]},
    "not a dict": [1, 2, 3],
    "missing bbox": {"frame_id": [0, 1]},
}


@pytest.mark.parametrize("case", list(HEVI))
def test_hevi_reader_rejects_ragged_and_mistyped_tracks(tmp_path, case):
    _write_hevi(tmp_path / "hevi")
    (tmp_path / "hevi" / "v0" / "tracks" / "000.pkl").write_bytes(pickle.dumps(HEVI[case]))
    with pytest.raises(DataError, match=r"000\.pkl: \w+:"):
        read_hevi(tmp_path / "hevi", HeviConfig())


CSV_TRACKS = {
    "duplicated (frame, track)": ("0,1,10,10,50,50\n0,1,11,11,51,51\n", r":3: frame: track 1"),
    "swapped x": ("0,1,50,10,10,50\n", r":2: bbox:.*x2 > x1"),
    "fractional frame": ("0.5,1,10,10,50,50\n", r":2: frame"),
    "NaN coordinate": ("0,1,nan,10,50,50\n", r":2: x1:"),
    "track id that cannot name a file": ("0,../x,10,10,50,50\n", r":2: track_id"),
    "negative frame after the offset": ("0,1,10,10,50,50\n", r":2: frame"),
}


@pytest.mark.parametrize("case", list(CSV_TRACKS))
def test_tracks_csv_names_the_line(tmp_path, case):
    body, pattern = CSV_TRACKS[case]
    path = tmp_path / "tracks.csv"
    path.write_text("frame,track_id,x1,y1,x2,y2\n" + body)
    offset = 1 if case == "negative frame after the offset" else 0
    with pytest.raises(DataError, match=r"tracks\.csv" + pattern):
        read_tracks_csv(path, offset)


def test_a_tracks_csv_of_normalised_boxes_is_refused_naming_the_track(tmp_path):
    """A detector's YOLO-style [0, 1] boxes read as pixels had been forecast as a car in the
    image's top-left pixel, without a word."""
    tracks, imu = tmp_path / "tracks.csv", tmp_path / "imu.csv"
    rows = [f"{f},7,0.41,0.52,{0.45 + 0.001 * f},0.58" for f in range(12)]
    tracks.write_text("frame,track_id,x1,y1,x2,y2\n" + "\n".join(rows) + "\n")
    imu.write_text("frame_id,speed_mps,yaw_rate_rps\n" + "".join(f"{f},5,0\n" for f in range(12)))
    with pytest.raises(DataError, match=r"track 7: bbox: every box of track 7 lies within"):
        recording_from_tables("v", tracks, imu, (1920, 1200), 0.1, 12)


@pytest.mark.parametrize(
    ("imu_frames", "track_frames", "offset", "says"),
    [
        (range(120), range(12), 0, r"imu\.csv: frame_id: frame 119, but the video has 12 frames"),
        (range(12), range(3, 15), 0, r"tracks\.csv: frame: frame 14, but the video has 12 frames"),
        (range(12), range(2, 14), 1, r"tracks\.csv: frame: frame 13 \(the video's 12\), but"),
    ],
    ids=["imu numbered by its 100 Hz samples", "tracks past the end", "1-based tracks"],
)
def test_tables_naming_frames_the_video_does_not_have_are_refused(
    tmp_path, imu_frames, track_frames, offset, says
):
    """An IMU log at 100 Hz numbered by its own samples, beside a 10 Hz video of 12 frames, had
    given frame f the odometry of time f / 100 s without a word; tracks past the video's end
    had been forecast from frames no one saw."""
    tracks, imu = tmp_path / "tracks.csv", tmp_path / "imu.csv"
    rows = [f"{f},7,{100 + f},200,{180 + f},260" for f in track_frames]
    tracks.write_text("frame,track_id,x1,y1,x2,y2\n" + "\n".join(rows) + "\n")
    imu.write_text("frame_id,speed_mps,yaw_rate_rps\n" + "".join(f"{f},5,0\n" for f in imu_frames))
    with pytest.raises(DataError, match=says):
        recording_from_tables("v", tracks, imu, (1920, 1200), 0.1, 12, offset)


def test_an_imu_log_shorter_than_the_video_is_read_and_said(tmp_path, caplog):
    """A log that stops early and a 5 Hz log numbered by its samples beside a 10 Hz video look
    alike (rows 0..5 of 12 frames); the first is right, so it is read, and the second named."""
    tracks, imu = tmp_path / "tracks.csv", tmp_path / "imu.csv"
    rows = [f"{f},7,{100 + f},200,{180 + f},260" for f in range(6)]
    tracks.write_text("frame,track_id,x1,y1,x2,y2\n" + "\n".join(rows) + "\n")
    imu.write_text("frame_id,speed_mps,yaw_rate_rps\n" + "".join(f"{f},5,0\n" for f in range(6)))
    with caplog.at_level("WARNING", logger="nemo_lab.data.sources.tables"):
        rec = recording_from_tables("v", tracks, imu, (320, 400), 0.1, 12)
    assert rec.frame_ids.tolist() == list(range(6))
    assert "imu.csv: rows for 6 of the video's 12 frames" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="nemo_lab.data.sources.tables"):
        recording_from_tables("v", tracks, imu, (320, 400), 0.1, 6)
    assert not caplog.text


def test_tracks_csv_keeps_the_input_track_ids_and_imu_needs_increasing_frames(tmp_path):
    path = tmp_path / "tracks.csv"
    path.write_text("frame,track_id,x1,y1,x2,y2\n0,0,1,1,5,5\n1,0,1,1,5,5\n0,17,2,2,6,6\n")
    assert [t.track_id for t in read_tracks_csv(path)] == ["0", "17"]
    imu = tmp_path / "imu.csv"
    imu.write_text("frame_id,speed_mps,yaw_rate_rps\n0,1,0\n2,1,0\n1,1,0\n")
    with pytest.raises(DataError, match=r"imu\.csv:4: frame_id: 1 after 2"):
        read_imu_csv(imu)


def test_check_recording_refuses_ids_that_are_paths_and_empty_recordings():
    rec = _recording()
    for bad in ("..", "a/b", "", ".hidden"):
        with pytest.raises(DataError, match="video_id"):
            check_recording(replace(rec, video_id=bad))
    with pytest.raises(DataError, match="track_id"):
        check_recording(replace(rec, tracks=(replace(rec.tracks[0], track_id="../../x"),)))
    with pytest.raises(DataError, match="no frames"):
        check_recording(replace(rec, frame_ids=np.zeros(0, np.int64), tracks=()))


# ---- 4. outputs that would destroy inputs --------------------------------------------------


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize("where", ["same", "inside", "parent"])
def test_kitti_conversion_refuses_an_out_that_overlaps_the_input(tmp_path, where):
    root = _kitti(tmp_path)
    before = _tree(tmp_path)
    out = {"same": root, "inside": root / "converted", "parent": tmp_path}[where]
    assert cli(["data", "kitti", f"root={root}", f"out={out}"]) == 1
    assert _tree(tmp_path) == before


def test_outputs_refuse_unrelated_non_empty_folders_and_keep_inputs(tmp_path, capsys):
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    root = _kitti(tmp_path)
    assert cli(["data", "kitti", f"root={root}", f"out={precious}"]) == 1
    assert cli(["data", "synthetic", f"out={precious}", "videos=3"]) == 1
    assert cli(["data", "render", f"out={precious}", "videos=3"]) == 1
    assert (precious / "thesis.tex").read_text() == "years of work"
    assert "non-empty folder nemo_lab did not write" in capsys.readouterr().err
    # our own earlier output may be replaced
    out = tmp_path / "converted"
    assert cli(["data", "kitti", f"root={root}", f"out={out}"]) == 0
    assert cli(["data", "kitti", f"root={root}", f"out={out}", "sequences=[1]"]) == 0
    assert [p.name for p in out.iterdir() if p.is_dir()] == ["0001"]


@pytest.mark.parametrize(
    "command",
    [
        ["bench", "quick=true", "json={bad}/bench.json"],
        ["report", "runs={tmp}", "out={bad}/report"],
        ["export", "ckpt={tmp}/run", "out={bad}/forecaster.pt"],
        ["predict", "ckpt={tmp}/run", "video=v.mp4", "tracks=t.csv", "imu=i.csv", "out={bad}/p"],
        ["data", "synthetic", "out={bad}/world", "videos=3"],
    ],
    ids=lambda c: c[0] if c[0] != "data" else c[1],
)
def test_an_output_under_a_file_is_refused_before_any_work(tmp_path, capsys, command):
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    bad = tmp_path / "notes.txt"
    args = [a.format(bad=bad, tmp=tmp_path) for a in command]
    assert cli(args) == 1
    err = capsys.readouterr().err
    assert f"{bad} is a file, not a folder" in err and "Traceback" not in err
    assert (tmp_path / "notes.txt").read_text() == "a file, not a folder"


def test_bench_refuses_a_folder_as_its_json_and_negative_threads(tmp_path, capsys):
    assert cli(["bench", "quick=true", f"json={tmp_path}"]) == 1
    assert "json: is a folder" in capsys.readouterr().err
    assert cli(["bench", "quick=true", "threads=-1"]) == 1
    assert "config: threads: -1" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("command", "says"),
    [
        (["data", "synthetic", "videos=0"], "config: videos: 0"),
        # simulated at once: Linux granted the arrays, then killed the process without a word
        (["data", "synthetic", "videos=1000000000"], "videos: 1000000000 x 18 agents x 160"),
        (["data", "render", "videos=3", "video=99"], "config: video: 99"),
        (["data", "render", "scale=0"], "config: scale: 0.0"),
        # a 2 x 1 px video: "the writer wrote nothing"; 38 x 24 px: no flow can be computed
        (["data", "render", "scale=0.001"], "config: scale: 0.001 renders 2 x 1 px frames"),
        (["data", "render", "scale=0.02"], "config: scale: 0.02 renders 38 x 24 px frames"),
    ],
)
def test_a_world_that_cannot_be_made_is_refused(tmp_path, capsys, command, says):
    assert cli([*command, f"out={tmp_path / 'out'}"]) == 1
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_running_out_of_memory_is_one_line(tmp_path, capsys, monkeypatch):
    from nemo_lab.data.synthetic import generate

    def too_big(*args, **kwargs):
        raise MemoryError("Unable to allocate 763. MiB")

    monkeypatch.setattr(generate, "write_world", too_big)
    assert cli(["data", "synthetic", f"out={tmp_path / 'w'}", "videos=3"]) == 1
    err = capsys.readouterr().err
    assert "out of memory" in err and "763. MiB" in err and "Traceback" not in err


def test_a_failed_write_names_the_file_instead_of_a_traceback(tmp_path, capsys, monkeypatch):
    from nemo_lab.data.synthetic import demo

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "demo" / "video.mp4"))

    monkeypatch.setattr(demo, "write_video_inputs", full_disk)
    assert cli(["data", "render", f"out={tmp_path / 'demo'}", "videos=3"]) == 1
    err = capsys.readouterr().err
    assert "demo/video.mp4: No space left on device" in err and "Traceback" not in err


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("classes=[]", "data.kitti.classes: none"),
        ("classes=[Bogus]", "['Bogus']: no KITTI label holds them"),
        ("smoothing_frames=0", "data.kitti.smoothing_frames: 0"),
        ("sequences=[]", "sequences: none given"),
        ("sequences=[1,1]", "sequences: [1] given twice"),  # was "File exists", a temp folder
    ],
)
def test_kitti_settings_that_would_read_nothing_are_refused(tmp_path, capsys, setting, says):
    """Before: a dataset of no track, or of unsmoothed odometry, written without a word."""
    root = _kitti(tmp_path)
    assert cli(["data", "kitti", f"root={root}", f"out={tmp_path / 'out'}", setting]) == 1
    assert says in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_kitti_text_files_saved_with_a_byte_order_mark_read_as_without(tmp_path):
    """Before: a label file saved by a Windows editor was refused ('\ufeff0' is not a number)."""
    plain = read_kitti(_kitti(tmp_path / "plain"), KittiConfig())
    root = _kitti(tmp_path / "bom")
    for name in ("label_02/0000.txt", "poses_oxts/0000.txt", "poses_orbslam3/0001.txt"):
        path = root / name
        path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes().replace(b"\n", b"\r\n"))
    marked = read_kitti(root, KittiConfig())
    for a, b in zip(plain, marked, strict=True):
        np.testing.assert_array_equal(a.ego_imu, b.ego_imu)
        np.testing.assert_array_equal(a.ego_orb, b.ego_orb)
        assert [t.track_id for t in a.tracks] == [t.track_id for t in b.tracks]
        for ta, tb in zip(a.tracks, b.tracks, strict=True):
            np.testing.assert_array_equal(ta.boxes, tb.boxes)


@pytest.mark.parametrize(
    ("setting", "says"),
    [({"dt": 0.0}, "dt: 0.0"), ({"dt": float("nan")}, "dt: nan"), ({"dt": -0.1}, "dt: -0.1")],
)
def test_a_frame_interval_or_image_size_that_is_none_is_named_as_the_setting(
    tmp_path, setting, says
):
    """Before: KITTI's dt=0 was refused as a speed of inf m/s in the first pose file, and
    HEV-I's named a video folder, not the setting."""
    with pytest.raises(DataError, match=f"data.kitti: {says}"):
        read_kitti(_kitti(tmp_path), KittiConfig(**setting))
    with pytest.raises(DataError, match=f"data.hevi: {says}"):
        read_hevi(tmp_path / "no_such_folder", HeviConfig(**setting))
    with pytest.raises(DataError, match=r"data.kitti: image_size: \[0, 375\]"):
        read_kitti(_kitti(tmp_path), KittiConfig(image_size=[0, 375]))


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("preset=bogus", "flow.dis_preset: 'bogus'"),
        ("method=bogus", "flow.method: 'bogus'"),
        ("downscale=5", "flow.downscale: 5.0"),
    ],
)
def test_from_video_refuses_flow_settings_opencv_cannot_run(tmp_path, capsys, setting, says):
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    world = WorldConfig(videos=3, min_frames=40, max_frames=40)
    inputs = write_video_inputs(world, 0, tmp_path / "demo", 0.1)
    args = [f"{k}={inputs[k]}" for k in ("video", "tracks", "imu")]
    assert cli(["data", "from-video", *args, f"out={tmp_path / 'out'}", setting]) == 1
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err


def test_from_video_refuses_to_write_over_its_inputs(tmp_path):
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    demo = tmp_path / "demo"
    inputs = write_video_inputs(WorldConfig(videos=3, min_frames=40, max_frames=40), 0, demo, 0.1)
    before = _tree(demo)
    args = [f"{k}={inputs[k]}" for k in ("video", "tracks", "imu")]
    assert cli(["data", "from-video", *args, f"out={demo}"]) == 1
    assert cli(["data", "from-video", *args, f"out={tmp_path}"]) == 1
    assert _tree(demo) == before


def test_a_frame_rate_is_given_or_declared_never_guessed(tmp_path, capsys, caplog):
    """A folder of frames declares no rate: it used to be taken as 10 frames/s, which sets the
    length of every step of the dataset; ``fps=0`` fell back to the file's own rate. A rate no
    driving camera records, given (``fps=1e9``) or declared by the file (a container's time
    base), had written a dataset of 1 ns steps; a given rate that is not the file's is logged."""
    import cv2

    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    world = WorldConfig(videos=3, min_frames=40, max_frames=40)
    frames = write_video_inputs(world, 0, tmp_path / "frames", 0.1, as_frames=True)
    video = write_video_inputs(world, 0, tmp_path / "video", 0.1)
    fast = {**video, "video": tmp_path / "fast.mp4"}
    writer = cv2.VideoWriter(str(fast["video"]), cv2.VideoWriter_fourcc(*"mp4v"), 5000, (64, 64))
    for _ in range(40):
        writer.write(np.zeros((64, 64, 3), np.uint8))
    writer.release()
    rates = "(expected a frame rate in (0.000278, 1000])"
    for inputs, extra, says in (
        (frames, [], "fps: the video does not say its frame rate (expected fps=RATE)"),
        (video, ["fps=0"], f"fps: 0.0 {rates}"),
        (video, ["fps=1e9"], f"fps: 1000000000.0 {rates}"),
        (fast, [], f"fast.mp4: fps: 5000 (the file's) {rates}"),
    ):
        args = [f"{k}={inputs[k]}" for k in ("video", "tracks", "imu")]
        assert cli(["data", "from-video", *args, f"out={tmp_path / 'out'}", *extra]) == 1
        assert says in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    args = [f"{k}={video[k]}" for k in ("video", "tracks", "imu")]
    with caplog.at_level("WARNING", logger="nemo_lab.data.frames"):
        assert cli(["data", "from-video", *args, f"out={tmp_path / 'out'}", "fps=12"]) == 0
    assert "fps=12.0 taken, the file declares 10.0" in caplog.text


def test_a_folder_of_frames_numbered_from_its_place_in_a_longer_video_is_refused(tmp_path, capsys):
    """Its tracks and IMU name frames by their place in the folder: a clip whose images are
    numbered from 5 had been read five frames off the tracks numbered by its file names."""
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    world = WorldConfig(videos=3, min_frames=40, max_frames=40)
    inputs = write_video_inputs(world, 0, tmp_path / "clip", 0.1, as_frames=True)
    for image in sorted(inputs["video"].iterdir(), reverse=True):
        image.rename(image.with_name(f"{int(image.stem) + 5:06d}{image.suffix}"))
    args = [f"{k}={inputs[k]}" for k in ("video", "tracks", "imu")]
    assert cli(["data", "from-video", *args, f"out={tmp_path / 'out'}", "fps=10"]) == 1
    assert "frames: numbered from 5 (000005.png)" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_yaw_rate_log_of_the_other_sign_is_said(tmp_path, caplog):
    """A clockwise-positive yaw rate passes every bound; in a video that turns, its boxes then
    move against it (``data/yaw_sign.py``): logged, naming the file; the right sign is not."""
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    world = WorldConfig(videos=12, min_frames=80, max_frames=80, agents_per_video=8, seed=0)
    inputs = write_video_inputs(world, 2, tmp_path / "clip", 0.1)  # a video that turns
    header, *rows = inputs["imu"].read_text().splitlines()
    negated = tmp_path / "clockwise.csv"
    flipped = [f"{f},{v},{-float(w):.5f}" for f, v, w in (r.split(",") for r in rows)]
    negated.write_text("\n".join([header, *flipped]) + "\n")
    for imu, against in ((inputs["imu"], False), (negated, True)):
        caplog.clear()
        with caplog.at_level("WARNING", logger="nemo_lab.data.yaw_sign"):
            recording_from_tables("v", inputs["tracks"], imu, (192, 120), 0.1, 80)
        said = f"{imu}: yaw_rate_rps runs against the image" in caplog.text
        assert said == against, caplog.text
    assert "correlation -0.9" in caplog.text


def test_tracks_of_a_smaller_video_are_said(tmp_path, caplog):
    """Boxes in the pixels of a video half the size lie, every one, in the top-left quarter of
    the video's image: logged; the same tracks in the video's own pixels are not."""
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    world = WorldConfig(videos=3, min_frames=40, max_frames=40)
    inputs = write_video_inputs(world, 0, tmp_path / "clip", 0.2)
    size = (384, 240)
    header, *rows = inputs["tracks"].read_text().splitlines()
    halved = tmp_path / "halved.csv"
    scaled = [
        ",".join([*r.split(",")[:2], *(f"{float(v) / 2:.2f}" for v in r.split(",")[2:])])
        for r in rows
    ]
    halved.write_text("\n".join([header, *scaled]) + "\n")
    for tracks, small in ((inputs["tracks"], False), (halved, True)):
        caplog.clear()
        with caplog.at_level("WARNING", logger="nemo_lab.data.sources.tables"):
            recording_from_tables("v", tracks, inputs["imu"], size, 0.1, 40)
        said = f"{tracks}: every box lies in the top-left quarter of the 384 x 240 video"
        assert (said in caplog.text) == small, caplog.text


def test_a_folder_numbered_from_one_must_say_how_its_tracks_number_it(tmp_path, capsys):
    """A folder numbered from 1 (MOT's img1/) may come with tracks numbered by file name or by
    place from 0: without ``frame_offset`` either had been read, one of them a frame off. Said,
    both give the dataset of the same clip numbered from 0."""
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    world = WorldConfig(videos=3, min_frames=40, max_frames=40)
    inputs = write_video_inputs(world, 0, tmp_path / "clip", 0.1, as_frames=True)
    args = [f"{k}={inputs[k]}" for k in ("video", "tracks", "imu")]
    assert cli(["data", "from-video", *args, f"out={tmp_path / 'from_0'}", "fps=10"]) == 0
    for image in sorted(inputs["video"].iterdir(), reverse=True):
        image.rename(image.with_name(f"{int(image.stem) + 1:06d}{image.suffix}"))
    header, *rows = inputs["tracks"].read_text().splitlines()
    by_name = tmp_path / "tracks_by_name.csv"
    by_name.write_text(
        "\n".join([header, *(f"{int(r.split(',')[0]) + 1},{r.split(',', 1)[1]}" for r in rows)])
        + "\n"
    )
    assert cli(["data", "from-video", *args, f"out={tmp_path / 'unsaid'}", "fps=10"]) == 1
    said = capsys.readouterr().err
    assert "frame_offset: not given, and the frames are numbered from 1 (000001.png)" in said
    assert not (tmp_path / "unsaid").exists()
    assert cli(["data", "from-video", *args, f"out={tmp_path / 'o'}", "frame_offset=-1"]) == 1
    assert "frame_offset: -1 (expected 0 or more)" in capsys.readouterr().err
    by_place = [*args, f"out={tmp_path / 'by_place'}", "fps=10", "frame_offset=0"]
    assert cli(["data", "from-video", *by_place]) == 0
    named = [*args[:1], f"tracks={by_name}", *args[2:], f"out={tmp_path / 'by_name'}", "fps=10"]
    assert cli(["data", "from-video", *named, "frame_offset=1"]) == 0

    def track_files(root):
        return {p.relative_to(root): p.read_bytes() for p in root.rglob("tracks/*")}

    expected = track_files(tmp_path / "from_0")
    assert expected
    assert track_files(tmp_path / "by_place") == expected
    assert track_files(tmp_path / "by_name") == expected


def test_dataset_ids_come_from_resolved_names_and_permissions_are_normal(tmp_path, monkeypatch):
    from nemo_lab.data.synthetic.config import WorldConfig
    from nemo_lab.data.synthetic.demo import write_video_inputs

    demo = tmp_path / "clip"
    inputs = write_video_inputs(
        WorldConfig(videos=3, min_frames=40, max_frames=40), 0, demo, 0.1, as_frames=True
    )
    monkeypatch.chdir(inputs["video"])
    (inputs["video"] / "sub").mkdir()
    csvs = [f"tracks={inputs['tracks']}", f"imu={inputs['imu']}", "fps=10"]
    for spelling, out in ((".", tmp_path / "a"), (f"{inputs['video']}/sub/..", tmp_path / "b")):
        assert cli(["data", "from-video", f"video={spelling}", *csvs, f"out={out}"]) == 0
        assert [p.name for p in out.iterdir() if p.is_dir()] == ["frames"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "clip"]
    mode = stat.S_IMODE(out.stat().st_mode)
    assert mode & 0o055 == 0o055 & ~_umask(), oct(mode)
    assert stat.S_IMODE((out / "manifest.json").stat().st_mode) & 0o044 == 0o044 & ~_umask()


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current
