"""Readers bound what they build, silent wrong results are refused, and what remains a user
error is one true line (issue 25, classes 6, 7 and 8). Each class with several variants."""

from __future__ import annotations

import json
import os
import pickle
import re
import struct
import subprocess
import sys
import tracemalloc
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.files import read_json
from nemo_lab.core.tables import check_yaml_text, csv_rows, read_yaml
from nemo_lab.data.frames import frame_files, read_frames
from nemo_lab.data.sources.arrays import load_npz
from nemo_lab.data.sources.kitti import KittiConfig, read_kitti
from nemo_lab.data.sources.kitti_motion import read_pose_file
from nemo_lab.data.sources.safe_pickle import load_restricted_pickle
from nemo_lab.data.sources.store import read_dataset, write_dataset
from nemo_lab.data.sources.tables import read_imu_csv, read_tracks_csv
from tests.cli import run_nemo_lab
from tests.kitti_fixtures import write_derived, write_official, write_pose_lines

ALIAS_BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
    f"*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
    f"*{chr(97 + i)}]\n"
    for i in range(8)
)


def _child(code: str, timeout: int = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout
    )


# ---- 6. bounded readers: what is built from an input, not only its bytes -------------------


def test_yaml_alias_bombs_are_refused_before_anything_is_built(tmp_path):
    assert len(ALIAS_BOMB) < 600
    with pytest.raises(DataError, match="aliases expand to more than"):
        check_yaml_text(ALIAS_BOMB, "bomb.yaml", "config")
    path = tmp_path / "config.yaml"
    path.write_text(ALIAS_BOMB)
    with pytest.raises(DataError, match=r"config\.yaml: config: its aliases"):
        read_yaml(path, "config")
    self_ref = "a: &a [*a]\n"
    with pytest.raises(DataError):
        check_yaml_text(self_ref, "loop.yaml", "config")
    assert read_yaml(_write(tmp_path / "ok.yaml", "x: &v 1\ny: *v\n"), "config") == {"x": 1, "y": 1}


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_report_refuses_a_run_config_that_is_an_alias_bomb(tmp_path):
    run = tmp_path / "runs" / "r"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text(ALIAS_BOMB)
    (run / "metrics.json").write_text('{"k": 10}')
    proc = _child(
        "from nemo_lab.cli.main import main\n"
        f"raise SystemExit(main(['report', 'runs={tmp_path / 'runs'}', 'out={tmp_path / 'o'}']))"
    )
    assert proc.returncode == 1 and "aliases expand" in proc.stderr, proc.stderr[-1000:]


def test_a_user_config_dir_with_an_alias_bomb_is_refused_in_one_line(tmp_path):
    folder = tmp_path / "conf" / "experiment"
    folder.mkdir(parents=True)
    (folder / "bomb.yaml").write_text("# @package _global_\n" + ALIAS_BOMB)
    proc = run_nemo_lab("--config-dir", str(tmp_path / "conf"), "experiment=bomb", timeout=60)
    assert proc.returncode == 1 and "bomb.yaml: config: its aliases" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_replay_reads_logs_through_the_bounded_reader(tmp_path, monkeypatch):
    from nemo_lab.run import replay

    log = tmp_path / "metrics.csv"
    os.mkfifo(log)
    with pytest.raises(DataError, match="is a FIFO"):
        replay._rows(log, ("epoch",))
    log.unlink()
    log.symlink_to("/dev/zero")
    with pytest.raises(DataError, match="character device"):
        replay._rows(log, ("epoch",))
    log.unlink()
    log.write_text("epoch,val/ade_px\n" + "0,1.0\n" * 1000)
    monkeypatch.setattr(replay, "MAX_LOG_BYTES", 1000)
    with pytest.raises(DataError, match="at most 1000 bytes"):
        replay._rows(log, ("epoch",))


