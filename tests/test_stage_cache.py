"""Shared stages: rows of one sweep with an identical ego stage train it once, and every row's
numbers are those of a sweep that trains each stage itself."""

from __future__ import annotations

import json
import subprocess

import pytest
import torch
from omegaconf import OmegaConf

from nemo_lab.core.errors import DataError
from nemo_lab.core.provenance import PACKAGE_DIR, git_revision, source_digest
from nemo_lab.report.cli import report
from nemo_lab.run.stage_cache import RECORD_FILE, Entry, StageCache, stage_key
from tests.cli import run_nemo_lab
from tests.conftest import compose_config


def _key(*overrides: str) -> str:
    return stage_key(OmegaConf.to_container(compose_config(*overrides), resolve=True), "ego")


def test_the_key_is_the_ego_stage_not_the_row():
    table1 = _key("experiment=ego/rnn_e")
    assert table1 == _key("experiment=rnn_e") == _key("experiment=rnn_ep")
    assert _key("experiment=ego/rnn_a") == _key("experiment=rnn_a") == _key("experiment=rnn_ap")
    assert table1 != _key("experiment=ego/rnn_a")
    assert table1 != _key("experiment=rnn_e", "seed=1")
    assert table1 != _key("experiment=rnn_e", "ego.epochs=3")
    assert table1 != _key("experiment=rnn_e", "data.synthetic.videos=40")
    assert table1 == _key("experiment=rnn_e", "box.epochs=3", "figures=false")


def test_the_key_follows_the_package_source_not_the_checkout(tmp_path, monkeypatch):
    """A code edit, committed or not, gives new keys; results written beside the package (what a
    sweep writes into the checkout) do not, so Table II reuses Table I's stages under one make."""
    package = tmp_path / "nemo_lab"
    (package / "conf").mkdir(parents=True)
    (package / "model.py").write_text("SIZE = 1\n")
    (package / "conf" / "train.yaml").write_text("epochs: 8\n")
    before = source_digest(package)
    (tmp_path / "results.csv").write_text("row,ade\n")
    (package / "__pycache__").mkdir()
    (package / "__pycache__" / "model.cpython-311.pyc").write_bytes(b"\0")
    (package / "notes.md").write_text("not code\n")
    assert source_digest(package) == before
    for edit in ("model.py", "conf/train.yaml"):
        original = (package / edit).read_text()
        (package / edit).write_text(original + "# edited\n")
        assert source_digest(package) != before, edit
        (package / edit).write_text(original)
    assert source_digest(package) == before
    (package / "new_module.py").write_text("")
    assert source_digest(package) != before

    key = _key("experiment=rnn_e")
    monkeypatch.setattr("nemo_lab.run.stage_cache.source_digest", lambda: "another-code")
    assert _key("experiment=rnn_e") != key
    assert source_digest() == source_digest(PACKAGE_DIR)


def test_the_recorded_revision_is_dirty_for_code_edits_only(tmp_path):
    package = tmp_path / "src" / "nemo_lab"
    package.mkdir(parents=True)
    (package / "model.py").write_text("SIZE = 1\n")
    (tmp_path / "pyproject.toml").write_text("[project]\n")
    (tmp_path / "results.csv").write_text("row,ade\n")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(tmp_path)]
    subprocess.run([*git, "init", "-q"], check=True)
    subprocess.run([*git, "add", "."], check=True)
    subprocess.run([*git, "commit", "-qm", "start"], check=True)
    clean = git_revision(package)
    assert clean is not None and not clean.endswith("-dirty")
    (tmp_path / "results.csv").write_text("row,ade\nRNN-A,0.39\n")
    assert git_revision(package) == clean
    (package / "model.py").write_text("SIZE = 2\n")
    assert git_revision(package) == clean + "-dirty"


def _sweep(folder, *extra: str, experiments: str = "ego/rnn_e,rnn_ep,rnn_e") -> list[dict]:
    proc = run_nemo_lab(
        "-m",
        f"experiment={experiments}",
        "debug=smoke",
        "logger=csv",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        f"hydra.sweep.dir={folder}",
        *extra,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = len(experiments.split(","))
    return [json.loads((folder / str(i) / "metrics.json").read_text()) for i in range(jobs)]


def test_a_shared_stage_gives_the_numbers_of_training_it_again(tmp_path):
    shared = _sweep(tmp_path / "shared")
    alone = _sweep(tmp_path / "alone", "reuse_stages=false")
    reused = [m["reused_stages"] for m in shared]
    assert sum("ego" in r for r in reused) == 2, reused  # two jobs at once: one waited
    assert all(m["reused_stages"] == {} for m in alone)
    for mine, theirs in zip(shared, alone, strict=True):
        for payload in (mine, theirs):
            for key in ("runtime_s", "reused_stages", "git_rev"):
                payload.pop(key)
        assert mine == theirs
    for source in (r["ego"] for r in reused if "ego" in r):
        assert source.startswith(str(tmp_path / "shared")), source
    row = next(i for i, r in enumerate(reused) if "ego" in r)
    assert list((tmp_path / "shared" / str(row) / "csv" / "ego").rglob("metrics.csv"))
    report([str(tmp_path / "shared")], 2, str(tmp_path / "report"), allow_debug=True)
    assert "of 2 runs loaded their ego stage" in (tmp_path / "report" / "results.md").read_text()


def test_a_later_sweep_loads_the_stages_of_an_earlier_one(tmp_path):
    """``paths.stage_dir`` (``make tables``): Table II's sweep loads Table I's ego stages."""
    stages = tmp_path / "stages"
    (table1,) = _sweep(tmp_path / "t1", f"paths.stage_dir={stages}", experiments="ego/rnn_e")
    (table2,) = _sweep(tmp_path / "t2", f"paths.stage_dir={stages}", experiments="rnn_ep")
    assert table1["reused_stages"] == {}
    assert table2["reused_stages"]["ego"] == str(tmp_path / "t1" / "0")
    assert not (tmp_path / "t1" / "stages").exists() and list(stages.glob("ego-*/stage.ckpt"))


def test_a_damaged_shared_stage_is_named_with_how_to_train_it_again(tmp_path):
    """A record that is not ours had been a TypeError, weights of another model a RuntimeError."""
    entry = tmp_path / "ego-abc"
    entry.mkdir()
    (entry / RECORD_FILE).write_text("[]")
    with pytest.raises(DataError, match=r"stage\.json: stage record: not the record .*\(remove"):
        StageCache(tmp_path).load("ego", "abc")
    other = Entry({"weight": torch.zeros(3)}, {}, "run", entry)
    with pytest.raises(DataError, match=r"stage\.ckpt: state_dict: Error.*\(remove"):
        other.load_into(torch.nn.Linear(2, 2))
