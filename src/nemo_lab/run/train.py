"""One row of a paper table, end to end: data -> (ego pre-training) -> (joint training) -> test
-> ``metrics.json`` in the run folder. Nothing Hydra-specific below ``run``'s signature."""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.fabric.utilities.rank_zero import rank_zero_only
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.files import atomic_write_json, atomic_write_text
from nemo_lab.core.runfolder import git_revision
from nemo_lab.data.datamodule import WindowDataModule
from nemo_lab.lit.box_task import BoxTask
from nemo_lab.lit.ego_task import EgoTask
from nemo_lab.models.build import make_box, make_ego
from nemo_lab.models.ego import ConstVelEgo, EgoMotionNet
from nemo_lab.models.fol import ConstVelBox, FOLNet
from nemo_lab.run.schema import Odometry, Prior, Stream, Uncertainty

log = logging.getLogger(__name__)


def seed_for(seed: int, *tags: object) -> int:
    """A seed that depends only on the run's seed and where it is used (stage, epoch, ...)."""
    digest = hashlib.sha256(repr((seed, *tags)).encode()).digest()
    return int.from_bytes(digest[:4], "little")


class EpochSeed(L.Callback):
    """Reseed torch at every epoch start from (seed, stage, epoch): dropout masks and sampled
    noise of an epoch do not depend on what ran before, so a resumed run replays it exactly."""

    def __init__(self, seed: int, stage: str):
        self.seed, self.stage = seed, stage

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        torch.manual_seed(seed_for(self.seed, self.stage, trainer.current_epoch))


def _trainer(
    cfg: DictConfig, output_dir: Path, stage: str, max_epochs: int, monitor: str | None
) -> tuple[L.Trainer, ModelCheckpoint | None]:
    loggers = []
    if cfg.logger.csv:
        loggers.append(CSVLogger(save_dir=str(output_dir), name="csv", version=stage))
    if cfg.logger.tensorboard:
        loggers.append(
            TensorBoardLogger(save_dir=str(output_dir), name="tensorboard", version=stage)
        )
    callbacks: list[L.Callback] = [EpochSeed(int(cfg.seed), stage)]
    checkpoint = None
    if monitor is not None:
        checkpoint = ModelCheckpoint(
            dirpath=str(output_dir / "checkpoints" / stage),
            monitor=monitor,
            mode="min",
            save_top_k=1,
            save_last=True,
            filename="best-{epoch:03d}",
        )
        callbacks.append(checkpoint)
    options = OmegaConf.to_container(cfg.trainer, resolve=True)
    options["max_epochs"] = max_epochs
    trainer = L.Trainer(
        **options,
        logger=loggers or False,
        callbacks=callbacks,
        use_distributed_sampler=False,  # our samplers shard by rank without padding
        default_root_dir=str(output_dir),
        enable_model_summary=False,
    )
    return trainer, checkpoint


def _resume_path(cfg: DictConfig, output_dir: Path, stage: str) -> str | None:
    """``ckpt_path=last`` resumes each stage from this run folder's own last checkpoint."""
    if cfg.ckpt_path is None:
        return None
    if str(cfg.ckpt_path) == "last":
        last = output_dir / "checkpoints" / stage / "last.ckpt"
        return str(last) if last.is_file() else None
    return str(cfg.ckpt_path)


def _fit(
    cfg: DictConfig,
    task: L.LightningModule,
    datamodule: WindowDataModule,
    output_dir: Path,
    stage: str,
    epochs: int,
) -> dict[str, Any]:
    """Train one stage; restore its best checkpoint; return the best validation score."""
    trainer, checkpoint = _trainer(cfg, output_dir, stage, epochs, monitor=task.monitor)
    trainer.fit(task, datamodule=datamodule, ckpt_path=_resume_path(cfg, output_dir, stage))
    best = {"stage": stage, "monitor": task.monitor, "value": None}
    if checkpoint is not None and checkpoint.best_model_path:
        state = torch.load(checkpoint.best_model_path, map_location="cpu", weights_only=True)
        task.load_state_dict(state["state_dict"])
        log.info("%s: restored best checkpoint %s", stage, checkpoint.best_model_path)
        best["value"] = float(checkpoint.best_model_score)
    return best


def _test(
    cfg: DictConfig,
    task: L.LightningModule,
    datamodule: WindowDataModule,
    output_dir: Path,
    stage: str,
) -> None:
    trainer, _ = _trainer(cfg, output_dir, stage, 1, monitor=None)
    torch.manual_seed(seed_for(int(cfg.seed), stage))
    trainer.test(task, datamodule=datamodule, verbose=False)


def build_ego(cfg: DictConfig, datamodule: WindowDataModule) -> EgoMotionNet:
    """The row's ``EgoMotionNet``, normalised on the training split."""
    net = make_ego(cfg)
    train = datamodule.sets["train"].tensors
    net.norm.fit(torch.cat([train["ego_past"], train["ego_future"]], 1))
    return net


