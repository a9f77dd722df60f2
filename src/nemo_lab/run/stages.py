"""A row as a plan of steps on one ``RunContext``: each stream is trained, then (after every
stream has trained, since the joint stage updates the ego stream) calibrated on validation and
tested, the last-trained stream first:

    ego: train   box: train   box: calibrate, test   ego: calibrate, test

Before the first step every stream's windows are cut and each later stream's task is built on
trial (``prepare``), so that a problem of the box stream is found before the ego stage trains.
A stream's training stage is ``ego``, ``box`` or ``joint`` (a box stream with an ego prior);
each restores its best checkpoint (lowest validation ADE) before the next, is recorded in
``run.json`` when it finishes (a resume loads it instead of training it again) and may be a
stage another job of the sweep trained already (``stage_cache``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from nemo_lab.core.errors import ConfigError
from nemo_lab.core.instantiate import plain
from nemo_lab.core.runfolder import CHECKPOINTS, RunFolder
from nemo_lab.core.seeding import seed_for
from nemo_lab.lit.task import ForecastTask
from nemo_lab.run import build
from nemo_lab.run.checkpoint import checkpoint_stage, local_path, read_checkpoint, save_final
from nemo_lab.run.schema import Stream
from nemo_lab.run.stage_cache import StageCache, stage_key

log = logging.getLogger(__name__)


@dataclass
class Resume:
    """Where each stage starts: ``ckpt_path=last`` (this folder's last checkpoints) or a file
    that fits one stage of the row (stages before it are then skipped)."""

    last: bool = False
    file: Path | None = None
    file_stage: str | None = None

    def path(self, folder: RunFolder, stage: str) -> str | None:
        """The checkpoint ``stage`` resumes from, checked to be a readable one of ours (a
        damaged ``last.ckpt`` is an error naming it, not a traceback from deep in Lightning)."""
        if self.last:
            last = folder.last_checkpoint(stage)
            if not last.is_file():
                return None
            read_checkpoint(last)
            return str(last)
        return str(self.file) if self.file_stage == stage else None

    def skips(self, stage: str, order: list[str]) -> bool:
        """Whether ``stage`` comes before the stage the checkpoint file resumes."""
        if self.file_stage is None:
            return False
        return order.index(stage) < order.index(self.file_stage)


def training_stages(cfg: DictConfig) -> list[str]:
    """The stages that train, in order: ``ego`` (a learned ego stream), then ``box`` or
    ``joint`` (a learned box stream, joint with the ego stream when it is the prior)."""
    stages = []
    if cfg.ego.stream == Stream.rnn:
        stages.append("ego")
    if cfg.box.stream == Stream.rnn:
        stages.append("joint" if build.has_prior(cfg) else "box")
    return stages


def resume_of(cfg: DictConfig, stages: list[str]) -> Resume:
    if cfg.ckpt_path is None:
        return Resume()
    if str(cfg.ckpt_path) == "last":
        return Resume(last=True)
    path = local_path(cfg.ckpt_path)
    stage = checkpoint_stage(read_checkpoint(path))
    if stage not in stages:
        raise ConfigError(
            "ckpt_path",
            f"{path} is a checkpoint of the '{stage}' stage; this row's stages are {stages}",
            "a checkpoint of one of this row's stages, or `last`",
        )
    return Resume(file=path, file_stage=stage)


@dataclass
class RunContext:
    """One run's state as its steps go: settings, folder, resume, what each stream built and
    what it scored."""

    cfg: DictConfig
    folder: RunFolder
    experiment: str
    digest: str
    resume: Resume
    attempt: int
    shared: StageCache | None
    stages: list[str]
    tasks: dict[str, ForecastTask] = field(default_factory=dict)
    datamodules: dict[str, Any] = field(default_factory=dict)
    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    curves: dict[str, dict[str, list[float]] | None] = field(default_factory=dict)
    best_val: dict[str, Any] | None = None  # the best validation score of the last stage
    reused: dict[str, str] = field(default_factory=dict)  # stage -> the run that trained it

    @property
    def seed(self) -> int:
        return int(self.cfg.seed)

    @property
    def streams(self) -> list[str]:
        return [s for s in ("ego", "box") if self.cfg[s].stream != Stream.none]


@dataclass(frozen=True)
class Step:
    stream: str  # ego | box
    action: str  # train | calibrate | test


def plan(ctx: RunContext) -> list[Step]:
    steps = [Step(stream, "train") for stream in ctx.streams]
    for stream in reversed(ctx.streams):
        steps += [Step(stream, "calibrate"), Step(stream, "test")]
    return steps


def execute(ctx: RunContext) -> None:
    prepare(ctx)
    for step in plan(ctx):
        ACTIONS[step.action](ctx, step.stream)


def prepare(ctx: RunContext) -> None:
    """Every stream's windows, and a trial build of each later stream's task, before any stage
    trains: a problem of the box stream's data (no box window) or config (a net setting only
    its constructor checks) ends the run before the ego stage has trained for nothing. The
    trial build draws on a forked random state and is dropped, so every stream's init and
    training draw what they drew before."""
    for stream in ctx.streams:
        ctx.datamodules[stream] = build.data_module(ctx.cfg, stream)
    for stream in ctx.streams[1:]:
        dm = ctx.datamodules[stream]
        with torch.random.fork_rng(devices=[]):
            build.task(
                ctx.cfg, stream, dm, build.meta(ctx.cfg, dm.data, ctx.experiment, ctx.digest)
            )


def _stream_weights(state: dict[str, torch.Tensor], stream: str) -> dict[str, torch.Tensor]:
    """A stream's own weights from a box task's state dict (its nets are named by stream)."""
    prefix = f"{stream}."
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}


def train(ctx: RunContext, stream: str) -> None:
    """Build the stream's task on its data and train its stage (if it has one)."""
    cfg = ctx.cfg
    dm = ctx.datamodules[stream]
    info = build.meta(cfg, dm.data, ctx.experiment, ctx.digest)
    torch.manual_seed(seed_for(ctx.seed, f"init {stream}"))
    task = build.task(cfg, stream, dm, info)
    ctx.tasks[stream] = task
    ego = ctx.tasks.get("ego") if stream == "box" else None
    if stream == "box" and task.ego is not None:
        task.ego.load_state_dict(ego.model.state_dict())
    if stream == "ego" and "ego" in ctx.stages and ctx.resume.skips("ego", ctx.stages):
        state = read_checkpoint(ctx.resume.file)["state_dict"]  # weights of a later stage
        task.model.load_state_dict(_stream_weights(state, "ego"))
        task.prepared = True
    elif task.trains:
        stage = "joint" if getattr(task, "ego", None) is not None else stream
        ctx.best_val = _fit_shared(ctx, task, dm, stage)
        if ego is not None:
            ego.model.load_state_dict(task.ego.state_dict())
    else:
        task.prepare(dm)  # a fitted stream fits now: a box stream may take it as its prior


