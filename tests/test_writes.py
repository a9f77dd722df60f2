"""Writes never escape and never take over (issue 25, classes 2, 3 and 5): a run folder is new,
empty or one of ours; we delete only what we created; no write follows a symlink; every file,
Lightning's checkpoints included, is written beside its destination and renamed; a signal ends
a run with 128 + signal, a record and a resume command."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.core.cpus import available_cpus
from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_directory, atomic_path, atomic_write_text
from nemo_lab.core.outputs import guard_output, writable_output
from nemo_lab.core.runfolder import RunFolder
from nemo_lab.run.checkpoint import AtomicCheckpointIO
from nemo_lab.run.train import run
from tests.cli import run_nemo_lab
from tests.conftest import compose_config

SMOKE = ("debug=smoke", "logger=csv")


# ---- a run folder is new, empty or ours --------------------------------------------------------


@pytest.mark.parametrize(
    "own", ["metrics.json", "notes.txt", "data/frames.bin", ".hidden", "old.log.bak"]
)
def test_a_folder_holding_the_users_files_is_refused_and_left_alone(tmp_path, own):
    folder = tmp_path / "mine"
    (folder / own).parent.mkdir(parents=True, exist_ok=True)
    (folder / own).write_text("the user's")
    with pytest.raises(DataError, match="holds files nemo_lab did not write"):
        run(compose_config("experiment=const_vel", *SMOKE), folder)
    assert (folder / own).read_text() == "the user's"
    assert sorted(p.name for p in folder.iterdir()) == sorted([own.split("/")[0]])


def test_cli_user_error_keeps_a_users_folder_and_removes_only_a_new_one(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "keep.txt").write_text("x")
    proc = run_nemo_lab("experiment=rnn_np", *SMOKE, f"hydra.run.dir={mine}")
    assert proc.returncode == 1 and "did not write" in proc.stderr
    assert (mine / "keep.txt").read_text() == "x"
    assert [p.name for p in mine.iterdir()] == ["keep.txt"]  # not even Hydra's log
    new = tmp_path / "new"
    proc = run_nemo_lab(
        "experiment=rnn_np", *SMOKE, "data=folder", "data.root=/no/such", f"hydra.run.dir={new}"
    )
    assert proc.returncode == 1 and "no such folder" in proc.stderr
    assert not new.exists()


@pytest.mark.parametrize("multirun", [False, True], ids=["a run", "a sweep"])
def test_changing_into_the_run_folder_is_refused_before_any_folder(tmp_path, multirun):
    """With ``hydra.job.chdir=true`` a relative ``data.root`` had been looked for inside the
    run folder: 'no such folder' for a dataset that is there."""
    data = tmp_path / "world"
    assert cli(["data", "synthetic", f"out={data}", "videos=3"]) == 0
    folder = tmp_path / "run"
    where = f"hydra.sweep.dir={folder}" if multirun else f"hydra.run.dir={folder}"
    proc = run_nemo_lab(
        *(["-m"] if multirun else []),
        "experiment=rnn_np",
        *SMOKE,
        "data=folder",
        "data.root=world",
        "hydra.job.chdir=true",
        where,
        cwd=tmp_path,
    )
    assert proc.returncode == 1 and "config: hydra.job.chdir: true (expected false" in proc.stderr
    assert not folder.exists()


def test_a_sweep_that_ran_no_job_leaves_a_folder_the_next_sweep_takes(tmp_path):
    """A job's override Hydra cannot apply ends a sweep before its first job, leaving only
    Hydra's multirun.yaml; the next sweep into that folder had been refused as holding a file
    nemo_lab did not write. A user's own multirun.yaml is still refused."""
    sweep = tmp_path / "sweep"
    job = ("experiment=ego/const_vel", *SMOKE)
    proc = run_nemo_lab("-m", *job, "box.net.dropout=0.1,0.2", f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 1 and [p.name for p in sweep.iterdir()] == ["multirun.yaml"]
    proc = run_nemo_lab("-m", *job, f"hydra.sweep.dir={sweep}")
    assert proc.returncode == 0, proc.stderr
    assert (sweep / "0" / "metrics.json").is_file()
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "multirun.yaml").write_text("hydra: {mode: RUN}\n")
    proc = run_nemo_lab("-m", *job, f"hydra.sweep.dir={mine}")
    assert proc.returncode == 1 and "did not write (multirun.yaml)" in proc.stderr
    assert (mine / "multirun.yaml").read_text() == "hydra: {mode: RUN}\n"


