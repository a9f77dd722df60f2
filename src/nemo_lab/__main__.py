"""``python -m nemo_lab +experiment=rnn_ae``: train and test one row of the paper's tables."""

from __future__ import annotations

import logging

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from nemo_lab.core.runfolder import CONFIG_DIR
from nemo_lab.run.schema import register_configs
from nemo_lab.run.sweep import record_failure

register_configs()


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="train")
def main(cfg: DictConfig) -> float | None:
    """Run one row; return its best validation score (what hparams_search=optuna minimises)."""
    from nemo_lab.run.train import format_metrics, run

    # Lightning's start-up banners (accelerators, tips) otherwise print twice through Hydra.
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    hydra_cfg = HydraConfig.get()
    experiment = hydra_cfg.runtime.choices.get("experiment")
    try:
        payload = run(cfg, hydra_cfg.runtime.output_dir, experiment=experiment)
    except Exception as error:
        if hydra_cfg.mode != RunMode.MULTIRUN:
            raise
        # One failed job must not stop the sweep: record it, let the others run.
        record_failure(hydra_cfg.runtime.output_dir, experiment, cfg.seed, error)
        return None
    print(format_metrics(payload))
    best = payload.get("best_val") or {}
    return best.get("value")


if __name__ == "__main__":
    main()
