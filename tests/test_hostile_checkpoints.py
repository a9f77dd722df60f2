"""Checkpoints are data (issue 25, class 1): whatever a checkpoint's stored description names,
``eval``, ``predict`` and ``export`` build only registered nets with bounded arguments whose
shapes match the stored weights, and refuse everything else in one line, running nothing."""

from __future__ import annotations

import copy
import re
import resource
from pathlib import Path

import pytest
import torch

from nemo_lab.cli.main import main as cli
from nemo_lab.core.errors import DataError
from nemo_lab.run.checkpoint import load_task
from nemo_lab.run.train import run
from tests.conftest import compose_config

SMOKE = ("debug=smoke", "logger=csv")


@pytest.fixture(scope="module")
def final(tmp_path_factory) -> tuple[Path, dict]:
    """A finished RNN-AE smoke run's final checkpoint, and its content."""
    out = tmp_path_factory.mktemp("trained") / "run"
    run(compose_config("experiment=rnn_ae", *SMOKE), out, experiment="rnn_ae")
    path = out / "checkpoints" / "final.ckpt"
    return path, torch.load(path, weights_only=True)


def _variants(marker: Path) -> dict[str, tuple[str, object]]:
    """(key path into hyper_parameters, the value put there), each naming a callable that
    would leave ``marker`` behind if it were ever called."""
    touch = {"_target_": "os.makedirs", "name": str(marker), "exist_ok": True}
    run_it = {"_target_": "subprocess.call", "args": ["touch", str(marker)]}
    copy_it = {"_target_": "shutil.copy", "src": "/etc/hostname", "dst": str(marker)}
    return {
        "net replaced by os.makedirs": ("box_net", touch),
        "ego net replaced by subprocess.call": ("ego_net", run_it),
        "an argument that is a callable": ("box_net.image_size", copy_it),
        "a nested target in the flow size": ("box_net.flow_dim", touch),
        "optimizer naming shutil.copy": ("box_optimizer", {**copy_it, "_partial_": True}),
        "lr schedule naming subprocess.call": ("ego_lr_schedule", run_it),
        "a target inside the optimizer": (
            "ego_optimizer",
            {"_target_": "torch.optim.RMSprop", "_partial_": True, "lr": touch},
        ),
        "data config with a target": ("meta.data.kitti", touch),
        # an optimiser named by a list or a mapping: a TypeError traceback before
        "an optimizer target that is a list": ("box_optimizer._target_", ["os.makedirs"]),
        "a schedule target that is a mapping": ("ego_lr_schedule._target_", touch),
        "hydra's own call": ("box_net._target_", "hydra.utils.call"),
        "a subclass of ours by name": ("box_net._target_", "nemo_lab.models.fol.FOLNet.__init__"),
    }


def _write(content: dict, path: Path, key: str, value: object) -> Path:
    hostile = copy.deepcopy(content)
    *parents, leaf = key.split(".")
    node = hostile["hyper_parameters"]
    for part in parents:
        node = node[part]
    node[leaf] = value
    torch.save(hostile, path)
    return path


def test_stored_callables_are_refused_and_never_run(final, tmp_path):
    _, content = final
    marker = tmp_path / "marker"
    for case, (key, value) in _variants(marker).items():
        hostile = _write(content, tmp_path / "hostile.ckpt", key, value)
        with pytest.raises(DataError) as err:
            load_task(hostile)
        message = str(err.value)
        assert "hostile.ckpt" in message and "\n" not in message, case
        assert key.split(".")[0] in message, (case, message)
        assert not marker.exists(), case


@pytest.mark.parametrize("command", ["eval", "predict", "export"])
def test_every_command_that_reads_a_checkpoint_refuses_it(final, tmp_path, capsys, command):
    _, content = final
    marker = tmp_path / "marker"
    hostile = _write(
        content, tmp_path / "h.ckpt", "box_net", {"_target_": "os.makedirs", "name": str(marker)}
    )
    args = {
        "eval": ["eval", f"ckpt={hostile}", f"hydra.run.dir={tmp_path / 'ev'}"],
        "predict": [
            "predict",
            f"ckpt={hostile}",
            f"video={tmp_path}",
            f"tracks={tmp_path / 't.csv'}",
            f"imu={tmp_path / 'i.csv'}",
            f"out={tmp_path / 'p'}",
        ],
        "export": ["export", f"ckpt={hostile}", f"out={tmp_path / 'f.pt'}"],
    }[command]
    assert cli(args) == 1
    err = capsys.readouterr().err
    assert "not a registered net" in err and "Traceback" not in err
    assert not marker.exists()
    assert not (tmp_path / "ev").exists() and not (tmp_path / "f.pt").exists()


@pytest.mark.parametrize(
    ("key", "value", "says"),
    [
        ("box_net.hidden_dim", 30000, "an integer in [1, 4096]"),
        ("box_net.hidden_dim", 128, "the description needs"),
        ("ego_net.t_pred", 10**9, "an integer in [1, 1000]"),
        ("box_net.embed_dim", True, "an integer"),
        ("box_net.dropout", float("nan"), "a number in [0, 1]"),
        ("k", 10**12, "k"),
        ("meta.dt", -1.0, "meta.dt"),
        ("meta.splits", {"test": [7]}, "meta.splits.test: not video ids"),
        ("meta.splits", {"all": []}, "meta.splits.all: not a split"),
        ("box_net.head", "../../etc", "'residual' | 'offset'"),
        ("box_net.unknown_size", 5, "not an argument"),
    ],
)
def test_sizes_and_values_are_checked_before_anything_is_allocated(
    final, tmp_path, key, value, says
):
    """A description that would allocate gigabytes (or not fit its weights) is refused with
    the process's memory where it was: it is probed on the meta device first."""
    _, content = final
    hostile = _write(content, tmp_path / "big.ckpt", key, value)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(DataError, match=re.escape(says)):
        load_task(hostile)
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 200