@pytest.mark.parametrize(
    "held", [{"metrics.json": '{"mine": 1}'}, {"run.json": "{}", "app.log": "a"}]
)
def test_eval_refuses_a_folder_that_is_not_new_and_leaves_it_as_it_was(tmp_path, held):
    folder = tmp_path / "ev"
    folder.mkdir()
    for name, text in held.items():
        (folder / name).write_text(text)
    assert cli(["eval", f"ckpt={tmp_path / 'nothing'}", f"hydra.run.dir={folder}"]) == 1
    assert {p.name: p.read_text() for p in folder.iterdir()} == held


# ---- no write follows a symlink --------------------------------------------------------------


def test_the_run_lock_is_never_opened_through_a_symlink(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("do not truncate")
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / ".lock").symlink_to(target)
    with pytest.raises(DataError, match="is a symlink"):
        RunFolder(folder).lock()
    assert target.read_text() == "do not truncate"


def test_files_written_by_name_replace_a_planted_symlink_not_its_target(tmp_path):
    target = tmp_path / "model.ckpt"
    target.write_bytes(b"weights")
    planted = tmp_path / "out" / "forecast.mp4"
    planted.parent.mkdir()
    planted.symlink_to(target)
    with atomic_path(planted) as tmp:
        tmp.write_bytes(b"video")
    assert target.read_bytes() == b"weights"
    assert not planted.is_symlink() and planted.read_bytes() == b"video"
    with pytest.raises(OSError, match="wrote nothing"), atomic_path(tmp_path / "empty.mp4"):
        pass  # a writer that failed silently (OpenCV does) leaves nothing, not an empty file
    assert not (tmp_path / "empty.mp4").exists()


def test_a_file_that_cannot_be_written_is_named_as_asked_not_by_its_temporary_name():
    """The error had named ``/proc/.x.json.g4erqjx2.tmp.json``, a file the user never gave."""
    with pytest.raises(DataError, match=r"^/proc/nemo_lab_x\.json: file: cannot be written") as err:
        atomic_write_text("/proc/nemo_lab_x.json", "{}")
    assert ".tmp" not in str(err.value)


@pytest.mark.parametrize("folder", [False, True], ids=["a file", "a folder"])
def test_an_output_no_file_can_be_made_in_is_refused_before_any_work(folder):
    """Permission bits say root may write in /proc; a file made there is what tells."""
    with pytest.raises(
        DataError, match=r"^/proc/nemo_lab_x: out: /proc (takes no new file|is not)"
    ):
        writable_output("/proc/nemo_lab_x", "out", folder=folder)


@pytest.mark.parametrize("command", ["report", "predict", "export", "data synthetic"])
def test_an_empty_out_is_refused_not_taken_as_the_current_folder(
    tmp_path, monkeypatch, capsys, command
):
    """``out=`` (an unset shell variable): report had written into the current folder, data
    synthetic had tried to rename it and left a stand-in folder behind."""
    monkeypatch.chdir(tmp_path)
    args = {
        "report": ["runs=x"],
        "predict": ["ckpt=c", "video=v", "tracks=t", "imu=i"],
        "export": ["ckpt=c"],
        "data synthetic": [],
    }[command]
    assert cli([*command.split(), *args, "out="]) == 1
    assert "arguments: out: empty" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_a_folder_replaced_whole_may_not_be_the_current_one(tmp_path, monkeypatch):
    """A dataset is written beside its folder and renamed over it: ``out=.`` had renamed the
    shell's own folder away (EBUSY for a literal ".", a stale folder for its full path)."""
    monkeypatch.chdir(tmp_path)
    for out in (".", str(tmp_path), str(tmp_path.parent)):
        with pytest.raises(DataError, match="is or holds the current folder"):
            guard_output(out)
    with atomic_directory("sub") as tmp:  # a relative path: resolved before its parent is used
        (tmp / "file").write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]


def test_replacing_a_folder_never_deletes_a_sibling_named_like_its_backup(tmp_path):
    out = tmp_path / "world"
    sibling = tmp_path / ".world.old"
    sibling.mkdir()
    (sibling / "theirs").write_text("keep")
    for content in ("first", "second"):
        with atomic_directory(out) as tmp:
            (tmp / "file").write_text(content)
    assert (out / "file").read_text() == "second"
    assert (sibling / "theirs").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".world.old", "world"]


