"""Work shared exactly: modes that differ by a draw only are decoded once, the agents of one
scene share one ego decode, evaluation batches hold whole scenes. Each sharing is checked
against the unshared path under the same seeds (to float rounding)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from nemo_lab.data.datamodule import box_batch
from nemo_lab.data.samplers import EpochShuffle, SceneBatches, ShuffledSceneBatches
from nemo_lab.data.windows import WindowSpec, cut_box_windows
from nemo_lab.models.decoder import Decoder
from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fol import FOLNet
from nemo_lab.models.nemo import Scenes, forecast_boxes
from tests.test_models import _boxes, small_joint_task


def _unshared(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(Decoder, "can_share", lambda self, sample, teacher: False)


def _assert_outputs_equal(a, b) -> None:
    torch.testing.assert_close(a.values, b.values, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(a.means, b.means, rtol=1e-5, atol=1e-6)
    for da, db in zip(a.dists, b.dists, strict=True):
        torch.testing.assert_close(da.covariance(), db.covariance(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("residual", ["residual", "absolute"])
def test_ego_modes_differing_by_a_draw_are_decoded_once(monkeypatch, residual):
    torch.manual_seed(0)
    ego = EgoMotionNet(2, 20, 8, 16, gaussian=True, dropout=0.0, mc_dropout=False, head=residual)
    ego.eval()
    past = torch.randn(5, 10, 2)
    assert ego.decoder.can_share(sample=True, teacher=None)
    torch.manual_seed(3)
    shared = ego(past, modes=6, sample=True)
    _unshared(monkeypatch)
    torch.manual_seed(3)
    unshared = ego(past, modes=6, sample=True)
    _assert_outputs_equal(shared, unshared)
    assert (shared.values.reshape(5, 6, 20, 2).std(1) > 0).all()  # the draws still differ


def test_box_modes_under_one_prior_are_decoded_once(monkeypatch):
    torch.manual_seed(0)
    box = FOLNet((1920, 1200), 20, 8, 16, True, 0.0, False, flow_dim=50, ego_dim=2)
    box.eval()
    g = torch.Generator().manual_seed(1)
    boxes, flow = _boxes(4, 10, g), torch.randn(4, 10, 50, generator=g)
    prior = torch.randn(4, 20, 2, generator=g)  # one ego future for all modes of a row
    torch.manual_seed(5)
    shared = box(boxes, flow, prior, modes=5, sample=True)
    torch.manual_seed(5)  # the same prior given once per mode: every mode decoded
    per_mode = box(boxes, flow, prior.repeat_interleave(5, 0), modes=5, sample=True)
    _assert_outputs_equal(shared, per_mode)
    _unshared(monkeypatch)
    torch.manual_seed(5)
    _assert_outputs_equal(shared, box(boxes, flow, prior, modes=5, sample=True))


def test_no_sharing_where_modes_differ_by_more_than_a_draw():
    dec = EgoMotionNet(2, 20, 8, 16, gaussian=True, dropout=0.2, mc_dropout=True).decoder
    dec.eval()
    assert not dec.can_share(sample=True, teacher=None)  # a dropout mask per mode
    per_step = EgoMotionNet(2, 20, 8, 16, True, 0.0, False, sampler="per_step").decoder
    per_step.eval()
    assert not per_step.can_share(sample=True, teacher=None)  # draws fed back
    assert per_step.can_share(sample=False, teacher=None)
    assert not per_step.can_share(sample=False, teacher=torch.zeros(1, 20, 2))
    with pytest.raises(ValueError, match="per-mode draws only"):
        dec(torch.zeros(2, 16), torch.zeros(2, 2), 20, 3, True, shared=True)


def _scene_batch(generator: torch.Generator):
    """Seven agents in three scenes (rows of a scene share one ego past), shuffled."""
    scene = torch.tensor([4, 1, 4, 9, 1, 4, 9])
    pasts = torch.randn(10, 10, 2, generator=generator)
    return scene, pasts[scene]


@pytest.mark.parametrize("aleatoric", [False, True])
def test_one_ego_decode_per_scene_equals_one_per_agent_when_deterministic(aleatoric):
    torch.manual_seed(0)
    ego = EgoMotionNet(2, 20, 8, 16, gaussian=aleatoric, dropout=0.0, mc_dropout=False)
    box = FOLNet((1920, 1200), 20, 8, 16, aleatoric, 0.0, False, flow_dim=50, ego_dim=2)
    ego.eval(), box.eval()
    g = torch.Generator().manual_seed(2)
    scene, ego_past = _scene_batch(g)
    boxes, flow = _boxes(7, 10, g), torch.randn(7, 10, 50, generator=g)
    args = (box, ego, boxes, flow, ego_past, 3, False, False)
    by_scene = forecast_boxes(*args, scene=scene)
    by_agent = forecast_boxes(*args)
    torch.testing.assert_close(by_scene.values, by_agent.values, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(by_scene.covs, by_agent.covs, rtol=1e-5, atol=1e-5)
    own = forecast_boxes(*args, scene=torch.arange(7))  # every row its own scene
    torch.testing.assert_close(own.values, by_agent.values, rtol=1e-5, atol=1e-5)


def test_the_agents_of_a_scene_share_its_sampled_ego_futures():
    torch.manual_seed(0)
    ego = EgoMotionNet(2, 20, 8, 16, gaussian=True, dropout=0.2, mc_dropout=True)
    ego.eval()
    scene, ego_past = _scene_batch(torch.Generator().manual_seed(2))
    scenes = Scenes.of(scene, 7, ego_past.device)
    assert len(scenes) == 3
    torch.manual_seed(1)
    out = ego(scenes.pasts(ego_past), 4, sample=True).values
    prior = scenes.spread(out, 4).reshape(7, 4, 20, 2)
    torch.testing.assert_close(prior[0], prior[2], rtol=0, atol=0)  # scene 4
    torch.testing.assert_close(prior[1], prior[4], rtol=0, atol=0)  # scene 1
    assert not torch.equal(prior[0], prior[1])
    assert (prior[0].std(0) > 0).any()  # its K futures still differ


def test_rows_of_one_scene_with_different_ego_pasts_are_refused():
    scene, ego_past = _scene_batch(torch.Generator().manual_seed(2))
    ego_past = ego_past.clone()
    ego_past[2] += 1.0  # a row of scene 4 with another past
    with pytest.raises(ValueError, match="wrong scene ids"):
        Scenes.of(scene, 7, ego_past.device).pasts(ego_past)


@pytest.mark.parametrize("batch_size", [1, 2, 3, 4, 7, 50])
def test_evaluation_batches_hold_whole_scenes_and_every_window_once(batch_size):
    scene = torch.tensor([0, 0, 0, 1, 2, 2, 3, 3, 3, 3, 3, 4, 5, 5])
    batches = list(SceneBatches(len(scene), batch_size, scene))
    assert [i for b in batches for i in b] == list(range(len(scene)))
    assert all(0 < len(b) <= batch_size for b in batches)
    for left, right in itertools.pairwise(batches):
        split = scene[left[-1]] == scene[right[0]]
        if split:  # only a scene larger than a batch is split
            assert int((scene == scene[left[-1]]).sum()) > batch_size


@pytest.mark.parametrize("batch_size", [1, 3, 4, 7, 50])
def test_training_batches_of_scenes_hold_whole_scenes_every_window_once_an_epoch(batch_size):
    scene = torch.tensor([0, 0, 0, 1, 2, 2, 3, 3, 3, 3, 3, 4, 5, 5])
    sampler = ShuffledSceneBatches(len(scene), batch_size, scene, seed=3)
    orders = []
    for epoch in (0, 1, 0):
        sampler.sampler.set_epoch(epoch)  # what Lightning calls
        batches = list(sampler)
        assert len(sampler) == len(batches)
        assert sorted(i for b in batches for i in b) == list(range(len(scene)))
        assert all(0 < len(b) <= batch_size for b in batches)
        for b in batches:  # a scene's windows together, split only when larger than a batch
            for s in scene[b].unique():
                size = int((scene == s).sum())
                assert int((scene[b] == s).sum()) == min(size, batch_size) or size > batch_size
        orders.append([int(scene[b[0]]) for b in batches])
    assert orders[0] == orders[2]  # (seed, epoch) fixes the batches: a resumed run sees them
    if batch_size < len(scene):
        assert orders[0] != orders[1]


def test_training_batches_of_scenes_without_scene_ids_are_the_window_batches():
    sampler = ShuffledSceneBatches(23, 5, None, seed=7)
    sampler.sampler.set_epoch(2)
    shuffle = EpochShuffle(23, 7)
    shuffle.set_epoch(2)
    order = list(shuffle)
    assert list(sampler) == [order[i : i + 5] for i in range(0, 23, 5)]


def test_processes_take_disjoint_scene_batches_of_equal_count(monkeypatch):
    import nemo_lab.data.samplers as samplers

    scene = torch.tensor([0, 0, 0, 1, 2, 2, 3, 3, 3, 3, 3, 4, 5, 5, 6])
    seen, counts = [], []
    for rank in (0, 1):
        monkeypatch.setattr(samplers, "rank_and_world", lambda rank=rank: (rank, 2))
        batches = list(ShuffledSceneBatches(len(scene), 4, scene, seed=0))
        counts.append(len(batches))
        seen.append({i for b in batches for i in b})
    assert counts[0] == counts[1] > 0  # every process steps alike
    assert not seen[0] & seen[1]


def test_box_windows_come_by_scene_with_one_grid_for_all_tracks(tiny_recordings):
    """Every track seen at a frame of the video's grid has its window there, and a scene's
    windows are neighbours, all with one ego past."""
    spec = WindowSpec(10, 20, 4)
    cut = cut_box_windows(tiny_recordings, [0, 1], spec, with_flow=False)
    first = {i: int(tiny_recordings[i].frame_ids[0]) for i in (0, 1)}
    assert all((s - first[v]) % 4 == 0 for v, s in zip(cut.video, cut.start_frame, strict=True))
    keys = list(zip(cut.video.tolist(), cut.start_frame.tolist(), cut.track.tolist(), strict=True))
    assert keys == sorted(keys)
    batch = box_batch(cut, spec, "imu", use_flow=False)
    Scenes.of(batch.scene, len(batch), batch.ego_past.device).pasts(batch.ego_past)
    assert len(np.unique(batch.scene.numpy())) < len(batch)  # scenes of several agents


def test_processes_take_whole_scenes_and_every_window_once(monkeypatch):
    import nemo_lab.data.samplers as samplers

    scene = torch.tensor([0, 0, 0, 1, 2, 2, 3, 3, 3, 3, 3, 4, 5, 5])
    seen = []
    for rank in (0, 1):
        monkeypatch.setattr(samplers, "rank_and_world", lambda rank=rank: (rank, 2))
        batches = list(SceneBatches(len(scene), 4, scene))
        assert len(SceneBatches(len(scene), 4, scene)) == len(batches) > 0
        seen.append({int(scene[i]) for b in batches for i in b})
        assert all(len(b) <= 4 for b in batches)
    assert not seen[0] & seen[1]  # a scene is one process's
    assert seen[0] | seen[1] == set(range(6))
    monkeypatch.setattr(samplers, "rank_and_world", lambda: (1, 2))
    assert [i for b in SceneBatches(5, 2) for i in b] == [1, 3]  # no scene ids: every other


def test_a_video_of_another_size_is_forecast_as_at_the_training_size():
    """Boxes and flow of a video at a quarter of the training width (and half its height)
    forecast, scaled back, what the same scene forecasts at the training size."""
    task = small_joint_task()
    task.eval()
    g = torch.Generator().manual_seed(4)
    boxes = _boxes(5, 10, g) * 2
    flow = torch.randn(5, 10, 50, generator=g) * 5
    batch = box_batch_of(boxes, flow, torch.randn(5, 10, 2, generator=g))
    at_training_size = task.forecast(batch, deterministic=True)
    scale = torch.tensor([0.25, 0.5])  # 480 x 600
    small = box_batch_of(boxes * scale.repeat(2), flow * scale.repeat(25), batch.ego_past)
    task.use_image_size((480, 600))
    rescaled = task.forecast(small, deterministic=True).scaled(1 / scale.repeat(2))
    torch.testing.assert_close(rescaled.values, at_training_size.values, rtol=1e-4, atol=1e-3)
    torch.testing.assert_close(rescaled.covs, at_training_size.covs, rtol=1e-3, atol=1e-2)


def box_batch_of(boxes: torch.Tensor, flow: torch.Tensor, ego_past: torch.Tensor):
    from nemo_lab.data.batch import Batch

    return Batch(ego_past=ego_past, box_past=boxes, flow_past=flow)