def test_the_real_checkpoint_still_loads_and_forecasts(final):
    path, content = final
    task, meta = load_task(path)
    assert meta["experiment"] == "rnn_ae"
    stored = content["hyper_parameters"]["box_net"]
    assert task.box.decoder.cell.hidden_size == stored["hidden_dim"] * (
        2 if stored["flow_dim"] else 1
    )
    assert task.hparams.box_optimizer is None  # training-only settings are not rebuilt
    state = task.state_dict()
    assert all(torch.equal(state[k], v) for k, v in content["state_dict"].items())


@pytest.mark.parametrize("experiment", ["ridge", "const_vel", "ego/ridge", "ego/const_vel"])
def test_a_baseline_run_under_a_profile_loads_back(tmp_path, experiment):
    """``profile=kitti`` sets the learned rows' optimiser and schedule; a baseline neither trains
    nor stores them, so its checkpoint reads back (it had stored settings that name nothing and
    was refused by ``eval``, ``predict`` and ``export``)."""
    out = tmp_path / "run"
    run(
        compose_config(f"experiment={experiment}", "profile=kitti", *SMOKE),
        out,
        experiment=experiment,
    )
    task, meta = load_task(out / "checkpoints" / "final.ckpt")
    assert meta["experiment"] == experiment
    assert not task.trains


def test_a_learned_row_keeps_its_training_settings(final):
    _, content = final
    stored = content["hyper_parameters"]
    assert stored["box_optimizer"]["_target_"].startswith("torch.optim.")
    assert stored["ego_optimizer"]["_target_"].startswith("torch.optim.")


@pytest.mark.parametrize("value", [float("nan"), float("inf")], ids=["nan", "inf"])
@pytest.mark.parametrize("which", ["weight", "bias or buffer"])
def test_a_checkpoint_holding_values_that_are_not_finite_is_refused(final, tmp_path, value, which):
    """Before: evaluated to NaN metrics (written into metrics.json) without a word."""
    _, content = final
    hostile = copy.deepcopy(content)
    tensors = hostile["state_dict"]
    key = next(
        k
        for k, v in tensors.items()
        if v.is_floating_point() and (k.endswith("weight") == (which == "weight"))
    )
    tensors[key].view(-1)[0] = value
    path = tmp_path / "bad.ckpt"
    torch.save(hostile, path)
    with pytest.raises(DataError, match=rf"state_dict\.{re.escape(key)}: holds NaN or infinite"):
        load_task(path)


@pytest.mark.parametrize("fact", ["t_obs", "t_pred", "dt", "image_size", "odometry"])
def test_a_checkpoint_that_does_not_say_its_geometry_is_refused(final, tmp_path, fact):
    """Before: a ``meta`` without its frame interval, past, horizon or odometry was read as
    0.1 s, 10 + 20 frames and the IMU (``predict`` and ``export`` took those defaults, ``eval``
    skipped its checks), whatever the model had been trained on."""
    _, content = final
    hostile = copy.deepcopy(content)
    hostile["hyper_parameters"]["meta"].pop(fact)
    path = tmp_path / "silent.ckpt"
    torch.save(hostile, path)
    with pytest.raises(DataError, match=rf"silent\.ckpt: hyper_parameters\.meta\.{fact}: missing"):
        load_task(path)


@pytest.mark.parametrize(
    "argument",
    ["box_net.head", "box_net.inputs", "ego_net.nll_beta", "predictive_first", "detach_prior"],
)
def test_a_checkpoint_that_does_not_state_an_argument_is_refused(final, tmp_path, argument):
    """Before: a net or task argument absent from the file took today's default (the box net's
    ``head``, whose residual and offset weights have the same shapes, was rebuilt as residual
    whatever it had been trained as), and the model was scored without a word."""
    hostile = copy.deepcopy(final[1])
    *parents, leaf = argument.split(".")
    node = hostile["hyper_parameters"]
    for part in parents:
        node = node[part]
    node.pop(leaf)
    torch.save(hostile, tmp_path / "older.ckpt")
    says = rf"older\.ckpt: hyper_parameters\.{re.escape(argument)}: missing .*every argument"
    with pytest.raises(DataError, match=says):
        load_task(tmp_path / "older.ckpt")


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("meta.t_pred", 30),  # the nets decode 20 steps
        ("ego_net.t_pred", 30),  # its weights fit any horizon
        ("meta.image_size", [1242, 375]),  # the box net was trained in 1920 x 1200 px
    ],
)
def test_a_checkpoint_whose_nets_and_meta_disagree_is_refused(final, tmp_path, key, value):
    """``predict`` reads the past and the frame geometry from ``meta``, the nets decode their
    own horizon: a file whose two say different things has no one model to read."""
    path = _write(final[1], tmp_path / "torn.ckpt", key, value)
    net = r"torn\.ckpt: hyper_parameters\.(box_net|ego_net)\."
    with pytest.raises(DataError, match=net + r".*the hyper_parameters\.meta\."):
        load_task(path)