def build_box(cfg: DictConfig, datamodule: WindowDataModule, ego_dim: int) -> FOLNet:
    """The row's ``FOLNet`` (flow encoder when the data has flow), normalised on train."""
    flow_dim = datamodule.sets["train"].tensors["flow_past"].shape[-1] if datamodule.use_flow else 0
    net = make_box(cfg, datamodule.data.image_size, flow_dim, ego_dim)
    net.fit_normalisation(datamodule.sets["train"].tensors)
    return net


def make_box_task(cfg: DictConfig, box: FOLNet, ego: EgoMotionNet | None) -> BoxTask:
    """The Table II task of a row: uncertainty, learning-rate schedules, loss weights."""
    box_unc = Uncertainty(str(cfg.box.uncertainty))
    ego_unc = Uncertainty(str(cfg.ego.uncertainty))
    return BoxTask(
        box,
        ego,
        k=cfg.k,
        box_aleatoric=box_unc.has_aleatoric,
        box_epistemic=box_unc.has_epistemic,
        ego_aleatoric=ego_unc.has_aleatoric,
        ego_epistemic=ego_unc.has_epistemic,
        box_lr=cfg.box.lr,
        box_lr_step_epochs=cfg.box.lr_step_epochs,
        box_lr_gamma=cfg.box.lr_gamma,
        ego_lr=cfg.ego.lr,
        ego_lr_step_epochs=cfg.ego.lr_step_epochs,
        ego_lr_gamma=cfg.ego.lr_gamma,
        ego_weight=cfg.box.ego_loss_weight,
        box_weight=cfg.box.box_loss_weight,
        box_teacher_forcing=cfg.box.teacher_forcing,
        ego_teacher_forcing=cfg.ego.teacher_forcing,
    )


def _ego_task(cfg: DictConfig, model: EgoMotionNet | ConstVelEgo, dt: float) -> EgoTask:
    """Const-Vel has no uncertainty whatever the config says: it is one deterministic guess."""
    uncertainty = Uncertainty(str(cfg.ego.uncertainty))
    if isinstance(model, ConstVelEgo):
        uncertainty = Uncertainty.none
    return EgoTask(
        model,
        k=cfg.k,
        dt=dt,
        aleatoric=uncertainty.has_aleatoric,
        epistemic=uncertainty.has_epistemic,
        in_metres=Odometry(str(cfg.ego.source)) is Odometry.imu,
        lr=cfg.ego.lr,
        lr_step_epochs=cfg.ego.lr_step_epochs,
        lr_gamma=cfg.ego.lr_gamma,
        teacher_forcing=cfg.ego.teacher_forcing,
    )


def run(cfg: DictConfig, output_dir: str | Path, experiment: str | None = None) -> dict[str, Any]:
    """Train and test the row ``cfg`` describes; write and return its ``metrics.json`` payload."""
    started = time.perf_counter()
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    saved = output_dir / ".hydra" / "config.yaml"
    if not saved.is_file():  # called without Hydra (tests, notebooks): keep the config anyway
        atomic_write_text(saved, OmegaConf.to_yaml(cfg, resolve=True))
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    ego_stream, box_stream = Stream(str(cfg.ego.stream)), Stream(str(cfg.box.stream))
    if ego_stream is Stream.none and box_stream is Stream.none:
        raise ValueError(
            "the config has neither an ego nor a box stream: pick +experiment=NAME "
            "(see conf/experiment/)"
        )
    with_prior = box_stream is Stream.rnn and Prior(str(cfg.box.prior)) is Prior.ego
    if with_prior and ego_stream is not Stream.rnn:
        raise ValueError("box.prior=ego needs ego.stream=rnn")
    source = Odometry(str(cfg.ego.source)).value
    results: dict[str, Any] = {}
    best_val: dict[str, Any] | None = None  # best validation score of the last trained stage
    curves: dict[str, dict[str, list[float]] | None] = {}

    ego_dm = box_dm = None
    ego_model: EgoMotionNet | ConstVelEgo | None = None
    if ego_stream is not Stream.none:
        ego_dm = WindowDataModule(cfg.data, "ego", source, seed=cfg.seed)
        ego_dm.setup()
        if ego_stream is Stream.const_vel:
            ego_model = ConstVelEgo(cfg.data.t_pred)
        else:
            torch.manual_seed(seed_for(int(cfg.seed), "init ego"))
            ego_model = build_ego(cfg, ego_dm)
            ego_task = _ego_task(cfg, ego_model, ego_dm.data.dt)
            best_val = _fit(cfg, ego_task, ego_dm, output_dir, "ego", cfg.ego.epochs)

    if box_stream is not Stream.none:
        box_dm = WindowDataModule(
            cfg.data, "box", source if with_prior else None, use_flow=cfg.box.flow, seed=cfg.seed
        )
        box_dm.setup()
        if box_stream is Stream.const_vel:
            box_task = BoxTask(
                ConstVelBox(cfg.data.t_pred, cfg.box.scaling),
                k=cfg.k,
                box_aleatoric=False,
                box_epistemic=False,
            )
        else:
            ego_net = ego_model if with_prior else None
            torch.manual_seed(seed_for(int(cfg.seed), "init box"))
            box_net = build_box(cfg, box_dm, ego_net.dim if ego_net is not None else 0)
            box_task = make_box_task(cfg, box_net, ego_net)
            best_val = _fit(
                cfg,
                box_task,
                box_dm,
                output_dir,
                "joint" if ego_net is not None else "box",
                cfg.trainer.max_epochs,
            )
        _test(cfg, box_task, box_dm, output_dir, "test_box")
        results["box"] = box_task.test_results()
        results["box"]["flow"] = box_dm.use_flow
        curves["box"] = box_task.test_curve_results()
    if ego_dm is not None:
        ego_task = _ego_task(cfg, ego_model, ego_dm.data.dt)
        _test(cfg, ego_task, ego_dm, output_dir, "test_ego")
        results["ego"] = ego_task.test_results()
        curves["ego"] = ego_task.test_curve_results()
    if cfg.figures and rank_zero_only.rank == 0:
        _write_figures(
            output_dir / "figures",
            experiment or cfg.task_name,
            ego_task if ego_dm is not None else None,
            ego_dm,
            box_task if box_dm is not None else None,
            box_dm,
            curves,
        )

    data = (ego_dm or box_dm).data.description
    payload = {
        "experiment": experiment or cfg.task_name,
        "seed": int(cfg.seed),
        "data": data,
        "k": int(cfg.k),
        "git_rev": git_revision(),
        "runtime_s": round(time.perf_counter() - started, 2),
        **{key: results[key] for key in ("ego", "box") if key in results},
        "min_error_vs_k": {k: v for k, v in curves.items() if v is not None},
        "best_val": best_val,
    }
    if rank_zero_only.rank == 0:  # under DDP every process has the synchronised numbers
        atomic_write_json(output_dir / "metrics.json", payload)
        log.info("wrote %s", output_dir / "metrics.json")
    return payload


