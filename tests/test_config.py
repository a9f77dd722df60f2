"""Bad configs fail at compose time, before any data is read or any training starts."""

from __future__ import annotations

import re

import pytest
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import OmegaConf

from nemo_lab.run.overrides import normalise_overrides
from nemo_lab.run.schema import EvalConfig
from tests.conftest import compose_config


@pytest.mark.parametrize(
    ("override", "error", "says"),
    [
        ("+experiment=no_such_row", MissingConfigException, "experiment/no_such_row"),
        ("data=no_such_data", MissingConfigException, "data/no_such_data"),
        ("trainer.max_epochs=ten", ConfigCompositionException, "trainer.max_epochs"),
        ("ego.hiden_dim=8", ConfigCompositionException, "ego.hiden_dim"),
        ("ego=rnn ego/uncertainty=maybe", MissingConfigException, "ego/uncertainty/maybe"),
        ("box.prior=maybe", ConfigCompositionException, "box.prior"),
        ("data.t_obs=1.5", ConfigCompositionException, "data.t_obs"),
        ("box.inputs=centred", ConfigCompositionException, "box.inputs"),
    ],
)
def test_bad_config_fails_at_compose(override, error, says):
    with pytest.raises(error) as err:
        compose_config(*override.split())
    assert says in str(err.value) or says in str(err.value.__cause__)


def test_groups_override_the_main_file_and_experiments_pick_rows():
    cfg = compose_config("experiment=rnn_ae", "debug=smoke")
    assert cfg.k == 4 and cfg.box.epochs == 1  # debug overrides the groups
    assert cfg.ego.stream == "rnn" and cfg.ego.net.gaussian and cfg.ego.net.mc_dropout
    assert cfg.box.net.gaussian and cfg.box.net.mc_dropout and cfg.box.prior == "ego"
    assert cfg.box.net.ego_dim == 2 and cfg.ego.size.hidden_dim == 16
    paper = compose_config("+experiment=rnn_ae", "profile=paper")
    assert paper.data.batch_size == 32 and paper.box.size.hidden_dim == 512
    assert paper.box.lr_schedule.factor == 0.2 and paper.ego.lr_schedule.every_epochs == 20
    orb = compose_config("experiment=rnn_p_orb")
    assert orb.ego.odometry.source == "orb" and orb.box.net.ego_dim == 3
    assert orb.box.net.inputs == "absolute"
    kitti = compose_config("experiment=rnn_np", "data=kitti", "profile=kitti")
    assert kitti.box.net.inputs == "relative"  # chosen on KITTI validation
    # the spreads chosen on the KITTI development split reach both nets
    kitti = compose_config("experiment=rnn_a", "data=kitti", "profile=kitti")
    assert (kitti.ego.net.spread_gradient, kitti.ego.net.spread_hidden) == (1.0, 0)
    assert (kitti.box.net.spread_gradient, kitti.box.net.spread_hidden) == (0.3, 64)
    # the ego forecast's spread beside the prior: RNN-AE on KITTI only (development split)
    assert not kitti.box.net.prior_spread
    assert compose_config("experiment=rnn_ae", "data=kitti", "profile=kitti").box.net.prior_spread
    assert not compose_config("experiment=rnn_ae").box.net.prior_spread


def test_a_stage_trains_at_its_own_batch_and_validates_at_its_own_interval(tmp_path):
    """``box.batch_size`` / ``box.validate_every`` reach the box stage only; early stopping's
    patience stays a number of epochs (8 epochs = 4 validations every 2nd epoch), a stream's
    own ``patience`` its stage's alone."""
    from nemo_lab.run import build

    cfg_overrides = (
        "experiment=rnn_ae",
        "debug=smoke",
        "callbacks=early_stopping",
        "callbacks.early_stopping.patience=8",
        "box.batch_size=8",
        "box.validate_every=2",
        "logger=none",
        f"paths.cache_dir={tmp_path}",
    )
    cfg = compose_config(*cfg_overrides)
    assert build.data_module(cfg, "box").train_dataloader().batch_size == 8
    ego_dm = build.data_module(cfg, "ego")
    assert ego_dm.train_dataloader().batch_size == cfg.data.batch_size != 8
    assert ego_dm.val_dataloader().batch_sampler.batch_size == cfg.data.eval_batch_size
    for stage, every, patience in (("ego", 1, 8), ("joint", 2, 4)):
        trainer, _ = build.trainer(cfg, tmp_path / stage, stage, 3, "val/ade_px")
        assert trainer.check_val_every_n_epoch == every
        assert trainer.early_stopping_callback.patience == patience
    own = compose_config(*cfg_overrides, "ego.patience=5", "box.patience=6")
    for stage, patience in (("ego", 5), ("joint", 3)):
        trainer, _ = build.trainer(own, tmp_path / f"own_{stage}", stage, 3, "val/ade_px")
        assert trainer.early_stopping_callback.patience == patience
    # A stage shorter than its interval validates once, at its end (smoke: 1 epoch).
    assert cfg.box.epochs == 1 and build.validation_interval(cfg, "box") == 1
    synthetic = compose_config("experiment=rnn_ae")
    assert (synthetic.box.validate_every, synthetic.ego.validate_every) == (2, None)
    kitti = compose_config("experiment=rnn_ae", "data=kitti", "profile=kitti")
    assert (kitti.box.batch_size, kitti.box.validate_every) == (64, 4)
    assert kitti.box.optimizer.lr == 1.4e-3 and kitti.ego.optimizer.lr == 1e-3
    assert (kitti.ego.batch_size, kitti.ego.validate_every) == (None, None)
    assert kitti.ego.patience == kitti.ego.epochs and kitti.box.patience is None


