"""Start-up checks of a composed config, before any data is read or any file written.

The structured schema (``run/schema.py``) already caught unknown keys and wrong types at compose
time. Here: values that are legal types but mean nothing or "forever" (non-positive epochs,
``max_epochs=-1``, an empty batch, ...), and every ``_target_`` node against its target's
signature, so ``ego.net.hiden_dim: 8`` in an experiment file fails now, naming the key.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterator
from typing import Any

from hydra.utils import get_object
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import InterpolationResolutionError

from nemo_lab.core.arguments import checked_arguments
from nemo_lab.core.cpus import check_threads
from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.instantiate import build, plain
from nemo_lab.core.seeding import check_seed
from nemo_lab.data.datamodule import check_data_values, eval_batch_size
from nemo_lab.data.splits import check_split
from nemo_lab.data.synthetic.config import check_world
from nemo_lab.run.build import (
    eval_modes,
    has_prior,
    interval_divides,
    stage_epochs,
    validation_interval,
)
from nemo_lab.run.trainer_checks import check_callbacks, check_trainer


def _is_number(value: Any) -> bool:
    """A number a setting can take: not a bool (``true`` is 1 to Python), not text (a quoted
    ``'0.2'`` had ended in a TypeError traceback where it was compared)."""
    return not isinstance(value, bool) and isinstance(value, int | float)


def _positive(cfg: DictConfig, key: str, allow_zero: bool = False) -> None:
    value = OmegaConf.select(cfg, key)
    if value is None:
        return
    low = 0 if allow_zero else 1
    if not _is_number(value) or value < low:
        raise ConfigError(key, f"{value!r}", f"a number >= {low}")


def _fraction(cfg: DictConfig, key: str, high_inclusive: bool = False) -> None:
    value = OmegaConf.select(cfg, key)
    if value is None:
        return
    ok = _is_number(value) and (0 <= value <= 1 if high_inclusive else 0 <= value < 1)
    if not ok:
        raise ConfigError(
            key, f"{value!r}", "a fraction in [0, 1" + ("]" if high_inclusive else ")")
        )


def _last_epoch_validated(cfg: DictConfig, stream: str) -> None:
    """A stage keeps the checkpoint its validations score best, so its last epoch must be one
    of them: the interval has to divide the stage's epochs."""
    epochs = stage_epochs(cfg, stream)
    every = validation_interval(cfg, stream)
    if not interval_divides(every, epochs):
        own = OmegaConf.select(cfg, f"{stream}.validate_every") is not None
        key = f"{stream}.validate_every" if own else "trainer.check_val_every_n_epoch"
        raise ConfigError(
            key,
            f"{every} with {epochs} epochs",
            "an interval that divides the stage's epochs (else its last epoch is never "
            "validated and its weights are never a candidate for the kept checkpoint)",
        )
    least = OmegaConf.select(cfg, "trainer.min_epochs")  # +trainer.min_epochs: Lightning's own
    if least is not None and least > epochs:  # the stage's epochs had won without a word
        raise ConfigError(
            "trainer.min_epochs", f"{least} with {epochs} epochs of {stream}", "at most its epochs"
        )


def _patience_has_a_stopper(cfg: DictConfig, stream: str) -> None:
    """A stream's own ``patience`` needs a callback that takes one (early stopping): without
    it the stage would train every epoch and the setting would mean nothing."""
    if OmegaConf.select(cfg, f"{stream}.patience") is None:
        return
    callbacks = (cfg.callbacks or {}).values()
    if not any("patience" in (node.get("_stage_") or []) for node in callbacks):
        raise ConfigError(
            f"{stream}.patience",
            "set without an early-stopping callback",
            "callbacks=early_stopping (a callback whose _stage_ takes a patience), or "
            f"{stream}.patience=null",
        )


# A net's settings that another key or the data decides (None: the data, when the net is built).
# The configs interpolate the first three; given on the net, those had ended in a shape error
# after the data was read, and the data's had been replaced without a word.
DECIDED_ELSEWHERE = {
    "t_pred": "data.t_pred",
    "dim": "ego.odometry.dim",
    "ego_dim": "ego.odometry.dim",
    "image_size": None,
    "flow_dim": None,
}


def _decided_elsewhere(cfg: DictConfig, stream: str) -> None:
    for key, source in DECIDED_ELSEWHERE.items():
        value = OmegaConf.select(cfg, f"{stream}.net.{key}")
        if value is None:
            continue
        if source is None:
            raise ConfigError(f"{stream}.net.{key}", f"{value!r}", "no value: the data's")
        if key == "ego_dim" and not has_prior(cfg):  # no ego prior: no ego features a step
            expected, source = 0, "box.prior=none"
        else:
            expected = OmegaConf.select(cfg, source)
        if value != expected:
            raise ConfigError(f"{stream}.net.{key}", f"{value!r}", f"{expected!r} ({source})")


