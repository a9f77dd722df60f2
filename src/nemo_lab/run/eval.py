"""``nemo-lab eval ckpt=RUN_OR_FILE [k=20] [split=val] [data=kitti]``: evaluate a trained row.

The checkpoint describes its task (nets, normalisation, K, the data it was trained on), so any
split or dataset can be scored with any K; ``metrics.json`` goes into this evaluation's own run
folder, with what was evaluated, never into the training run's.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nemo_lab.core.cpus import check_threads
from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.files import atomic_write_json, atomic_write_text
from nemo_lab.core.instantiate import plain
from nemo_lab.core.runfolder import (
    CONFIG_FILE,
    METRICS_FILE,
    RunFolder,
    git_revision,
    is_ddp_worker,
    refuse_taken,
)
from nemo_lab.core.seeding import check_seed, seed_for
from nemo_lab.data.config import DataSource
from nemo_lab.data.datamodule import WindowDataModule
from nemo_lab.data.loading import split_recordings
from nemo_lab.data.recording import same_frame_interval
from nemo_lab.data.splits import SPLITS
from nemo_lab.lit.ego_task import EgoTask
from nemo_lab.models.nemo import PriorSource
from nemo_lab.run.build import eval_modes, lightning_settings
from nemo_lab.run.checkpoint import final_checkpoint, load_task, stored_data_config
from nemo_lab.run.checks import check_trainer

log = logging.getLogger(__name__)


def _data_config(cfg: DictConfig, trained: DictConfig | None, source: str) -> DictConfig:
    """The data to score on: ``data=NAME``, else the data the checkpoint records (``trained``,
    typed by the data schema) with this user's cache folder (a checkpoint never says where we
    write), then the user's ``data.KEY=VALUE`` changes (which may name another cache folder)."""
    if cfg.data is not None:
        return cfg.data
    if trained is None:
        raise ConfigError("data", "not given and not recorded in the checkpoint", "data=NAME")
    try:
        data = OmegaConf.merge(trained, {"cache_dir": cfg.paths.cache_dir}, cfg.data_changes)
    except OmegaConfBaseException as err:
        problem = str(err).splitlines()[0]
        raise ConfigError("data", problem, "data.KEY=VALUE of the data schema") from None
    if data.root and "root" not in cfg.data_changes and not Path(data.root).exists():
        raise DataError(
            source,
            "data.root",
            f"{data.root}: recorded there, no such folder now",
            "data.root=DIR where that data is now",
        )
    return data


def _same_steps(meta: dict[str, Any], dm: WindowDataModule, source: str) -> None:
    """The windows scored have the model's own past and horizon, at its own frame interval: a
    net decodes the steps it was built for (another horizon failed deep in the decoder), and a
    step of another length would score a 10 Hz model on 5 Hz data without a word."""
    for key, value in (("t_obs", dm.spec.t_obs), ("t_pred", dm.spec.t_pred)):
        if int(meta[key]) != int(value):
            raise ConfigError(
                f"data.{key}", f"{value}", f"{meta[key]}, the model's (from {source})"
            )
    if not same_frame_interval(dm.data.dt, meta["dt"]):
        raise DataError(
            source,
            "dt",
            f"the data's frames are {dm.data.dt:g} s apart",
            f"{float(meta['dt']):g} s, the interval the model was trained at: resample the data",
        )


def _same_videos(trained: DictConfig, scored: DictConfig, moved: bool) -> bool:
    """Whether two data configs read the same videos, whatever their splits: one synthetic
    world; KITTI anywhere (its sequence numbers name the drives); another source read from
    one folder, or from where the checkpoint's own data moved (``moved``: no ``data=NAME``)."""
    if trained.source != scored.source:
        return False
    if trained.source == DataSource.synthetic:
        return plain(trained.synthetic) == plain(scored.synthetic)
    if trained.source == DataSource.kitti or moved:
        return True
    roots = (trained.root, scored.root)
    return None not in roots and Path(roots[0]).resolve() == Path(roots[1]).resolve()


def _trained_splits(
    meta: dict[str, Any], trained: DictConfig, scored: DictConfig, data: Any
) -> dict[str, list[str]]:
    """The video ids of the model's own splits: as its checkpoint records them, or (an older
    checkpoint) dealt again from the data with its recorded split settings."""
    if meta.get("splits") is not None:  # checked as the checkpoint was read
        return {split: meta["splits"].get(split, []) for split in SPLITS}
    root = str(scored.root or data.description.get("root"))
    own = split_recordings(data.recordings, trained, root)
    return {k: [data.recordings[i].video_id for i in v] for k, v in own.items()}


