"""Checkpoints: read safely, rebuild the task they describe, find a run folder's final one.

A checkpoint is data. It is only ever a local regular file (an ``http://`` address, a FIFO or a
device is refused), of bounded size, loaded with ``torch.load(weights_only=True)`` (tensors and
plain containers). Tasks store their full description as hyper-parameters
(``save_hyperparameters``), so ``load_task`` needs no run folder and no training code; what the
description then builds is checked first (``checked_description``): nets only from the
registry's allow-list, arguments of their type and within bounds, shapes equal to the stored
weights' (probed on the ``meta`` device, so a description cannot make us allocate), and no
optimiser or any other ``_target_`` of the file is ever built.
"""

from __future__ import annotations

import io
import logging
import re
from pathlib import Path
from typing import Annotated, Any, Literal

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nemo_lab.core.arguments import Bounds, checked_arguments
from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write, read_bytes
from nemo_lab.core.runfolder import CHECKPOINTS
from nemo_lab.data.config import DataConfig
from nemo_lab.data.recording import FRAME_INTERVAL_S
from nemo_lab.data.splits import SPLITS
from nemo_lab.models.registry import Pixels, Steps, check_description

log = logging.getLogger(__name__)
MAX_CHECKPOINT_BYTES = 4 << 30  # the paper profile's checkpoints are tens of MB
FINAL_CHECKPOINT = "final.ckpt"  # a run's final, calibrated models (what eval/predict/export use)


def local_path(given: str | Path) -> Path:
    """``given`` as a local path; an address (``http://``, ``s3://``, ``file://``) is refused,
    so nothing is ever fetched and unpickled from elsewhere."""
    text = str(given)
    if "://" in text:
        raise DataError(text, "ckpt", "is an address, not a local file", "a local .ckpt file")
    return Path(text)


