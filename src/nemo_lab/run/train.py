"""One row of a paper table, end to end: data -> (ego stage) -> (box or joint stage) -> test ->
``metrics.json`` in the run folder. Nothing Hydra-specific below ``run``'s signature.

Stages: ``ego`` (a learned ego stream: Table I rows and stage 1 of Table II rows with an ego
prior), then ``box`` or ``joint`` (a learned box stream, joint with the ego stream when it is the
prior). Each stage restores its best checkpoint (lowest validation ADE) before the next; the
test uses the final models of every stream. Over 300 lines: the stage sequence, resume rules
and calibration share one run folder, one resume state and the shared stages of a sweep, which
is clearer read in one place.
"""

from __future__ import annotations

import copy
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.utilities.rank_zero import rank_zero_only
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import ConfigError, Interrupted, UserError
from nemo_lab.core.files import atomic_write_json, atomic_write_text, read_json
from nemo_lab.core.instantiate import plain
from nemo_lab.core.runfolder import (
    CHECKPOINTS,
    CONFIG_FILE,
    METRICS_FILE,
    RunFolder,
    config_hash,
    git_revision,
)
from nemo_lab.core.seeding import seed_for
from nemo_lab.run import build
from nemo_lab.run.checkpoint import checkpoint_stage, local_path, read_checkpoint, save_final
from nemo_lab.run.checks import check_config
from nemo_lab.run.figures import write_figures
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


def _stages(cfg: DictConfig) -> list[str]:
    stages = []
    if cfg.ego.stream == Stream.rnn:
        stages.append("ego")
    if cfg.box.stream == Stream.rnn:
        stages.append("joint" if build.has_prior(cfg) else "box")
    return stages


def _resume(cfg: DictConfig, stages: list[str]) -> Resume:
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


def _fit(
    cfg: DictConfig,
    task: L.LightningModule,
    datamodule: Any,
    folder: RunFolder,
    stage: str,
    epochs: int,
    resume: Resume,
    attempt: int,
) -> dict[str, Any]:
    """Train one stage; restore its best checkpoint; return the best validation score. A stage
    this run folder records as finished (a resumed run) is not trained again: its kept
    checkpoint is loaded."""
    done = folder.finished_stage(stage) if resume.last else None
    if done is not None:
        if done["checkpoint"] is not None:
            task.load_state_dict(read_checkpoint(folder.path / done["checkpoint"])["state_dict"])
        log.info("%s: finished in an earlier attempt, not trained again", stage)
        return done["best"]
    trainer, checkpoint = build.trainer(cfg, folder.path, stage, epochs, task.monitor, attempt)
    trainer.fit(
        task, datamodule=datamodule, ckpt_path=resume.path(folder, stage), weights_only=True
    )
    best = {"stage": stage, "monitor": task.monitor, "value": None}
    kept = Path(checkpoint.best_model_path) if checkpoint and checkpoint.best_model_path else None
    # Only a checkpoint this stage keeps in this folder (a resumed checkpoint's record of its
    # best one may name a file anywhere).
    if kept is not None and kept.parent.resolve() == folder.checkpoint_dir(stage).resolve():
        state = read_checkpoint(kept)
        task.load_state_dict(state["state_dict"])
        log.info("%s: restored best checkpoint %s", stage, kept)
        score = checkpoint.best_model_score  # None when resumed from another folder's file
        best["value"] = None if score is None else float(score)
    else:
        kept = None
    folder.stage_done(stage, best, None if kept is None else Path(CHECKPOINTS) / stage / kept.name)
    return best


def _fit_shared(
    cfg: DictConfig,
    task: L.LightningModule,
    datamodule: Any,
    folder: RunFolder,
    stage: str,
    resume: Resume,
    attempt: int,
    shared: StageCache | None,
    reused: dict[str, str],
) -> dict[str, Any]:
    """``_fit``, or the same stage another job of the sweep trained (``stage_cache``): an
    identical stage of another row is loaded, not trained again (``reused`` names its run)."""
    epochs = int(cfg[stage].epochs)
    if shared is None or resume.file is not None:
        return _fit(cfg, task, datamodule, folder, stage, epochs, resume, attempt)
    key = stage_key(plain(cfg), stage)
    with shared.claim(stage, key):
        entry = shared.load(stage, key)
        if entry is None:
            best = _fit(cfg, task, datamodule, folder, stage, epochs, resume, attempt)
            shared.store(stage, key, task, best, folder.path)
            return best
    task.load_state_dict(entry.state_dict)
    entry.copy_logs(folder.path, stage)
    reused[stage] = entry.source
    log.info("%s: the identical stage of %s, reused", stage, entry.source)
    return entry.best