def _examples(score: torch.Tensor, count: int = 3) -> torch.Tensor:
    """Indices of the most interesting windows: the highest, a middle and the lowest score."""
    order = torch.argsort(score, descending=True)
    return order[torch.tensor([0, len(order) // 2, len(order) - 1])][:count]


@torch.no_grad()
def _write_figures(
    folder: Path,
    name: str,
    ego_task: EgoTask | None,
    ego_dm: WindowDataModule | None,
    box_task: BoxTask | None,
    box_dm: WindowDataModule | None,
    curves: dict[str, Any],
) -> None:
    """The run's figures: ego forecasts with +-1 sigma, box modes on the canvas, min error vs K."""
    from nemo_lab.core.geometry import xyxy_to_cxcywh
    from nemo_lab.viz.figures import box_forecast_figure, ego_forecast_figure, min_error_vs_k_figure

    if ego_task is not None and ego_task.in_metres:
        ego_task.eval()
        test = ego_dm.sets["test"].tensors
        past, future = test["ego_past"], test["ego_future"]
        pick = _examples(future[..., 1].abs().sum(1) + (future[:, -1, 0] - past[:, -1, 0]).abs())
        lines = {"Const-Vel": (ConstVelEgo(future.shape[1])(past[pick]).values[:, 0].numpy(), None)}
        forecast = ego_task.forecast(past[pick])
        predictive = forecast.predictive(0)
        if predictive is None:
            lines[name] = (forecast.values[:, 0].numpy(), None)
        else:
            mean, cov = predictive
            std = torch.sqrt(torch.diagonal(cov, dim1=-2, dim2=-1).clamp_min(0))
            lines[name] = (mean.numpy(), std.numpy())
        ego_forecast_figure(
            folder / "ego_forecast.png",
            ego_task.dt,
            past[pick].numpy(),
            future[pick].numpy(),
            lines,
        )
    if box_task is not None:
        box_task.eval()
        test = box_dm.sets["test"].tensors
        target = xyxy_to_cxcywh(test["box_future"])
        motion = torch.linalg.vector_norm(target[:, -1, :2] - target[:, 0, :2], dim=-1)
        pick = _examples(motion)
        batch = {key: value[pick] for key, value in test.items()}
        modes = box_task.forecast(batch).values
        box_forecast_figure(
            folder / "box_forecast.png",
            box_dm.data.image_size,
            xyxy_to_cxcywh(batch["box_past"]).numpy(),
            target[pick].numpy(),
            modes.numpy(),
            name,
        )
    for stream, unit in (("box", "px"), ("ego", "m")):
        if curves.get(stream):
            min_error_vs_k_figure(
                folder / f"min_error_vs_k_{stream}.png", {name: curves[stream]}, unit
            )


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
        ]
        lines.append(f"  {stream:<4} " + "  ".join(cells))
    return "\n".join(lines)
