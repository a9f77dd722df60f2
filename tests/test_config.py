"""Bad configs fail at compose time, before any data is read or any training starts."""

from __future__ import annotations

import pytest
from hydra.errors import ConfigCompositionException, MissingConfigException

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
    assert cfg.box.net.ego_dim == 2 and cfg.ego.net.hidden_dim == 16
    paper = compose_config("+experiment=rnn_ae", "profile=paper")
    assert paper.data.batch_size == 32 and paper.box.net.hidden_dim == 512
    assert paper.box.lr_schedule.factor == 0.2 and paper.ego.lr_schedule.every_epochs == 20
    orb = compose_config("experiment=rnn_p_orb")
    assert orb.ego.odometry.source == "orb" and orb.box.net.ego_dim == 3
    assert orb.box.net.inputs == "absolute"
    kitti = compose_config("experiment=rnn_np", "data=kitti", "profile=kitti")
    assert kitti.box.net.inputs == "relative"  # chosen on KITTI validation