def calibrate(ctx: RunContext, stream: str) -> None:
    """Fit the task's temperatures on the validation split (seeded like every other pass);
    the last stream's calibrated task is the run's final model (``final.ckpt``)."""
    task, dm = ctx.tasks[stream], ctx.datamodules[stream]
    task.prepare(dm)
    torch.manual_seed(seed_for(ctx.seed, "calibrate", stream))
    task.calibrate(dm)
    if stream == ctx.streams[-1]:
        save_final(task, ctx.folder)


def test(ctx: RunContext, stream: str) -> None:
    task, dm = ctx.tasks[stream], ctx.datamodules[stream]
    stage = f"test_{stream}"
    trainer, _ = build.trainer(ctx.cfg, ctx.folder.path, stage, 1, None, ctx.attempt)
    torch.manual_seed(seed_for(ctx.seed, stage))
    with build.lightning_settings():
        trainer.test(task, datamodule=dm, verbose=False)
    results = task.test_results()
    if stream == "box":
        results["flow"] = task.reads_flow
    results["per_video"] = task.per_video()
    ctx.results[stream] = results
    ctx.curves[stream] = task.test_curve_results()


ACTIONS: dict[str, Callable[[RunContext, str], None]] = {
    "train": train,
    "calibrate": calibrate,
    "test": test,
}


def _fit(ctx: RunContext, task: ForecastTask, dm: Any, stage: str) -> dict[str, Any]:
    """Train one stage; restore its best checkpoint; return the best validation score. A stage
    this run folder records as finished (a resumed run) is not trained again: its kept
    checkpoint is loaded."""
    folder = ctx.folder
    done = folder.finished_stage(stage) if ctx.resume.last else None
    if done is not None:
        if done["checkpoint"] is not None:
            task.load_state_dict(read_checkpoint(folder.path / done["checkpoint"])["state_dict"])
            task.prepared = True
        log.info("%s: finished in an earlier attempt, not trained again", stage)
        return done["best"]
    epochs = int(ctx.cfg[build.stage_stream(stage)].epochs)
    trainer, checkpoint = build.trainer(
        ctx.cfg, folder.path, stage, epochs, task.monitor, ctx.attempt
    )
    resume_from = ctx.resume.path(folder, stage)
    with build.lightning_settings():
        trainer.fit(task, datamodule=dm, ckpt_path=resume_from, weights_only=True)
    best = {"stage": stage, "monitor": task.monitor, "value": None}
    kept = Path(checkpoint.best_model_path) if checkpoint and checkpoint.best_model_path else None
    # Only a checkpoint this stage keeps in this folder (a resumed checkpoint's record of its
    # best one may name a file anywhere).
    if kept is not None and kept.parent.resolve() == folder.checkpoint_dir(stage).resolve():
        task.load_state_dict(read_checkpoint(kept)["state_dict"])
        log.info("%s: restored best checkpoint %s", stage, kept)
        score = checkpoint.best_model_score  # None when resumed from another folder's file
        best["value"] = None if score is None else float(score)
    else:
        kept = None
    folder.stage_done(stage, best, None if kept is None else Path(CHECKPOINTS) / stage / kept.name)
    return best


def _fit_shared(ctx: RunContext, task: ForecastTask, dm: Any, stage: str) -> dict[str, Any]:
    """``_fit``, or the same stage another job of the sweep trained (``stage_cache``): an
    identical ego stage of another row is loaded, not trained again (``reused`` names its
    run)."""
    if stage != "ego" or ctx.shared is None or ctx.resume.file is not None:
        return _fit(ctx, task, dm, stage)
    key = stage_key(plain(ctx.cfg), stage)
    with ctx.shared.claim(stage, key):
        entry = ctx.shared.load(stage, key)
        if entry is None:
            best = _fit(ctx, task, dm, stage)
            ctx.shared.store(stage, key, task, best, ctx.folder.path)
            return best
    entry.load_into(task)
    task.prepared = True
    entry.copy_logs(ctx.folder.path, stage)
    ctx.reused[stage] = entry.source
    log.info("%s: the identical stage of %s, reused", stage, entry.source)
    return entry.best