def check_values(cfg: DictConfig) -> None:
    """Refuse values that cannot run or would never end."""
    _positive(cfg, "k")
    check_data_values(cfg.data)
    eval_batch_size(cfg.data, eval_modes(cfg.k))  # refuses a K no evaluation batch can hold
    _positive(cfg, "trainer.log_every_n_steps")
    for key in ("trainer.check_val_every_n_epoch", "trainer.accumulate_grad_batches"):
        _positive(cfg, key)
    check_threads(OmegaConf.select(cfg, "threads"))
    check_seed(OmegaConf.select(cfg, "seed"))
    check_callbacks(cfg)
    learned = [s for s in ("ego", "box") if OmegaConf.select(cfg, f"{s}.stream") == "rnn"]
    for stream in learned:
        _positive(cfg, f"{stream}.epochs")
        for key in ("batch_size", "validate_every", "patience"):
            _positive(cfg, f"{stream}.{key}")  # unset (None): the stage's default
        _patience_has_a_stopper(cfg, stream)
        for size in ("embed_dim", "hidden_dim"):
            _positive(cfg, f"{stream}.size.{size}")
            if OmegaConf.select(cfg, f"{stream}.net.{size}") is not None:
                raise ConfigError(
                    f"{stream}.net.{size}",
                    "a size set on the net",
                    f"{stream}.size.{size}, the one key of it (presets set it there too)",
                )
        _decided_elsewhere(cfg, stream)
        _fraction(cfg, f"{stream}.net.dropout")
        _fraction(cfg, f"{stream}.net.nll_beta", high_inclusive=True)
        lr = OmegaConf.select(cfg, f"{stream}.optimizer.lr")
        if lr is not None and not (_is_number(lr) and lr > 0):
            raise ConfigError(f"{stream}.optimizer.lr", f"{lr!r}", "a positive learning rate")
    table_1 = OmegaConf.select(cfg, "box.stream") == "none"
    if table_1 and OmegaConf.select(cfg, "ego.odometry.source") == "orb":
        raise ConfigError(  # it had trained and written a metrics.json of None
            "ego/odometry",
            "orb on a Table I row: ORB steps are up to scale, so its forecast has no path in "
            "metres to score",
            "ego/odometry=imu, or a Table II row reading ORB as its prior (experiment=rnn_p_orb)",
        )
    masks = OmegaConf.select(cfg, "sampler.masks")
    if masks is not None and not any(OmegaConf.select(cfg, f"{s}.net.mc_dropout") for s in learned):
        raise ConfigError(  # it would be recorded in the run's config and change nothing
            "sampler.masks", f"{masks} for a row without MC dropout", "an MC-dropout row or null"
        )
    teacher = OmegaConf.select(cfg, "sampler.teacher")
    probabilities = [isinstance(p, int | float) and 0 <= p <= 1 for p in teacher or ()]
    if teacher is not None and (len(teacher) != 2 or not all(probabilities)):
        raise ConfigError(
            "sampler.teacher", f"{list(teacher)}", "[start, end] probabilities in [0, 1]"
        )
    max_epochs = OmegaConf.select(cfg, "trainer.max_epochs")
    if max_epochs is not None:
        _positive(cfg, "trainer.max_epochs")
    for stream in learned:
        _last_epoch_validated(cfg, stream)
    clip = OmegaConf.select(cfg, "trainer.gradient_clip_val")
    if clip is not None and not (_is_number(clip) and clip >= 0):  # -1 reversed the steps
        raise ConfigError("trainer.gradient_clip_val", f"{clip!r}", ">= 0 (0 or null: no clipping)")
    max_steps = OmegaConf.select(cfg, "trainer.max_steps")
    if max_steps != -1:
        _positive(cfg, "trainer.max_steps")
    for key in ("limit_train_batches", "limit_val_batches", "limit_test_batches"):
        value = OmegaConf.select(cfg, f"trainer.{key}")
        if not _is_number(value) or value <= 0:
            raise ConfigError(
                f"trainer.{key}", f"{value!r}", "a fraction in (0, 1] or batches >= 1"
            )
    world = OmegaConf.select(cfg, "data.synthetic")
    if cfg.data.source == "synthetic" and world is not None:
        check_world(world, "data.synthetic", min_videos=3)  # train, val and test a video each
    split = OmegaConf.select(cfg, "data.split")
    if split is not None:  # before the data is read; loading checks it for eval too
        check_split(split.val_fraction, split.test_fraction, split.seed)
        if split.test_all:
            raise ConfigError(
                "data.split.test_all",
                "true: every video tests, none trains or validates",
                "false to train (test_all is for nemo-lab eval of data a model never saw)",
            )