def _check_seen_videos(
    split: str,
    meta: dict[str, Any],
    trained: DictConfig | None,
    scored: DictConfig,
    data: Any,
    moved: bool,
) -> None:
    """The split scored holds no video the model trained on (nor, scoring test, one it was
    validated and calibrated on) when it is the model's own data under other split settings:
    ``data.split.seed=1`` or another ``data.folds.index`` had scored a model on its own
    training videos without a word. ``split=train`` asks for them, and is told what they are,
    as is ``split=val`` of the videos its checkpoint was chosen and its spreads scaled on."""
    if trained is None or not _same_videos(trained, scored, moved):
        return
    own = _trained_splits(meta, trained, scored, data)
    scored_ids = [data.recordings[i].video_id for i in data.splits[split]]
    seen = set() if split == "train" else set(own["train"])  # train: asked for
    if split == "test":
        seen |= set(own["val"])
    names = [v for v in scored_ids if v in seen]
    if names:
        how = "trained or validated" if split == "test" else "trained"
        raise ConfigError(
            "data",
            f"the {split} split holds {len(names)} video(s) the model was {how} on "
            f"({', '.join(names[:3])}{', ...' if len(names) > 3 else ''}): its split "
            "settings differ from the checkpoint's",
            "the checkpoint's own data.split, data.folds and data.sequences, other data, or "
            "split=train to score its training videos",
        )
    if split != "test" and set(scored_ids) & set(own[split]):
        log.warning(
            "split=%s: the videos the model was %s on: its scores are optimistic and its "
            "coverage in-sample, not a test",
            split,
            "trained" if split == "train" else "chosen (best checkpoint) and calibrated",
        )


def evaluate(cfg: DictConfig, output_dir: str | Path) -> dict[str, Any]:
    """Score the checkpoint on ``cfg.split``; write and return the ``metrics.json`` payload."""
    started = time.perf_counter()
    if OmegaConf.is_missing(cfg, "ckpt") or not str(cfg.ckpt).strip():
        raise ConfigError("ckpt", "not given", "ckpt=RUN_FOLDER or ckpt=FILE.ckpt")
    if cfg.split not in SPLITS:
        raise ConfigError("split", f"{cfg.split!r}", " | ".join(SPLITS))
    if cfg.prior not in tuple(PriorSource):
        raise ConfigError("prior", f"{cfg.prior!r}", " | ".join(PriorSource))
    if cfg.k is not None and cfg.k < 1:
        raise ConfigError("k", f"{cfg.k}", ">= 1")
    if cfg.masks is not None and cfg.masks < 1:
        raise ConfigError("masks", f"{cfg.masks}", ">= 1 (or null: the checkpoint's)")
    if cfg.seed is not None:
        check_seed(cfg.seed)
    check_threads(cfg.threads)
    check_trainer(cfg.trainer)
    folder = RunFolder(output_dir)
    if is_ddp_worker():  # the rank-0 process owns the folder and writes the results
        return _evaluate(cfg, folder, started)
    folder.lock()
    try:
        refuse_taken(folder.path, evaluation=True)
        try:
            return _evaluate(cfg, folder, started)
        except BaseException:
            folder.discard()  # the folder was new: an evaluation leaves its metrics or nothing
            raise
    finally:
        folder.release()


