"""``box.net.prior_spread``: the box stream reads the ego forecast's spread beside its prior."""

import pytest
import torch

from nemo_lab.models.nemo import PriorSource, Scenes, ego_prior, fixed_prior
from tests.test_models import small_joint_task, two_scene_batch


def _task(**options):
    return small_joint_task(box_options={"prior_spread": True}, **options)


def test_the_prior_carries_the_ego_forecasts_spread_and_the_truth_a_zero_one():
    """Each of the K ego futures has its per-step standard deviation beside it (normalised, the
    ego head's own); the true future and a held motion, certain, have zeros."""
    task, batch = _task(), two_scene_batch()
    task.eval()
    scenes = Scenes.of(batch.scene, len(batch), batch.box_past.device)
    plain, _ = ego_prior(task.ego, batch.ego_past, 3, False, scenes)
    spread, _ = ego_prior(task.ego, batch.ego_past, 3, False, scenes, spread=True)
    sigma = task.ego(batch.ego_past, 3).dists[0].sigma
    assert spread.shape == (12, 20, 4)
    torch.testing.assert_close(spread[..., :2], plain)
    torch.testing.assert_close(spread[..., 2:], sigma)
    assert (spread[..., 2:] > 0).all()
    for source in (PriorSource.true, PriorSource.constant):
        certain = fixed_prior(task.ego, source, batch.ego_past, batch.ego_future, spread=True)
        plain = fixed_prior(task.ego, source, batch.ego_past, batch.ego_future)
        torch.testing.assert_close(certain[..., :2], plain)
        assert certain.shape == (4, 20, 4) and not certain[..., 2:].any()
        forecast = task.forecast(batch, prior=source)
        assert forecast.values.shape[-1] == 4 and torch.isfinite(forecast.values).all()
    assert task.forecast(batch).values.shape == (4, 3, 20, 4)


def test_training_reads_the_spread_of_the_same_decode_and_zeros_with_the_truth():
    task, batch = _task(), two_scene_batch()
    prior, _ = task._training_prior(batch, None, validating=True)  # the mean path
    mean = task.ego(batch.ego_past[[0, 2]])
    expected = torch.cat([mean.values, mean.dists[0].sigma], -1).repeat_interleave(2, 0)
    torch.testing.assert_close(prior, expected)
    truth_task = _task(prior_schedule=[1.0, 1.0])
    prior, _ = truth_task._training_prior(batch, None, validating=False)
    torch.testing.assert_close(prior[..., :2], truth_task.ego.norm(batch.ego_future))
    assert not prior[..., 2:].any()


def test_the_spread_changes_what_the_box_stream_forecasts():
    """The same ego futures with and without their spread give different box forecasts: the
    decoder reads it (an untrained net, so any difference is the input's)."""
    task, batch = _task(), two_scene_batch()
    task.eval()
    prior, _ = ego_prior(task.ego, batch.ego_past, 1, False, None, spread=True)
    certain = torch.cat([prior[..., :2], torch.zeros_like(prior[..., 2:])], -1)
    with_spread = task.box(batch.box_past, batch.flow_past, prior).means
    without = task.box(batch.box_past, batch.flow_past, certain).means
    assert (with_spread - without).abs().amax() > 1e-6


def test_prior_spread_is_refused_where_there_is_no_spread_to_read():
    from nemo_lab.models.fol import FOLNet

    with pytest.raises(ValueError, match="needs a learned Gaussian ego stream with one head"):
        _task(ego_options={"gaussian": False})
    with pytest.raises(ValueError, match="needs a learned Gaussian ego stream with one head"):
        _task(ego_options={"components": 3})
    with pytest.raises(ValueError, match="prior_spread needs an ego prior"):
        FOLNet((640, 480), 5, 8, 8, True, 0.0, False, prior_spread=True)
    task, batch = _task(), two_scene_batch()
    values = task.ego.norm(batch.ego_future)  # the prior without its spread
    with pytest.raises(ValueError, match="ego prior has 4 features a step"):
        task.box(batch.box_past, batch.flow_past, values)
