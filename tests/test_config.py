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
        ("ego.uncertainty=maybe", ConfigCompositionException, "ego.uncertainty"),
        ("data.t_obs=1.5", ConfigCompositionException, "data.t_obs"),
    ],
)
def test_bad_config_fails_at_compose(override, error, says):
    with pytest.raises(error) as err:
        compose_config(override)
    assert says in str(err.value) or says in str(err.value.__cause__)


def test_groups_override_the_main_file_and_experiments_pick_rows():
    cfg = compose_config("+experiment=rnn_ae", "debug=smoke")
    assert cfg.k == 4 and cfg.trainer.max_epochs == 1  # debug overrides train.yaml
    assert cfg.ego.stream == "rnn" and cfg.ego.uncertainty == "both"
    assert cfg.box.stream == "rnn" and cfg.box.uncertainty == "both" and cfg.box.prior == "ego"
    paper = compose_config("+experiment=rnn_ae", "profile=paper")
    assert paper.data.batch_size == 32 and paper.box.lr_gamma == 0.2 and paper.ego.lr_gamma == 0.5