def _targets(node: Any, path: str) -> Iterator[tuple[str, DictConfig]]:
    if OmegaConf.is_config(node) and (node._is_none() or node._is_missing()):
        return
    if isinstance(node, DictConfig):
        if "_target_" in node:
            yield path, node
        for key in node:
            if not str(key).startswith("_"):
                yield from _targets(node._get_node(key), f"{path}.{key}" if path else str(key))
    elif isinstance(node, ListConfig):
        for i, item in enumerate(node):
            yield from _targets(item, f"{path}[{i}]")


def check_targets(cfg: DictConfig, skip: tuple[str, ...] = ("hydra",)) -> None:
    """Every ``_target_`` importable, and every key of its node a parameter of it."""
    for path, node in _targets(cfg, ""):
        if path.split(".")[0] in skip:
            continue
        try:
            target = get_object(str(node._target_))
        except Exception as err:  # Hydra raises plain ImportError/ValueError variants
            raise ConfigError(f"{path}._target_", f"cannot import {node._target_}") from err
        _check_requirement(path, target)
        try:
            params = inspect.signature(target).parameters
        except (TypeError, ValueError):
            continue  # a builtin without a signature: let instantiate judge
        if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
            continue
        for key in node:
            if not str(key).startswith("_") and key not in params:
                raise ConfigError(
                    f"{path}.{key}",
                    f"not a parameter of {node._target_}",
                    "one of " + ", ".join(p for p in params if p not in ("self", "args")),
                )


def _check_requirement(path: str, target: Any) -> None:
    """Lightning's optional loggers (wandb, mlflow, comet, neptune) name their package in a
    module flag ``_<NAME>_AVAILABLE``: a missing package is an error now, not after training."""
    name = getattr(target, "__name__", "")
    if not name.endswith("Logger"):
        return
    module = inspect.getmodule(target)
    available = getattr(module, f"_{name.removesuffix('Logger').upper()}_AVAILABLE", True)
    if not available:
        raise ConfigError(path, f"needs a package that is not installed: {available}")


def check_resolves(cfg: DictConfig) -> None:
    """Every interpolation resolves: a profile's ``${...}`` may name a key some row lacks (a
    baseline row has no net sizes). Refused here, naming the key, so the start-up test of every
    table row under every profile (tests/test_config.py) catches it before a sweep does."""
    try:
        plain(cfg)
    except InterpolationResolutionError as err:
        key = getattr(err, "full_key", None) or "an interpolation"
        reason = str(err).splitlines()[0]
        raise ConfigError(key, reason, "a value, or an interpolation this row can resolve") from err


def check_training_settings(cfg: DictConfig) -> None:
    """Before any data is read: each stream's task arguments against their annotations (a
    loss weight, a schedule of probabilities; training had taken any, and only the checkpoint
    reader refused them), and a learned stream's optimiser tried on one parameter (torch's own
    checks, such as a negative weight decay) and its schedule built."""
    import torch

    for stream in ("ego", "box"):
        node = OmegaConf.select(cfg, f"{stream}.task")
        if node is not None and not isinstance(node, DictConfig):  # ego.task=0: a TypeError
            raise ConfigError(f"{stream}.task", f"{node!r}", "a task's config (_target_: ...)")
        if node is not None and "_target_" in node:
            given = {k: v for k, v in plain(node).items() if not str(k).startswith("_")}
            target = get_object(str(node._target_))
            skip = tuple(p for p in inspect.signature(target).parameters if p not in given)
            try:
                checked_arguments(target, given, "config", f"{stream}.task", skip=skip)
            except DataError as err:
                raise ConfigError(err.field, err.problem, err.expected) from None
        if OmegaConf.select(cfg, f"{stream}.stream") != "rnn":
            continue
        optimizer = build(cfg[stream].optimizer, f"{stream}.optimizer")
        try:
            optimizer([torch.nn.Parameter(torch.zeros(1))])
        except (TypeError, ValueError) as err:
            raise ConfigError(f"{stream}.optimizer", f"torch refuses it ({err})") from None
        build(cfg[stream].lr_schedule, f"{stream}.lr_schedule")


def check_output_dir(cfg: DictConfig) -> None:
    """``paths.output_dir`` is each run's own folder, set by the run: a given one had been
    replaced without a word (``train`` and ``eval``)."""
    if OmegaConf.select(cfg, "paths.output_dir") is not None:
        raise ConfigError(
            "paths.output_dir",
            "given, but each run sets it to its own folder",
            "hydra.run.dir=DIR (a sweep's: hydra.sweep.dir=DIR)",
        )


def check_config(cfg: DictConfig) -> None:
    check_output_dir(cfg)
    check_resolves(cfg)
    check_values(cfg)
    check_trainer(cfg.trainer)
    check_targets(cfg)
    check_training_settings(cfg)