def _test(
    cfg: DictConfig,
    task: L.LightningModule,
    datamodule: Any,
    folder: RunFolder,
    stage: str,
    attempt: int,
) -> None:
    trainer, _ = build.trainer(cfg, folder.path, stage, 1, None, attempt)
    task.set_videos([rec.video_id for rec in datamodule.data.recordings])
    torch.manual_seed(seed_for(int(cfg.seed), stage))
    trainer.test(task, datamodule=datamodule, verbose=False)


def _calibrate(cfg: DictConfig, task: L.LightningModule, dm: Any, stream: str) -> None:
    """Fit the task's temperature on the validation split (seeded like every other pass)."""
    torch.manual_seed(seed_for(int(cfg.seed), "calibrate", stream))
    task.calibrate(dm.loader("val"))


def _skip_to_checkpoint(task: L.LightningModule, resume: Resume) -> None:
    """A stage before the checkpoint file's stage: its weights come from that file."""
    state = read_checkpoint(resume.file)["state_dict"]
    own = {k[len("ego.") :]: v for k, v in state.items() if k.startswith("ego.")}
    task.model.load_state_dict(own)


def run(
    cfg: DictConfig,
    output_dir: str | Path,
    experiment: str | None = None,
    hydra_files: dict[str, str] | None = None,
    stage_cache: str | Path | None = None,
    start_if_new: bool = False,
) -> dict[str, Any]:
    """Train and test the row ``cfg`` describes; write and return its ``metrics.json`` payload.

    The run folder is claimed first (lock; a resume must have the recorded config's hash);
    nothing is written before that. ``hydra_files`` (name -> text) go into ``RUN/.hydra/``.
    ``stage_cache``: a folder of stages shared with the other jobs of a sweep (``StageCache``).
    A resume (``ckpt_path=last``) of a run that finished returns its metrics and trains
    nothing; ``start_if_new`` (a sweep going on) starts a run whose folder holds none yet.
    """
    started = time.perf_counter()
    check_config(cfg)
    if cfg.ego.stream == Stream.none and cfg.box.stream == Stream.none:
        raise ConfigError("experiment", "none chosen", "experiment=NAME (see conf/experiment/)")
    if build.has_prior(cfg) and cfg.ego.stream != Stream.rnn:
        raise ConfigError("box.prior", "ego, but the ego stream is not learned", "ego=rnn")
    folder = RunFolder(output_dir)
    cfg = copy.deepcopy(cfg)
    cfg.paths.output_dir = str(folder.path)
    resolved = plain(cfg)
    digest = config_hash(resolved)
    stages = _stages(cfg)
    resume = _resume(cfg, stages)
    shared = None if stage_cache is None else StageCache(stage_cache)
    if _worker_process():  # a DDP worker: the rank-0 process owns and records the folder
        return _run_stages(cfg, folder, experiment, digest, stages, resume, 1, started, shared)
    folder.lock()
    try:
        if resume.last and start_if_new and folder.record() is None:
            resume = Resume()
        finished = _finished_payload(folder, digest) if resume.last else None
        if finished is not None:
            log.info("%s: this run finished in an earlier attempt; nothing to resume", folder.path)
            return finished
        identity = {"experiment": experiment or str(cfg.task_name), "seed": int(cfg.seed)}
        attempt = folder.claim(digest, resume.last, identity)
        atomic_write_text(folder.path / CONFIG_FILE, OmegaConf.to_yaml(resolved))
        for name, text in (hydra_files or {}).items():
            atomic_write_text(folder.path / CONFIG_FILE.replace("config.yaml", name), text)
        try:
            payload = _run_stages(
                cfg, folder, experiment, digest, stages, resume, attempt, started, shared
            )
        except Interrupted as stop:
            folder.end_attempt({"interrupted": stop.name})
            raise
        except BaseException as error:
            if attempt == 1 and isinstance(error, UserError) and not folder.saved_anything():
                folder.discard()
            else:
                folder.end_attempt({"failed": f"{type(error).__name__}: {error}"[:500]})
            raise
        folder.end_attempt({"finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        return payload
    finally:
        folder.release()


def _finished_payload(folder: RunFolder, digest: str) -> dict[str, Any] | None:
    """The metrics of the run of config ``digest`` in ``folder`` if its last attempt finished."""
    record = folder.record()
    if not record or record.get("config_hash") != digest:
        return None
    last = (record.get("attempts") or [{}])[-1]
    metrics = folder.path / METRICS_FILE
    return read_json(metrics) if "finished" in last and metrics.is_file() else None


def _worker_process() -> bool:
    """Whether this process is a non-zero rank that Lightning's DDP launcher started."""
    return int(os.environ.get("RANK", os.environ.get("LOCAL_RANK", "0"))) != 0


def _run_stages(
    cfg: DictConfig,
    folder: RunFolder,
    experiment: str | None,
    digest: str,
    stages: list[str],
    resume: Resume,
    attempt: int,
    started: float,
    shared: StageCache | None,
) -> dict[str, Any]:
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    results: dict[str, Any] = {}
    reused: dict[str, str] = {}  # stage -> the run folder that trained it (stage_cache)
    best_val: dict[str, Any] | None = None  # best validation score of the last trained stage
    curves: dict[str, dict[str, list[float]] | None] = {}
    ego_dm = box_dm = ego_task = box_task = None
    if cfg.ego.stream != Stream.none:
        ego_dm = build.data_module(cfg, "ego")
        info = build.meta(cfg, ego_dm.data, experiment, digest)
        torch.manual_seed(seed_for(int(cfg.seed), "init ego"))
        ego_task = build.ego_task(cfg, ego_dm.data, info)
        ego_task.fit_normalisation(build.train_windows(ego_dm))
        ego_task.fit_baseline(build.train_windows(ego_dm), ego_dm.sets["val"].windows)
        if "ego" in stages:
            if resume.skips("ego", stages):
                _skip_to_checkpoint(ego_task, resume)
            else:
                best_val = _fit_shared(
                    cfg, ego_task, ego_dm, folder, "ego", resume, attempt, shared, reused
                )
    if cfg.box.stream != Stream.none:
        box_dm = build.data_module(cfg, "box")
        info = build.meta(cfg, box_dm.data, experiment, digest)
        torch.manual_seed(seed_for(int(cfg.seed), "init box"))
        box_task = build.box_task(cfg, box_dm, info)
        if box_task.ego is not None:
            box_task.ego.load_state_dict(ego_task.model.state_dict())
        box_task.fit_normalisation(build.train_windows(box_dm))
        box_task.fit_baseline(build.train_windows(box_dm), box_dm.sets["val"].windows)
        if box_task.trainable:
            stage = "joint" if box_task.ego is not None else "box"
            epochs = int(cfg.box.epochs)
            best_val = _fit(cfg, box_task, box_dm, folder, stage, epochs, resume, attempt)
            if box_task.ego is not None:
                ego_task.model.load_state_dict(box_task.ego.state_dict())
        _calibrate(cfg, box_task, box_dm, "box")
        save_final(box_task, folder)
        _test(cfg, box_task, box_dm, folder, "test_box", attempt)
        results["box"] = box_task.test_results()
        results["box"]["flow"] = box_dm.use_flow
        results["box"]["per_video"] = box_task.per_video()
        curves["box"] = box_task.test_curve_results()
    if ego_dm is not None:
        _calibrate(cfg, ego_task, ego_dm, "ego")
        if box_dm is None:
            save_final(ego_task, folder)
        _test(cfg, ego_task, ego_dm, folder, "test_ego", attempt)
        results["ego"] = ego_task.test_results()
        results["ego"]["per_video"] = ego_task.per_video()
        curves["ego"] = ego_task.test_curve_results()
    name = experiment or str(cfg.task_name)
    if cfg.figures and rank_zero_only.rank == 0:
        write_figures(folder.path / "figures", name, ego_task, ego_dm, box_task, box_dm, curves)
    data = (ego_dm or box_dm).data.description
    payload = {
        "experiment": name,
        "seed": int(cfg.seed),
        "data": data,
        "k": int(cfg.k),
        "debug": cfg.debug,
        "config_hash": digest,
        "git_rev": git_revision(),
        "runtime_s": round(time.perf_counter() - started, 2),
        **{key: results[key] for key in ("ego", "box") if key in results},
        "min_error_vs_k": {k: v for k, v in curves.items() if v is not None},
        "best_val": best_val,
        "reused_stages": reused,
    }
    if rank_zero_only.rank == 0:  # under DDP every process has the synchronised numbers
        atomic_write_json(folder.path / METRICS_FILE, payload)
        log.info("wrote %s", folder.path / METRICS_FILE)
    return payload


def format_metrics(payload: dict[str, Any]) -> str:
    """The metrics as a small text table (what the CLI prints)."""
    lines = [
        f"{payload['experiment']} (seed {payload['seed']}, K={payload['k']}, "
        f"{payload['runtime_s']:.1f} s)"
    ]
    for stream in ("ego", "box"):
        if stream not in payload:
            continue
        cells = [
            f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
            for k, v in payload[stream].items()
            if k not in ("per_video", "temperature")  # metrics.json has them
        ]
        lines.append(f"  {stream:<4} " + "  ".join(cells))
    return "\n".join(lines)