def test_training_batches_of_whole_scenes_are_a_data_setting(tmp_path):
    """``data.train_batches=scenes`` gives the box stage batches of whole scenes (fewer ego
    pasts than windows a batch); a value that is not a choice is refused when composed."""
    from hydra.errors import ConfigCompositionException

    from nemo_lab.data.samplers import ShuffledSceneBatches
    from nemo_lab.run import build

    common = ("experiment=rnn_a", "debug=smoke", f"paths.cache_dir={tmp_path}")
    cfg = compose_config(*common, "data.train_batches=scenes")
    dm = build.data_module(cfg, "box")
    loader = dm.train_dataloader()
    assert isinstance(loader.batch_sampler, ShuffledSceneBatches)
    batch = next(iter(loader))
    assert len(batch.scene.unique()) < len(batch)
    default = build.data_module(compose_config(*common), "box").train_dataloader()
    assert not isinstance(default.batch_sampler, ShuffledSceneBatches)
    with pytest.raises(ConfigCompositionException, match="train_batches=frames"):
        compose_config(*common, "data.train_batches=frames")


def test_an_evaluation_batch_holds_at_most_eval_rollouts_agent_modes(tmp_path):
    from nemo_lab.core.errors import ConfigError
    from nemo_lab.data.datamodule import eval_batch_size
    from nemo_lab.run import build

    cfg = compose_config("experiment=rnn_ae")
    # the tables' K (10, and the min-error curve's 20) keep the configured 512 agents a batch
    assert build.eval_modes(cfg.k) == 20 and eval_batch_size(cfg.data, 20) == 512
    assert eval_batch_size(cfg.data, 100) == 163 and eval_batch_size(cfg.data, 16384) == 1
    with pytest.raises(ConfigError, match=r"data\.eval_rollouts: 16384 < the 16385 modes"):
        eval_batch_size(cfg.data, 16385)
    big = compose_config("experiment=rnn_ae", "debug=smoke", "k=200", f"paths.cache_dir={tmp_path}")
    dm = build.data_module(big, "box")
    val, test = dm.val_dataloader().batch_sampler, dm.test_dataloader().batch_sampler
    assert val.batch_size == test.batch_size == 16384 // 200


def test_a_baseline_row_ignores_the_learning_rate_a_profile_gives_the_learned_rows(tmp_path):
    from nemo_lab.run import build

    cfg = compose_config(
        "experiment=ridge", "debug=smoke", "++box.optimizer.lr=1e-3", f"paths.cache_dir={tmp_path}"
    )
    dm = build.data_module(cfg, "box")
    task = build.task(cfg, "box", dm, build.meta(cfg, dm.data, None, "test"))
    assert cfg.box.optimizer.lr == 1e-3 and not task.trains
    learned = compose_config("experiment=rnn_np", "debug=smoke", f"paths.cache_dir={tmp_path}")
    assert build.task(learned, "box", dm, build.meta(learned, dm.data, None, "test")).trains


def test_every_callbacks_choice_keeps_the_checkpoints():
    """A ``callbacks=`` choice never drops checkpointing (the final model, resume)."""
    from nemo_lab.core.runfolder import CONFIG_DIR

    choices = sorted(p.stem for p in (CONFIG_DIR / "callbacks").glob("*.yaml"))
    assert choices == ["default", "early_stopping"]
    for choice in choices:
        cfg = compose_config("+experiment=rnn_np", f"callbacks={choice}")
        assert "model_checkpoint" in cfg.callbacks, choice


@pytest.mark.parametrize("preset", [(), ("data=kitti", "profile=kitti"), ("profile=paper",)])
def test_every_table_row_passes_the_start_up_checks_under_every_profile(preset):
    """A profile's setting must suit every row it is used with (baselines have no mean loss)."""
    from nemo_lab.report.paper import TABLES
    from nemo_lab.run.checks import check_config

    for table in TABLES.values():
        for row in table.rows:
            check_config(compose_config(f"+experiment={row.experiment}", *preset))