def test_tilde_in_a_setting_means_home_for_the_check_and_the_write(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    assert cli(["data", "synthetic", "out=~/world", "videos=3"]) == 0
    assert (tmp_path / "home" / "world" / "manifest.json").is_file()
    assert not (tmp_path / "~").exists()


def test_report_never_writes_into_a_run_folder_it_reads(tmp_path):
    runs = tmp_path / "runs"
    run(compose_config("experiment=const_vel", *SMOKE, "figures=true"), runs / "a")
    figure = next((runs / "a" / "figures").glob("*.png"))
    before = figure.read_bytes()
    for out in (runs / "a", runs / "a" / "figures", runs / "a" / "deeper"):
        assert cli(["report", f"runs={runs}", "allow_debug=true", f"out={out}"]) == 1
    assert figure.read_bytes() == before
    assert not (runs / "a" / "results.md").exists() and not (runs / "a" / "deeper").exists()


def test_a_second_sweep_into_a_finished_sweep_folder_is_refused(tmp_path):
    sweep = tmp_path / "sweep"
    args = ("-m", "experiment=const_vel", "seed=0,1", *SMOKE, f"hydra.sweep.dir={sweep}")
    first = run_nemo_lab(*args)
    assert first.returncode == 0, first.stderr[-2000:]
    before = {p: p.read_bytes() for p in sweep.rglob("*") if p.is_file()}
    again = run_nemo_lab(*args)
    assert again.returncode == 1 and "already holds the runs of an earlier sweep" in again.stderr
    assert {p: p.read_bytes() for p in sweep.rglob("*") if p.is_file()} == before
    assert not list(sweep.rglob("error.json"))


# ---- a killed run keeps its checkpoint ---------------------------------------------------------


def test_a_checkpoint_interrupted_while_written_leaves_the_previous_one(tmp_path, monkeypatch):
    path = tmp_path / "last.ckpt"
    writer = AtomicCheckpointIO()
    writer.save_checkpoint({"epoch": 1, "w": torch.ones(3)}, path)

    def dies_half_way(obj, handle, *args, **kwargs):
        handle.write(b"half a checkpoint")
        raise KeyboardInterrupt  # as a signal arriving mid-write

    monkeypatch.setattr(torch, "save", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        writer.save_checkpoint({"epoch": 2, "w": torch.zeros(3)}, path)
    monkeypatch.undo()
    assert torch.load(path, weights_only=True)["epoch"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]


def test_training_writes_checkpoints_through_the_atomic_writer(tmp_path):
    from nemo_lab.run.build import trainer

    cfg = compose_config("experiment=ego/rnn", *SMOKE, "logger=none")
    built, _ = trainer(cfg, tmp_path, "ego", 1, "val/ade_m")
    assert isinstance(built.strategy.checkpoint_io, AtomicCheckpointIO)


def test_a_damaged_last_checkpoint_is_named_on_resume(tmp_path):
    out = tmp_path / "run"
    run(compose_config("experiment=ego/rnn", *SMOKE), out)
    record = json.loads((out / "run.json").read_text())
    record["attempts"][-1].pop("finished")
    record["stages"] = {}
    (out / "run.json").write_text(json.dumps(record))
    (out / "checkpoints" / "ego" / "last.ckpt").write_bytes(b"")
    with pytest.raises(DataError, match=r"last\.ckpt: ckpt: not a readable checkpoint"):
        run(compose_config("experiment=ego/rnn", *SMOKE, "ckpt_path=last"), out)


# ---- signals -------------------------------------------------------------------------------------

LONG = (*SMOKE, "ego.epochs=30", "data.synthetic.videos=20")


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "nemo_lab", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _when(path_glob: Path, proc: subprocess.Popen, timeout: float = 300) -> None:
    deadline = time.time() + timeout
    while not list(path_glob.parent.glob(path_glob.name)) and time.time() < deadline:
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        time.sleep(0.05)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_ends_a_run_non_zero_with_a_record_and_a_resume_command(tmp_path, signum):
    out = tmp_path / "run"
    proc = _start("experiment=ego/rnn_e", *LONG, f"hydra.run.dir={out}")
    _when(out / "checkpoints" / "ego" / "last.ckpt", proc)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + signum, err[-2000:]
    assert f"interrupted by {name}" in err and "Traceback" not in err
    assert f"ckpt_path=last hydra.run.dir={out}" in err
    last = json.loads((out / "run.json").read_text())["attempts"][-1]
    assert last["interrupted"] == name
    assert not (out / ".lock").exists() and not (out / "metrics.json").exists()


def test_a_signal_stops_a_sweep_and_says_which_jobs_did_not_run(tmp_path):
    sweep = tmp_path / "sweep"
    proc = _start("-m", "experiment=ego/rnn_e", "seed=0,1,2", *LONG, f"hydra.sweep.dir={sweep}")
    _when(sweep / "0" / "checkpoints" / "ego" / "last.ckpt", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "1 interrupted, 2 not run of 3 jobs" in err, err[-2000:]
    assert "job 1 (not run): experiment=ego/rnn_e seed=1" in err
    assert "job 2 (not run): experiment=ego/rnn_e seed=2" in err
    assert not list(sweep.rglob("error.json"))


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the refusal on a machine without")
@pytest.mark.parametrize("command", ["train", "eval"])
def test_a_gpu_trainer_without_cuda_is_one_line_and_leaves_no_folder(tmp_path, capsys, command):
    folder = tmp_path / "run"
    args = ["+experiment=ego/rnn", "debug=smoke"] if command == "train" else ["ckpt=x"]
    assert cli([command, *args, "trainer=gpu", f"hydra.run.dir={folder}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: config: trainer.accelerator: gpu, but this machine has no")
    assert len([line for line in err if "Traceback" in line]) == 0
    assert not folder.exists()


TRAINER_SETTINGS = {
    "devices=0": (["trainer.devices=0"], "trainer: Lightning refuses it: `Trainer(devices=0)`"),
    "a strategy Lightning lacks": (["trainer.strategy=foo"], "invalid strategy name"),
    "a precision Lightning lacks": (["trainer.precision=7"], "Precision '7' is invalid"),
    "a key Lightning lacks": (["+trainer.foo=1"], "unexpected keyword argument 'foo'"),
    "more CPU processes than CPUs": (
        ["trainer=ddp", "trainer.accelerator=cpu", f"trainer.devices={available_cpus() + 1}"],
        f"trainer.devices: {available_cpus() + 1} CPU processes, but this process may use",
    ),
    "nodes nothing starts": (["trainer.num_nodes=2"], "trainer.num_nodes: 2, but nothing says"),
}


@pytest.mark.parametrize("command", ["train", "eval"])
@pytest.mark.parametrize("case", list(TRAINER_SETTINGS))
def test_trainer_settings_lightning_refuses_or_cannot_serve_are_one_line_before_any_folder(
    tmp_path, capsys, monkeypatch, command, case
):
    """Lightning's own refusals had come as tracebacks after the data was read, with a folder
    left behind; ``devices=99`` on 2 cores had started 99 processes, and ``num_nodes=2`` on one
    machine waited for the second node until killed."""
    for name in ("MASTER_ADDR", "NODE_RANK", "GROUP_RANK"):
        monkeypatch.delenv(name, raising=False)
    settings, says = TRAINER_SETTINGS[case]
    folder = tmp_path / "run"
    args = ["+experiment=ego/rnn", "debug=smoke"] if command == "train" else ["ckpt=x"]
    assert cli([command, *args, *settings, f"hydra.run.dir={folder}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: config: trainer") and says in err[-1], err[-3:]
    assert not [line for line in err if "Traceback" in line]
    assert not folder.exists()


def test_the_default_run_folder_is_the_one_checked_and_no_other_is_made(tmp_path):
    """Before the run, the folder checks resolved ``hydra.run.dir`` while Hydra had not yet
    set its global config: the experiment read as "train", so every run made an empty
    ``outputs/train/<time>/`` beside its own and checked that folder, not its own."""
    logs = tmp_path / "logs"
    assert cli(["train", "+experiment=ego/const_vel", *SMOKE, f"paths.log_dir={logs}"]) == 0
    assert [p.name for p in logs.iterdir()] == ["ego_const_vel"]
    (run,) = (logs / "ego_const_vel").iterdir()
    assert (run / "metrics.json").is_file()