def _why(err: Exception) -> str:
    """What is wrong with an unreadable checkpoint, in our words: torch's advice to load it
    with ``weights_only=False`` (running whatever it names) is never passed on."""
    text = str(err)
    named = re.search(r"unsupported GLOBAL ([\w.]+)", text)
    if named:
        return f"it names {named.group(1)}: a file of ours holds only tensors and plain data"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    lines = [line for line in lines if "weights_only" not in line and "torch.load" not in line]
    return lines[0][:200] if lines else type(err).__name__


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The content of a checkpoint file, checked to be one of ours."""
    path = local_path(path)
    payload = read_bytes(path, MAX_CHECKPOINT_BYTES, "ckpt")
    try:
        content = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as err:  # a corrupt file can make the unpickler raise almost anything
        raise DataError(
            str(path), "ckpt", f"not a readable checkpoint ({_why(err)})", "a nemo_lab .ckpt"
        ) from err
    if not isinstance(content, dict):
        raise DataError(str(path), "ckpt", f"holds a {type(content).__name__}", "a nemo_lab .ckpt")
    for key in ("state_dict", "hyper_parameters"):
        if key not in content:
            raise DataError(str(path), key, "missing", "a checkpoint written by nemo_lab training")
    hparams = content["hyper_parameters"]
    if not isinstance(hparams, dict) or not (
        {"net"} <= set(hparams) or {"box_net"} <= set(hparams)
    ):
        raise DataError(str(path), "hyper_parameters", "not a nemo_lab task", "an EgoTask/BoxTask")
    weights = content["state_dict"]
    if not isinstance(weights, dict):
        raise DataError(str(path), "state_dict", f"a {type(weights).__name__}", "a dict of tensors")
    for key, value in weights.items():  # training stops at a loss that is not finite
        if torch.is_tensor(value) and value.is_floating_point() and not torch.isfinite(value).all():
            raise DataError(
                str(path), f"state_dict.{key}", "holds NaN or infinite values", "finite weights"
            )
    return content


def checkpoint_stage(content: dict[str, Any]) -> str:
    """The stage that wrote a checkpoint: ``ego``, ``box`` or ``joint``."""
    hparams = content["hyper_parameters"]
    if "box_net" in hparams:
        return "joint" if hparams.get("ego_net") else "box"
    return "ego"


def final_checkpoint(path: str | Path) -> Path:
    """A checkpoint file as given, or a run folder's final model, ``checkpoints/final.ckpt``
    (the trained, calibrated task). A folder without one (a run that did not finish) is
    refused: its stages' checkpoints were taken before calibration, and a half-trained stage's
    best had been scored in its place without a word."""
    path = local_path(path)
    if not path.is_dir():
        return path
    if (path / CHECKPOINTS / FINAL_CHECKPOINT).is_file():
        return path / CHECKPOINTS / FINAL_CHECKPOINT
    left = sorted(str(p.relative_to(path)) for p in (path / CHECKPOINTS).glob("*/*.ckpt"))
    problem = f"no {CHECKPOINTS}/{FINAL_CHECKPOINT}: not a finished run"
    if left:
        problem += f" (its stages left {', '.join(left[:3])}{', ...' if len(left) > 3 else ''})"
    raise DataError(
        str(path),
        "ckpt",
        problem,
        "a finished run (resume it with ckpt_path=last), or a stage's file as ckpt=FILE to "
        "score its weights uncalibrated",
    )


# Each task's nets: hyper-parameter -> the prefix of its weights in the task's state dict.
_NETS = {"ego": {"net": "model."}, "box": {"box_net": "box.", "ego_net": "ego."}}
# What an inference never builds (it does not train): dropped from a stored description.
_TRAINING_ONLY = (
    "optimizer",
    "lr_schedule",
    "box_optimizer",
    "box_lr_schedule",
    "ego_optimizer",
    "ego_lr_schedule",
)


def _meta_schema(
    t_obs: Steps,
    t_pred: Steps,
    dt: Annotated[float, Bounds(*FRAME_INTERVAL_S)],
    image_size: tuple[Pixels, Pixels],
    odometry: Literal["imu", "orb"],
    experiment: str | None = None,
    seed: int | None = None,
    config_hash: str | None = None,
    data: dict | None = None,
    splits: dict | None = None,
) -> None:
    """What a task's ``meta`` record may hold (``run.build.meta`` writes it). The model's past,
    horizon, frame interval, image geometry and odometry have no default: a file that does not
    say them would be read at 10 Hz, 10 + 20 frames, from the IMU, whatever it was trained on."""


# The facts a net states of itself that its task's ``meta`` states too.
_SHARED_FACTS = ("t_obs", "t_pred", "image_size")


def _check_facts_agree(meta: dict[str, Any], nets: dict[str, Any], source: str) -> None:
    """Each net's past, horizon and image size are its task's ``meta`` ones: ``predict`` reads
    the past and the frame geometry from ``meta``, the net decodes its own horizon."""
    for name, node in nets.items():
        for fact in _SHARED_FACTS:
            if isinstance(node, dict) and fact in node and _plain(node[fact]) != _plain(meta[fact]):
                raise DataError(
                    source,
                    f"hyper_parameters.{name}.{fact}",
                    f"{node[fact]}",
                    f"{meta[fact]}, the hyper_parameters.meta.{fact} of the same model",
                )


def _plain(value: Any) -> Any:
    """A tuple or list as a list (a description's sizes are stored either way), else as is."""
    return list(value) if isinstance(value, (list, tuple)) else value


def _training_targets() -> dict[str, set[str]]:
    """The ``_target_``s our training settings use: torch's optimisers, our lr schedules."""
    optimisers = {
        f"torch.optim.{name}"
        for name, obj in vars(torch.optim).items()
        if isinstance(obj, type) and issubclass(obj, torch.optim.Optimizer)
    }
    return {"optimizer": optimisers, "lr_schedule": {"nemo_lab.lit.schedules.StepDecay"}}


def _check_training_setting(name: str, node: Any, source: str) -> None:
    """A stored optimiser or schedule setting is never built at inference; one that names
    anything but ours was not written by our training, and the file is refused."""
    if node is None:
        return
    kind = "optimizer" if name.endswith("optimizer") else "lr_schedule"
    allowed = _training_targets()[kind]
    named = node.get("_target_") if isinstance(node, dict) else None
    target = named if isinstance(named, str) else None  # a list or dict names no class
    nested = [k for k, v in node.items() if isinstance(v, dict | list)] if target else []
    if target not in allowed or nested:
        shown = repr(named)[:80] if target not in allowed else f"a nested setting {nested[0]!r}"
        wanted = "a torch.optim optimiser" if kind == "optimizer" else "nemo_lab's StepDecay"
        raise DataError(source, f"hyper_parameters.{name}", shown, wanted)


def checked_description(cls: type, content: dict[str, Any], source: str) -> dict[str, Any]:
    """The hyper-parameters of a checkpoint as arguments of ``cls`` (``EgoTask``/``BoxTask``),
    every value checked: nets only from the registry with bounded arguments whose shapes match
    the stored weights (``models.registry.check_description``), the training-only optimiser
    settings dropped, ``meta`` of its schema. Nothing named in the file is imported or run."""
    hparams = content["hyper_parameters"]
    nets = _NETS["ego" if checkpoint_stage(content) == "ego" else "box"]
    weights = content["state_dict"]
    if not isinstance(weights, dict):
        raise DataError(source, "state_dict", f"a {type(weights).__name__}", "a mapping")
    skip = (*nets, *_TRAINING_ONLY, "meta")
    out = checked_arguments(cls, hparams, source, "hyper_parameters", skip=skip, complete=True)
    for name in _TRAINING_ONLY:
        _check_training_setting(name, hparams.get(name), source)
    for name, prefix in nets.items():
        node = hparams.get(name)
        if node is None and name == "ego_net":
            out[name] = None
            continue
        own = {k[len(prefix) :]: v for k, v in weights.items() if str(k).startswith(prefix)}
        check_description(node, own, source, f"hyper_parameters.{name}")
        out[name] = dict(node)
    meta = hparams.get("meta") or {}
    checked_arguments(_meta_schema, meta, source, "hyper_parameters.meta")
    _check_facts_agree(meta, {name: out[name] for name in nets}, source)
    stored_data_config(meta, source)
    for split, ids in (meta.get("splits") or {}).items():
        if split not in SPLITS or not isinstance(ids, list):
            raise DataError(source, f"hyper_parameters.meta.splits.{split}"[:120], "not a split")
        if not all(isinstance(i, str) for i in ids):
            raise DataError(source, f"hyper_parameters.meta.splits.{split}", "not video ids")
    out["meta"] = dict(meta)
    return out


def stored_data_config(meta: dict[str, Any], source: str) -> DictConfig | None:
    """The data config a task's ``meta`` records, typed by the data schema (an unknown key, a
    ``_target_``, a wrong type are refused), or None when it records none."""
    if not meta.get("data"):
        return None
    try:
        return OmegaConf.merge(OmegaConf.structured(DataConfig), meta["data"])
    except OmegaConfBaseException as err:
        problem = str(err).splitlines()[0]
        raise DataError(source, "hyper_parameters.meta.data", problem, "a data config") from None


def load_task(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """The task (eval mode) a checkpoint file or run folder holds, and its ``meta`` record."""
    from nemo_lab.lit.box_task import BoxTask
    from nemo_lab.lit.ego_task import EgoTask

    file = final_checkpoint(path)
    content = read_checkpoint(file)
    stage = checkpoint_stage(content)
    if "epoch" in content:  # Lightning's, written while a stage trained: not the final model
        log.warning(
            "%s: a training checkpoint of the %s stage, taken before calibration: its spreads "
            "are unscaled (temperature 1) and a point row has no error Gaussian; a finished "
            "run's model is %s/%s",
            file,
            stage,
            CHECKPOINTS,
            FINAL_CHECKPOINT,
        )
    cls = EgoTask if stage == "ego" else BoxTask
    hparams = checked_description(cls, content, str(file))
    try:
        task = cls(**hparams)
        task.load_state_dict(content["state_dict"])
    except (TypeError, RuntimeError, KeyError, ValueError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DataError(
            str(file), "state_dict", f"does not fit its own description ({first})"
        ) from None
    # Its normalisation and fitted baselines are the checkpoint's: the data a task is then
    # scored on (eval) must never fit them again (eval data=kitti of a synthetic ridge row had
    # fitted a new ridge on KITTI's training split, and a net's normalisation on its boxes).
    task.prepared = True
    return task.eval(), dict(hparams["meta"])


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, through our one writer: each checkpoint goes to a
    temporary file in its own folder, is synced and renamed into place, so a run killed while
    ``last.ckpt`` is written keeps the previous one whole (on any filesystem)."""

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: Any, storage_options: Any = None
    ) -> None:
        if storage_options is not None:
            raise TypeError("storage_options are not supported by nemo_lab's checkpoint writer")
        atomic_write(Path(path), lambda handle: torch.save(checkpoint, handle))


def save_final(task: Any, folder: Any) -> Path:
    """Write the run's final task (trained and calibrated) as ``checkpoints/final.ckpt``: its
    weights, buffers (normalisation, temperature) and the description that rebuilds it."""
    path = folder.path / CHECKPOINTS / FINAL_CHECKPOINT
    content = {"state_dict": task.state_dict(), "hyper_parameters": dict(task.hparams)}
    atomic_write(path, lambda handle: torch.save(content, handle))
    return path