def test_an_interpolation_a_row_cannot_resolve_is_refused_at_start_up_naming_its_key():
    """A profile's ``${box.size.hidden_dim}`` reaches the baseline rows too, which have no net
    sizes: the start-up check names the key instead of a job failing mid-sweep."""
    from omegaconf import open_dict

    from nemo_lab.core.errors import ConfigError
    from nemo_lab.run.checks import check_config

    cfg = compose_config("+experiment=ridge", "data=kitti", "profile=kitti")
    check_config(cfg)
    with open_dict(cfg):
        cfg.box.spread_hidden = "${box.size.hidden_dim}"
    with pytest.raises(ConfigError, match=r"box\.spread_hidden: .*box\.size"):
        check_config(cfg)


def test_a_string_setting_keeps_the_text_hydra_would_read_as_a_bool_or_a_number():
    """``prior=true`` had reached eval as ``"True"`` (Hydra reads a bare ``true`` as a bool)
    and was refused; every string setting keeps the user's text, other settings their type."""
    cfg = compose_config(
        "ckpt=run", "prior=true", "paths.log_dir=1e3", "draws=true", "k=3", config="eval"
    )
    assert cfg.prior == "true" and cfg.paths.log_dir == "1e3"
    assert cfg.draws is True and cfg.k == 3
    train = compose_config("data.split.held_out=1.0", "seed=2")
    assert train.data.split.held_out == "1.0" and train.seed == 2
    sweep = normalise_overrides(["prior=model,true", "seed=1,2", "~prior"], EvalConfig)
    assert sweep == ["prior=model,'true'", "seed=1,2", "~prior"]


def test_a_commands_text_settings_take_the_value_as_written():
    """YAML had read ``out=0014`` as 12 (an octal number), ``12:30`` as 750, ``on`` as true: a
    path, a name or a list of them is taken as written; other settings keep their types."""
    from nemo_lab.cli.main import parse_settings
    from nemo_lab.cli.settings import PredictSettings, ReportSettings

    got = parse_settings(
        PredictSettings,
        ["ckpt=0014", "video=12:30", "tracks=on", "imu='1e3'", "out=0x1F", "k=3", "fps=2.5"],
    )
    assert (got.ckpt, got.video, got.tracks, got.imu, got.out) == (
        "0014",
        "12:30",
        "on",
        "1e3",
        "0x1F",
    )
    assert got.k == 3 and got.fps == 2.5
    report = parse_settings(ReportSettings, ["runs=[0014, b]", "command=null", "table=2"])
    assert report.runs == ["0014", "b"] and report.command is None and report.table == 2
    assert parse_settings(ReportSettings, ["runs=0014"]).runs == ["0014"]


@pytest.mark.parametrize("variable", ["NEMO_LAB_CACHE", "NEMO_LAB_KITTI", "NEMO_LAB_ROOT"])
def test_a_path_variable_set_to_nothing_is_read_as_unset(monkeypatch, variable):
    """As XDG's are: ``NEMO_LAB_CACHE=`` had put the generated world into the cwd."""
    monkeypatch.delenv(variable, raising=False)
    unset = compose_config("data=kitti")
    monkeypatch.setenv(variable, "")
    empty = compose_config("data=kitti")
    for key in ("paths.cache_dir", "paths.root_dir", "data.root"):
        assert OmegaConf.select(empty, key) == OmegaConf.select(unset, key) != ""


@pytest.mark.parametrize(
    ("override", "says"),
    [
        ("paths.cache_dir=FILE", "data.cache_dir (paths.cache_dir): is a file"),
        ("paths.cache_dir=", "data.cache_dir: empty"),
        ("data.root=", "data.root: empty"),
        ("data=folder", "data.root: not given"),  # a TypeError traceback, and a folder left
    ],
)
def test_a_cache_or_data_folder_no_run_can_use_is_refused_before_any_data(tmp_path, override, says):
    from nemo_lab.core.errors import UserError
    from nemo_lab.run.train import run

    (tmp_path / "FILE").write_text("mine")
    extra = ["data=folder"] if override.startswith("data.root") else []
    cfg = compose_config(
        "experiment=const_vel",
        "debug=smoke",
        *extra,
        override.replace("FILE", str(tmp_path / "FILE")),
    )
    with pytest.raises(UserError, match=re.escape(says)):
        run(cfg, tmp_path / "run")
    assert (tmp_path / "FILE").read_text() == "mine" and not (tmp_path / "run").exists()


def test_runs_started_in_the_same_second_get_a_folder_each():
    """The default folders were named to the second: of runs a shell loop started together
    (``for s in 0 1 2; do nemo-lab train seed=$s & done``) all but one were refused, the folder
    holding another's run. They are named to the microsecond now."""
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig

    from nemo_lab.core.runfolder import CONFIG_DIR

    seen = {"train": set(), "sweep": set(), "eval": set()}
    with initialize_config_dir(str(CONFIG_DIR), version_base="1.3"):
        for seed in range(3):
            for name in ("train", "eval"):
                cfg = compose(name, overrides=[f"seed={seed}"], return_hydra_config=True)
                HydraConfig.instance().set_config(cfg)
                seen[name].add(cfg.hydra.run.dir)
                if name == "train":
                    seen["sweep"].add(cfg.hydra.sweep.dir)
    assert all(len(folders) == 3 for folders in seen.values()), seen
