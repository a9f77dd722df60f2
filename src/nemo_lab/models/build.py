"""The models of a row, built from its config: the one place that maps config to constructor
arguments (training builds them this way, and so does loading a checkpoint)."""

from __future__ import annotations

from omegaconf import DictConfig

from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fol import FOLNet
from nemo_lab.run.schema import Odometry, Uncertainty


def _uncertainty(value: str, dropout: float) -> dict[str, object]:
    """Head and dropout of a stream: Gaussian for aleatoric rows, MC dropout for epistemic."""
    uncertainty = Uncertainty(str(value))
    return {
        "gaussian": uncertainty.has_aleatoric,
        "dropout": dropout if uncertainty.has_epistemic else 0.0,
        "mc_dropout": uncertainty.has_epistemic,
    }


def make_ego(cfg: DictConfig) -> EgoMotionNet:
    """The ego stream: 2 inputs/outputs for IMU odometry, 3 for ORB; Gaussian head for
    aleatoric rows, dropout (kept on at test) only for epistemic rows."""
    dim = 2 if Odometry(str(cfg.ego.source)) is Odometry.imu else 3
    return EgoMotionNet(
        dim,
        cfg.data.t_pred,
        cfg.ego.embed_dim,
        cfg.ego.hidden_dim,
        **_uncertainty(cfg.ego.uncertainty, cfg.ego.dropout),
    )


def make_box(cfg: DictConfig, image_size: tuple[int, int], flow_dim: int, ego_dim: int) -> FOLNet:
    """The box stream; ``flow_dim`` 0 leaves out the flow encoder, ``ego_dim`` 0 the prior."""
    return FOLNet(
        image_size,
        cfg.data.t_pred,
        cfg.box.embed_dim,
        cfg.box.hidden_dim,
        flow_dim=flow_dim,
        ego_dim=ego_dim,
        **_uncertainty(cfg.box.uncertainty, cfg.box.dropout),
    )