def _evaluate(cfg: DictConfig, folder: RunFolder, started: float) -> dict[str, Any]:
    """``evaluate`` in its claimed, new folder."""
    import lightning as L

    task, meta = load_task(cfg.ckpt)
    checkpoint_file = str(final_checkpoint(cfg.ckpt))  # the file read: every message names it
    trained_data = stored_data_config(meta, checkpoint_file)
    data_cfg = _data_config(cfg, trained_data, checkpoint_file)
    if data_cfg.split.test_all and cfg.split != "test":
        raise ConfigError(
            "split", f"{cfg.split} with data.split.test_all", "test: every video is the test split"
        )
    if cfg.k is not None:
        task.k = int(cfg.k)
    if cfg.masks is not None:
        mc_dropout = (
            task.epistemic if task.stream == "ego" else (task.box_epistemic or task.ego_epistemic)
        )
        if not mc_dropout:  # it would be recorded in metrics.json and change nothing
            raise ConfigError(
                "masks",
                f"{cfg.masks} for a row without MC dropout",
                "an MC-dropout row (RNN-E, RNN-AE)",
            )
        task.masks = int(cfg.masks)
    if cfg.draws is not None:
        try:
            task.draws = bool(cfg.draws)
        except ValueError as err:
            raise ConfigError("draws", f"{cfg.draws}: {err}", "an MC-dropout row") from None
    if cfg.predictive_first is not None:
        task.predictive_first = bool(cfg.predictive_first)
    if not is_ddp_worker():
        atomic_write_text(folder.path / CONFIG_FILE, OmegaConf.to_yaml(plain(cfg)))
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    kind = task.stream
    odometry = meta["odometry"] if (kind == "ego" or task.ego is not None) else None
    use_flow = kind == "box" and bool(getattr(task.box, "flow_dim", 0))
    dm = WindowDataModule(
        data_cfg, kind, odometry, use_flow, modes=eval_modes(task.k), test_split=cfg.split
    )
    dm.prepare_data()
    dm.setup()
    _same_steps(meta, dm, checkpoint_file)
    _check_seen_videos(cfg.split, meta, trained_data, data_cfg, dm.data, cfg.data is None)
    if kind == "box":
        if use_flow and not dm.use_flow:
            raise ConfigError("data", "has no flow", "data with flow for this model")
        task.use_image_size(dm.data.image_size)
        if task.ego is None and cfg.prior != PriorSource.model:
            raise ConfigError(
                "prior", f"{cfg.prior} for a row without an ego prior", "a row with one (RNN-AE)"
            )
        task.prior_source = PriorSource(cfg.prior)
    elif cfg.prior != PriorSource.model:
        raise ConfigError("prior", f"{cfg.prior} for a Table I row", "a Table II row's checkpoint")
    trainer = L.Trainer(
        **{k: v for k, v in OmegaConf.to_container(cfg.trainer).items() if k != "max_epochs"},
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        use_distributed_sampler=False,  # as in training: our samplers shard by rank
    )
    seed = int(cfg.seed if cfg.seed is not None else meta.get("seed", 0))
    scored = {kind: _score(trainer, task, dm, seed)}
    if kind == "box" and task.ego is not None and data_cfg.split.test_all:
        log.warning(
            "the row's ego stream is not scored: its spread is calibrated on the data's "
            "validation split (as training calibrates it), and data.split.test_all leaves none"
        )
    elif kind == "box" and task.ego is not None:  # its ego stream too, as training scored it
        ego_dm = WindowDataModule(
            data_cfg, "ego", odometry, modes=eval_modes(task.k), test_split=cfg.split
        )
        ego_dm.prepare_data()
        ego_dm.setup()
        ego_task = ego_task_of(task, odometry, float(ego_dm.data.dt))
        torch.manual_seed(seed_for(seed, "calibrate", "ego"))
        ego_task.calibrate(ego_dm)
        scored["ego"] = _score(trainer, ego_task, ego_dm, seed)
    payload = {
        "experiment": meta.get("experiment"),
        "seed": meta.get("seed"),
        "evaluated": {
            "ckpt": checkpoint_file,
            "split": cfg.split,
            "prior": cfg.prior if kind == "box" and task.ego is not None else None,
            "k": task.k,
            "masks": task.masks,
            "draws": task.draws,
            "predictive_first": task.predictive_first,
            "trained_config_hash": meta.get("config_hash"),
            "folder": str(folder.path),
        },
        "data": dm.data.description,
        "k": task.k,
        "git_rev": git_revision(),
        "runtime_s": round(time.perf_counter() - started, 2),
        **{stream: results for stream, (results, _) in scored.items()},
        "min_error_vs_k": {s: curve for s, (_, curve) in scored.items() if curve},
    }
    if not is_ddp_worker():  # every process has the synchronised numbers
        atomic_write_json(folder.path / METRICS_FILE, payload)
    return payload


def _score(trainer: Any, task: Any, dm: WindowDataModule, seed: int) -> tuple[dict, dict | None]:
    """The task's test results on the data module's test split (seeded as the training run's
    test of that stream) and its min-error-vs-K curve."""
    torch.manual_seed(seed_for(seed, f"test_{task.stream}"))
    with lightning_settings():
        trainer.test(task, datamodule=dm, verbose=False)
    results = task.test_results()
    results["per_video"] = task.per_video()
    if task.stream == "box":
        results["flow"] = dm.use_flow
    return results, task.test_curve_results()


def ego_task_of(task: Any, odometry: str, dt: float) -> EgoTask:
    """A Table II row's ego stream as a Table I task (its weights and normalisation; the
    distribution fitted on validation as training fits it), so eval scores both streams."""
    ego = EgoTask(
        task.hparams.ego_net,
        k=task.k,
        masks=task.masks,
        draws=task.draws or task.ego_fitted,  # a fitted stream's forecast is never drawn
        predictive_first=task.predictive_first,
        dt=dt,
        odometry=odometry,
        meta=task.hparams.meta,
    )
    ego.model.load_state_dict(task.ego.state_dict())
    ego.prepared = True
    return ego
