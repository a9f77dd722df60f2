"""Shared fixtures: a per-session dataset cache, composed configs, and a tiny synthetic world."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

_CACHE = Path(tempfile.mkdtemp(prefix="nemo_lab_test_cache_"))
os.environ["NEMO_LAB_CACHE"] = str(_CACHE)

from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.core.hydra_config import HydraConfig  # noqa: E402
from omegaconf import DictConfig, open_dict  # noqa: E402

from nemo_lab.core.runfolder import CONFIG_DIR  # noqa: E402
from nemo_lab.data.synthetic.config import WorldConfig  # noqa: E402
from nemo_lab.data.synthetic.generate import generate_world  # noqa: E402
from nemo_lab.run.overrides import normalise_overrides  # noqa: E402
from nemo_lab.run.schema import EvalConfig, TrainConfig, register_configs  # noqa: E402

register_configs()
SHARED_KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti_tracking"


def compose_config(*overrides: str, config: str = "train") -> DictConfig:
    """The config as ``python -m nemo_lab OVERRIDES`` (or ``nemo-lab eval``) would see it: the
    run's Hydra config is set first (as the app does), so ``task_name`` is the experiment's."""
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        schema = EvalConfig if config == "eval" else TrainConfig
        argv = normalise_overrides(list(overrides), schema)
        cfg = compose(config, overrides=argv, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        cfg.task_name = str(cfg.task_name)  # resolved now, while this config's Hydra config is set
        del cfg["hydra"]
    return cfg


TINY_WORLD = WorldConfig(videos=6, min_frames=50, max_frames=60, agents_per_video=8, seed=3)


def pytest_unconfigure(config):
    """The dataset cache of this test session goes when the session ends (nothing left in /tmp)."""
    shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def tiny_recordings():
    return generate_world(TINY_WORLD)
