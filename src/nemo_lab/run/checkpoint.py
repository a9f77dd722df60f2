"""Checkpoints: read safely, rebuild the task they describe, find a run folder's final one.

A checkpoint is only ever a local regular file (an ``http://`` address, a FIFO or a device is
refused), of bounded size, loaded with ``torch.load(weights_only=True)`` (tensors and plain
containers; nothing in it can run code). Tasks store their full description as hyper-parameters
(``save_hyperparameters``), so ``load_task`` needs no run folder and no training code.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write, read_bytes
from nemo_lab.core.runfolder import CHECKPOINTS, LAST_CHECKPOINT

MAX_CHECKPOINT_BYTES = 4 << 30  # the paper profile's checkpoints are tens of MB
FINAL_CHECKPOINT = "final.ckpt"  # a run's final, calibrated models (what eval/predict/export use)
STAGE_PREFERENCE = ("joint", "box", "ego")  # a run folder's final models: its last stage's


def local_path(given: str | Path) -> Path:
    """``given`` as a local path; an address (``http://``, ``s3://``, ``file://``) is refused,
    so nothing is ever fetched and unpickled from elsewhere."""
    text = str(given)
    if "://" in text:
        raise DataError(text, "ckpt", "is an address, not a local file", "a local .ckpt file")
    return Path(text)


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The content of a checkpoint file, checked to be one of ours."""
    path = local_path(path)
    payload = read_bytes(path, MAX_CHECKPOINT_BYTES, "ckpt")
    try:
        content = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as err:  # a corrupt file can make the unpickler raise almost anything
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise DataError(
            str(path), "ckpt", f"not a readable checkpoint ({first})", "a nemo_lab .ckpt"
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
    return content


def checkpoint_stage(content: dict[str, Any]) -> str:
    """The stage that wrote a checkpoint: ``ego``, ``box`` or ``joint``."""
    hparams = content["hyper_parameters"]
    if "box_net" in hparams:
        return "joint" if hparams.get("ego_net") else "box"
    return "ego"


def final_checkpoint(path: str | Path) -> Path:
    """A checkpoint file as given, or a run folder's final model: ``checkpoints/final.ckpt``
    (the trained, calibrated task), else the best checkpoint of its last stage."""
    path = local_path(path)
    if not path.is_dir():
        return path
    if (path / CHECKPOINTS / FINAL_CHECKPOINT).is_file():
        return path / CHECKPOINTS / FINAL_CHECKPOINT
    for stage in STAGE_PREFERENCE:
        folder = path / CHECKPOINTS / stage
        best = sorted(p for p in folder.glob("best-*.ckpt")) if folder.is_dir() else []
        if best:
            return best[-1]
        if (folder / LAST_CHECKPOINT).is_file():
            return folder / LAST_CHECKPOINT
    raise DataError(
        str(path), "ckpt", "a folder without checkpoints", "a run folder with RUN/checkpoints/"
    )


def load_task(path: str | Path) -> tuple[Any, dict[str, Any]]:
    """The task (eval mode) a checkpoint file or run folder holds, and its ``meta`` record."""
    from nemo_lab.lit.box_task import BoxTask
    from nemo_lab.lit.ego_task import EgoTask

    file = final_checkpoint(path)
    content = read_checkpoint(file)
    hparams = dict(content["hyper_parameters"])
    cls = EgoTask if checkpoint_stage(content) == "ego" else BoxTask
    try:
        task = cls(**hparams)
        task.load_state_dict(content["state_dict"])
    except (TypeError, RuntimeError, KeyError) as err:
        raise DataError(
            str(file), "state_dict", f"does not fit its own description ({err})"
        ) from err
    return task.eval(), dict(hparams.get("meta") or {})


def save_final(task: Any, folder: Any) -> Path:
    """Write the run's final task (trained and calibrated) as ``checkpoints/final.ckpt``: its
    weights, buffers (normalisation, temperature) and the description that rebuilds it."""
    path = folder.path / CHECKPOINTS / FINAL_CHECKPOINT
    content = {"state_dict": task.state_dict(), "hyper_parameters": dict(task.hparams)}
    atomic_write(path, lambda handle: torch.save(content, handle))
    return path
