"""One row of a paper table, end to end, in its run folder: claim the folder (a resume must
have the recorded config), run the row's plan of steps (``run.stages``), write the figures
and ``metrics.json``, record how the attempt ended. Nothing Hydra-specific below ``run``'s
signature.
"""

from __future__ import annotations

import copy
import logging
import time
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.utilities.rank_zero import rank_zero_only
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import ConfigError, Interrupted, UserError
from nemo_lab.core.files import atomic_write_json, atomic_write_text, read_json
from nemo_lab.core.instantiate import plain
from nemo_lab.core.provenance import git_revision
from nemo_lab.core.runfolder import (
    CONFIG_FILE,
    METRICS_FILE,
    RunFolder,
    config_hash,
    is_ddp_worker,
)
from nemo_lab.run import build
from nemo_lab.run.checks import check_config
from nemo_lab.run.figures import write_figures
from nemo_lab.run.schema import Stream
from nemo_lab.run.stage_cache import StageCache
from nemo_lab.run.stages import Resume, RunContext, execute, resume_of, training_stages

log = logging.getLogger(__name__)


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
    if build.has_prior(cfg) and cfg.ego.stream not in (Stream.rnn, Stream.ridge):
        raise ConfigError(
            "box.prior",
            f"ego, but the ego stream is {cfg.ego.stream} (no forecast of its own to learn from)",
            "ego=rnn or ego=ridge",
        )
    folder = RunFolder(output_dir)
    cfg = copy.deepcopy(cfg)
    cfg.paths.output_dir = str(folder.path)
    resolved = plain(cfg)
    digest = config_hash(resolved)
    stages = training_stages(cfg)
    resume = resume_of(cfg, stages)
    shared = None if stage_cache is None else StageCache(stage_cache)
    name = experiment or str(cfg.task_name)

    def context(attempt: int) -> RunContext:
        return RunContext(cfg, folder, name, digest, resume, attempt, shared, stages)

    if is_ddp_worker():  # the rank-0 process owns and records the folder
        return _run_stages(context(1), started)
    folder.lock()
    try:
        if resume.last and start_if_new and folder.record() is None:
            resume = Resume()
        finished = _finished_payload(folder, digest) if resume.last else None
        if finished is not None:
            log.info("%s: this run finished in an earlier attempt; nothing to resume", folder.path)
            return finished
        identity = {"experiment": name, "seed": int(cfg.seed)}
        attempt = folder.claim(digest, resume.last, identity)
        atomic_write_text(folder.path / CONFIG_FILE, OmegaConf.to_yaml(resolved))
        for file_name, text in (hydra_files or {}).items():
            atomic_write_text(folder.path / CONFIG_FILE.replace("config.yaml", file_name), text)
        try:
            payload = _run_stages(context(attempt), started)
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


def _run_stages(ctx: RunContext, started: float) -> dict[str, Any]:
    cfg = ctx.cfg
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    execute(ctx)
    if cfg.figures and rank_zero_only.rank == 0:
        ego, box = ctx.tasks.get("ego"), ctx.tasks.get("box")
        write_figures(
            ctx.folder.path / "figures",
            ctx.experiment,
            ego,
            ctx.datamodules.get("ego"),
            box,
            ctx.datamodules.get("box"),
            ctx.curves,
            ctx.results,
        )
    data = ctx.datamodules[ctx.streams[0]].data.description
    payload = {
        "experiment": ctx.experiment,
        "seed": ctx.seed,
        "data": data,
        "k": int(cfg.k),
        "debug": cfg.debug,
        "config_hash": ctx.digest,
        "git_rev": git_revision(),
        "code": ctx.folder.codes(),
        "runtime_s": round(time.perf_counter() - started, 2),
        **{key: ctx.results[key] for key in ("ego", "box") if key in ctx.results},
        "min_error_vs_k": {k: v for k, v in ctx.curves.items() if v is not None},
        "best_val": ctx.best_val,
        "reused_stages": ctx.reused,
    }
    if rank_zero_only.rank == 0:  # under DDP every process has the synchronised numbers
        atomic_write_json(ctx.folder.path / METRICS_FILE, payload)
        log.info("wrote %s", ctx.folder.path / METRICS_FILE)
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
            if k not in ("per_video", "temperature", "reliability")  # metrics.json has them
        ]
        lines.append(f"  {stream:<4} " + "  ".join(cells))
    return "\n".join(lines)
