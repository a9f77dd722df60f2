"""Failure-resistant sweeps: in a multirun one job's exception is recorded in its run folder
(``error.json``) and the other jobs go on; when the sweep ends, a Hydra callback reports the
failed jobs and makes the command exit non-zero."""

from __future__ import annotations

import logging
import traceback
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from nemo_lab.core.files import atomic_write_json
from nemo_lab.core.runfolder import ERROR_FILE

log = logging.getLogger(__name__)


def record_failure(
    output_dir: str | Path, experiment: str | None, seed: int, error: BaseException
) -> Path:
    """Write what went wrong into the job's run folder (atomically) and log it."""
    log.error("job failed: %s: %s", type(error).__name__, error)
    return atomic_write_json(
        Path(output_dir) / ERROR_FILE,
        {
            "experiment": experiment,
            "seed": seed,
            "error": f"{type(error).__name__}: {error}",
            "traceback": traceback.format_exception(error),
        },
    )


class ReportFailedJobs(Callback):
    """At the end of a multirun, list the jobs that left an ``error.json`` and fail the command."""

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        failed = sorted(sweep_dir.rglob(ERROR_FILE))
        if failed:
            lines = [f"  {path.parent}" for path in failed]
            # Hydra turns exceptions raised by callbacks into warnings; SystemExit gets through.
            raise SystemExit(
                f"{len(failed)} job(s) of the sweep in {sweep_dir} failed (the "
                "others finished; see error.json in each):\n" + "\n".join(lines)
            )