def test_pickles_of_shared_references_are_refused_before_they_expand(tmp_path):
    values = [1.0, 2.0]
    for _ in range(40):
        values = [values, values]  # 2**41 values described in ~300 bytes
    path = tmp_path / "bomb.pkl"
    path.write_bytes(pickle.dumps({"bbox": values}, protocol=2))
    assert path.stat().st_size < 1000
    tracemalloc.start()
    with pytest.raises(DataError, match="shared references describe"):
        load_restricted_pickle(path, 1 << 20)
    assert tracemalloc.get_traced_memory()[1] < 50 << 20
    tracemalloc.stop()
    shared = {"flow": [np.zeros((5, 5, 2))] * 30}  # a real file may share a little
    path.write_bytes(pickle.dumps(shared, protocol=2))
    assert len(load_restricted_pickle(path, 1 << 20)["flow"]) == 30


def _png(path: Path, width: int, height: int) -> Path:
    """A PNG header declaring ``width`` x ``height`` grey pixels, with a tiny IDAT."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = lambda kind, data: (  # noqa: E731
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    )
    idat = zlib.compress(b"\x00" * (width + 1) * 4)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat))
    return path


def test_a_frame_declaring_huge_dimensions_is_refused_before_decoding(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    _png(frames / "000000.png", 20000, 20000)
    tracemalloc.start()
    with pytest.raises(DataError, match="20000 x 20000 px"):
        next(read_frames(frames))
    assert tracemalloc.get_traced_memory()[1] < 50 << 20
    tracemalloc.stop()


def test_a_big_tracks_csv_is_held_as_numbers_not_as_strings(tmp_path):
    rows = 100_000
    path = tmp_path / "tracks.csv"
    lines = [f"{i // 50},{i % 50},10.5,20.25,30.5,40.75" for i in range(rows)]
    path.write_text("frame,track_id,x1,y1,x2,y2\n" + "\n".join(lines) + "\n")
    size = path.stat().st_size
    tracemalloc.start()
    tracks = read_tracks_csv(path)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert len(tracks) == 50 and sum(len(t) for t in tracks) == rows
    assert peak < 8 * size, f"{peak / size:.1f} x the file"


# ---- 7. silent wrong results are refused ----------------------------------------------------


def test_frames_are_taken_by_their_number_and_a_missing_one_is_named(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    for n in range(12):
        _png(folder / f"{n}.png", 8, 4)
    assert [p.stem for p in frame_files(folder)] == [str(n) for n in range(12)]
    (folder / "7.png").unlink()
    with pytest.raises(DataError, match="frame 7 missing"):
        frame_files(folder)
    _png(folder / "7.png", 8, 4)
    _png(folder / "frame_x.png", 8, 4)
    with pytest.raises(DataError, match="not named by its frame number"):
        frame_files(folder)
    (folder / "frame_x.png").unlink()
    (folder / "0.png").unlink()  # numbered from 1, as MOT's img1/
    assert [p.stem for p in frame_files(folder)] == [str(n) for n in range(1, 12)]
    for n in range(1, 5):  # a clip numbered by its place in a longer video
        (folder / f"{n}.png").unlink()
    with pytest.raises(DataError, match=r"frames: numbered from 5 \(5\.png\)"):
        frame_files(folder)


@pytest.fixture()
def kitti_images(tmp_path):
    root = write_official(tmp_path / "kitti", {0: 35}, images=True)
    return root, root / "training" / "image_02" / "0000"


def test_kitti_frames_of_another_size_than_the_calibration_are_refused(kitti_images, tmp_path):
    import cv2

    root, images = kitti_images
    for path in images.iterdir():
        frame = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(path), cv2.resize(frame, (621, 188)))  # half size, labels full size
    with pytest.raises(DataError, match=r"621 x 188 px, but calib/0000\.txt puts the principal"):
        read_kitti(root, KittiConfig(), cache_dir=tmp_path / "cache")


def test_kitti_images_missing_a_frame_or_changed_in_place(kitti_images, tmp_path):
    import cv2

    root, images = kitti_images
    cache = tmp_path / "cache"
    first = read_kitti(root, KittiConfig(), cache_dir=cache)[0]
    frame = cv2.imread(str(images / "000020.png"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(images / "000020.png"), 255 - frame)  # same name, same size, new content
    again = read_kitti(root, KittiConfig(), cache_dir=cache)[0]
    assert any(
        not np.array_equal(a.flow, b.flow) for a, b in zip(first.tracks, again.tracks, strict=True)
    )
    (images / "000034.png").unlink()
    with pytest.raises(DataError, match=r"images 0\.\.33"):
        read_kitti(root, KittiConfig(), cache_dir=cache)
    (images / "000012.png").unlink()
    with pytest.raises(DataError, match="frame 12 missing"):
        read_kitti(root, KittiConfig(), cache_dir=cache)


@pytest.mark.parametrize(
    ("column", "value", "says"),
    [(1, 368.0, "lon: 368"), (5, 1e30, "yaw: 1e+30"), (0, 95.0, "lat: 95")],
)
def test_oxts_rows_no_gps_could_give_are_named(tmp_path, column, value, says):
    root = write_official(tmp_path / "kitti", {0: 35})
    path = root / "training" / "oxts" / "0000.txt"
    rows = [line.split() for line in path.read_text().splitlines()]
    rows[12][column] = repr(value)
    path.write_text("\n".join(" ".join(r) for r in rows) + "\n")
    with pytest.raises(DataError, match=r"0000\.txt:13: " + re.escape(says)):
        read_kitti(root, KittiConfig(images=False))


def test_a_gps_jump_is_refused_as_an_impossible_speed(tmp_path):
    root = write_official(tmp_path / "kitti", {0: 35})
    path = root / "training" / "oxts" / "0000.txt"
    rows = [line.split() for line in path.read_text().splitlines()]
    rows[20][0] = repr(float(rows[20][0]) + 0.01)  # 1 km north in a tenth of a second
    path.write_text("\n".join(" ".join(r) for r in rows) + "\n")
    with pytest.raises(DataError, match=r"0000\.txt: speed: .* m/s at frame 20"):
        read_kitti(root, KittiConfig(images=False))


# A pose's R as a corrupted, scaled or mirrored file gives it: yaw from atan2 of such a matrix
# is a number, and the ORB motion inverts it (a zero matrix: LinAlgError), so each is named.
_NOT_ROTATIONS = {
    "zero": lambda r: np.zeros((3, 3)),
    "scaled": lambda r: 2.0 * r,
    "mirrored": lambda r: r @ np.diag([1.0, -1.0, 1.0]),
}


@pytest.mark.parametrize("folder", ["poses_oxts", "poses_orbslam3"])
@pytest.mark.parametrize("damage", sorted(_NOT_ROTATIONS))
def test_a_pose_whose_matrix_is_no_rotation_is_named_by_line(tmp_path, folder, damage):
    root = write_derived(tmp_path / "kitti", {0: 35})
    path = root / folder / "0000.txt"
    poses = read_pose_file(path)
    poses[12, :3, :3] = _NOT_ROTATIONS[damage](poses[12, :3, :3])
    write_pose_lines(path, poses)
    with pytest.raises(DataError, match=r"0000\.txt:13: poses: R = .* is not a rotation"):
        read_kitti(root, KittiConfig(images=False))


def test_odometry_smoothed_over_more_than_a_sequence_is_refused(tmp_path):
    """Such a mean is one number for the whole drive: no motion left to forecast."""
    root = write_derived(tmp_path / "kitti", {0: 35})
    read_kitti(root, KittiConfig(images=False, smoothing_frames=35))
    with pytest.raises(ConfigError, match=r"smoothing_frames: 36 frames, more than sequence 0000"):
        read_kitti(root, KittiConfig(images=False, smoothing_frames=36))


def _dataset(tmp_path: Path) -> Path:
    from tests.test_hostile_data import _recording

    return write_dataset(tmp_path / "ds", [_recording()])


def test_a_track_given_twice_or_an_unlistable_tracks_folder_is_refused(tmp_path, monkeypatch):
    root = _dataset(tmp_path)
    tracks = root / "v0" / "tracks"
    npz = next(tracks.glob("*.npz"))
    data = dict(np.load(npz))
    (tracks / f"{npz.stem}.pkl").write_bytes(pickle.dumps(data, protocol=4))
    with pytest.raises(DataError, match=f"track {npz.stem} as both .npz and .pkl"):
        read_dataset(root)
    (tracks / f"{npz.stem}.pkl").unlink()
    real = os.scandir

    def denied(path):
        if Path(path) == tracks:
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", denied)
    with pytest.raises(DataError, match=r"tracks: tracks: cannot be listed \(Permission denied\)"):
        read_dataset(root)


def test_predict_refuses_a_frame_rate_the_model_was_not_trained_at(tmp_path, capsys):
    from nemo_lab.data.synthetic.demo import write_video_inputs
    from nemo_lab.run.train import run
    from tests.conftest import compose_config
    from tests.test_video import VIDEO_WORLD

    trained = tmp_path / "run"
    run(compose_config("experiment=rnn_np", "debug=smoke", "logger=none"), trained)
    inputs = write_video_inputs(VIDEO_WORLD, 0, tmp_path / "video", 0.25)
    args = [f"{k}={inputs[k]}" for k in ("video", "tracks", "imu")]
    assert cli(["predict", f"ckpt={trained}", *args, "fps=30", f"out={tmp_path / 'p'}"]) == 1
    assert "30 frames/s" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


# ---- 8. one true line instead of a traceback ------------------------------------------------


def _npz(tmp_path: Path) -> bytes:
    path = tmp_path / "a.npz"
    np.savez_compressed(path, x=np.arange(1000.0))
    return path.read_bytes()


def _patched(data: bytes, local: tuple[int, bytes], central: tuple[int, bytes]) -> bytes:
    out = bytearray(data)
    for signature, (offset, value) in ((b"PK\x03\x04", local), (b"PK\x01\x02", central)):
        at = out.find(signature) + offset
        out[at : at + len(value)] = value
    return bytes(out)


@pytest.mark.parametrize("case", ["unknown compression", "encrypted", "broken deflate"])
def test_zip_members_that_cannot_be_read_are_named(tmp_path, case):
    data = _npz(tmp_path)
    if case == "unknown compression":
        data = _patched(data, (8, struct.pack("<H", 99)), (10, struct.pack("<H", 99)))
    elif case == "encrypted":
        flags = struct.pack("<H", 1)
        data = _patched(data, (6, flags), (8, flags))
    else:
        data = bytearray(data)
        data[200:260] = b"\xff" * 60
    path = tmp_path / "b.npz"
    path.write_bytes(bytes(data))
    with pytest.raises(DataError, match=r"b\.npz: file: "):
        load_npz(path, {"x": 2000}, 1 << 20)
    assert zipfile.is_zipfile(path) or case == "broken deflate"


def test_deeply_nested_json_is_one_line(tmp_path):
    path = tmp_path / "metrics.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DataError, match="nested too deeply"):
        read_json(path, limit=1 << 20)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ('a,b\n1,"unclosed\n2,3\n', "not CSV"),
        ("a,b\n1," + "x" * 200_000 + "\n", "not CSV"),
        ("a,b\n1," + "y" * 5000 + "\n", "a field of 5000 characters"),
    ],
)
def test_csv_that_cannot_be_parsed_names_the_line(tmp_path, text, says):
    path = tmp_path / "t.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=says):
        list(csv_rows(path, "csv")[1])


def test_a_byte_order_mark_in_a_csv_header_is_read(tmp_path):
    path = tmp_path / "imu.csv"
    path.write_bytes(b"\xef\xbb\xbfframe_id,speed_mps,yaw_rate_rps\r\n0,1.5,0.01\r\n1,1.6,0.02\r\n")
    frames, values = read_imu_csv(path)
    assert frames.tolist() == [0, 1] and values[1].tolist() == [1.6, 0.02]


@pytest.mark.parametrize("where", ["hydra.run.dir=/proc/nemo_lab_run", "NEMO_LAB_CACHE=/proc/x"])
def test_hydra_apps_turn_system_errors_into_one_line(tmp_path, where):
    env = dict(os.environ)
    args = [sys.executable, "-m", "nemo_lab", "experiment=const_vel", "debug=smoke"]
    if where.startswith("NEMO_LAB_CACHE"):
        env["NEMO_LAB_CACHE"] = where.split("=", 1)[1]
        args.append(f"hydra.run.dir={tmp_path / 'run'}")
    else:
        args.append(where)
    proc = subprocess.run(args, capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 1, proc.stderr[-2000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "/proc/" in errors[0] and "Traceback" not in proc.stderr


def test_torch_allocation_failures_are_one_line(tmp_path, capsys, monkeypatch):
    from nemo_lab.data.synthetic import generate

    def too_big(*args, **kwargs):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:121] DefaultCPUAllocator: not enough")

    monkeypatch.setattr(generate, "write_world", too_big)
    assert cli(["data", "synthetic", f"out={tmp_path / 'w'}", "videos=3"]) == 1
    err = capsys.readouterr().err
    assert "out of memory" in err and "Traceback" not in err


# A number a run cannot write: not finite, or outside what the metric can be (a negative
# distance, an overlap or coverage above 1, a K below 1), so never a row to average.
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("box.ade_px", "NaN"),
        ("box.ade_px", "1e308"),
        ("box.ade_px", "-Infinity"),
        ("box.ade_px", "-5.0"),
        ("box.fiou_top1", "7.0"),
        ("box.coverage_1sigma", "1.5"),
        ("box.per_video.v0.miss_rate", "2.0"),
        ("k", "0"),
    ],
)
def test_report_names_a_metric_that_is_not_a_number_we_write(tmp_path, capsys, field, value):
    run = tmp_path / "runs" / "r"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("task_name: rnn_ae\nseed: 0\n")
    box = {"ade_px": 1.0, "fiou_top1": 0.5, "coverage_1sigma": 0.4, "nll": -3.0}
    box["per_video"] = {"v0": {"windows": 3, "miss_rate": 0.5}}
    metrics = {"experiment": "rnn_ae", "seed": 0, "k": 10, "data": {}, "box": box}
    *parents, key = field.split(".")
    node = metrics
    for part in parents:
        node = node[part]
    node[key] = "VALUE"
    (run / "metrics.json").write_text(json.dumps(metrics).replace('"VALUE"', value))
    assert cli(["report", f"runs={tmp_path / 'runs'}", f"out={tmp_path / 'o'}"]) == 1
    assert f"{field}: " in capsys.readouterr().err


def test_messages_say_what_is_true(tmp_path, capsys, monkeypatch):
    existing = tmp_path / "bench.json"
    existing.write_text("{}")
    from nemo_lab.core.outputs import writable_output

    assert writable_output(existing, "json", folder=False) == existing.resolve()
    empty = tmp_path / "empty.pkl"
    empty.write_bytes(pickle.dumps({"bbox": np.zeros((0, 4))}, protocol=2))
    assert load_restricted_pickle(empty, 1 << 20)["bbox"].shape == (0, 4)
    import torch

    class Runs:
        def __reduce__(self):
            return (os.system, ("true",))

    bad = tmp_path / "bad.ckpt"
    torch.save({"x": Runs()}, bad)
    assert cli(["export", f"ckpt={bad}", f"out={tmp_path / 'f.pt'}"]) == 1
    err = capsys.readouterr().err
    assert "weights_only" not in err and "posix.system" in err
