"""What the benchmark measures, built as training builds it: a row's config composed from the
package's configs, its data module and task through ``run.build``."""

from __future__ import annotations

from typing import Any

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from nemo_lab.core.runfolder import CONFIG_DIR
from nemo_lab.run import build
from nemo_lab.run.overrides import normalise_overrides
from nemo_lab.run.schema import TrainConfig, register_configs


def row_config(experiment: str, cache_dir: str, *overrides: str) -> DictConfig:
    """The config ``python -m nemo_lab experiment=EXPERIMENT OVERRIDES`` would run."""
    register_configs()
    args = [f"experiment={experiment}", f"paths.cache_dir={cache_dir}", *overrides]
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        return compose("train", overrides=normalise_overrides(args, TrainConfig))


def row_tasks(cfg: DictConfig) -> dict[str, Any]:
    """The row's data modules and tasks (``ego`` and/or ``box``), normalised on train."""
    out: dict[str, Any] = {}
    for stream in ("ego", "box"):
        if cfg[stream].stream == "none":
            continue
        dm = build.data_module(cfg, stream)
        task = build.task(cfg, stream, dm, build.meta(cfg, dm.data, None, "bench"))
        if stream == "box" and task.ego is not None and "ego" in out:
            task.ego.load_state_dict(out["ego"][1].model.state_dict())
        task.prepare(dm)
        out[stream] = (dm, task)
    return out
