"""Mirror images of training windows (``data.mirror``): what a mirror changes, that an epoch
sees every window once in one orientation (a scene's alike, from seed and epoch alone), and
that nothing but the training batches is mirrored."""

from __future__ import annotations

import pytest
import torch

from nemo_lab.core.errors import ConfigError
from nemo_lab.data.batch import Batch
from nemo_lab.data.mirror import MirrorDraw, mirrored
from nemo_lab.models.baselines import constant_velocity
from nemo_lab.run import build
from tests.conftest import compose_config

WIDTH = 1000.0


def _batch(rows: int = 3, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    corner = torch.rand(rows, 12, 2, generator=g) * 600
    size = 20 + torch.rand(rows, 12, 2, generator=g) * 100
    boxes = torch.cat([corner, corner + size], -1)
    ego = torch.randn(rows, 12, 2, generator=g)
    return Batch(
        ego_past=ego[:, :4],
        ego_future=ego[:, 4:],
        box_past=boxes[:, :4],
        box_future=boxes[:, 4:],
        flow_past=torch.randn(rows, 4, 2 * 5 * 5, generator=g),
        video=torch.arange(rows),
        scene=torch.arange(rows),
    )


def test_a_mirror_reflects_boxes_flow_and_turns_and_leaves_the_rest():
    batch = _batch()
    rows = torch.tensor([True, False, True])
    out = mirrored(batch, rows, WIDTH, "imu")
    for field in ("ego_past", "ego_future", "box_past", "box_future", "flow_past"):
        assert torch.equal(getattr(out, field)[1], getattr(batch, field)[1])  # not flagged
    box, seen = out.box_past[0], batch.box_past[0]
    assert torch.allclose(box[:, 0], WIDTH - seen[:, 2]) and torch.equal(box[:, 1], seen[:, 1])
    assert torch.allclose(box[:, 2], WIDTH - seen[:, 0]) and torch.equal(box[:, 3], seen[:, 3])
    centre = lambda b: (b[..., 0] + b[..., 2]) / 2  # noqa: E731
    assert torch.allclose(centre(box) + centre(seen), torch.full((4,), WIDTH))
    assert torch.equal(out.ego_future[0, :, 0], batch.ego_future[0, :, 0])  # speed
    assert torch.equal(out.ego_future[0, :, 1], -batch.ego_future[0, :, 1])  # yaw rate
    flow, seen_flow = out.flow_past[2].reshape(4, 5, 5, 2), batch.flow_past[2].reshape(4, 5, 5, 2)
    assert torch.equal(flow[:, :, 0, 0], -seen_flow[:, :, 4, 0])  # left column <- right, x negated
    assert torch.equal(flow[:, 1, 3, 1], seen_flow[:, 1, 1, 1])  # y kept
    twice = mirrored(out, rows, WIDTH, "imu")
    for field in ("ego_past", "box_past", "box_future", "flow_past"):
        assert torch.allclose(getattr(twice, field), getattr(batch, field), atol=1e-4)


def test_orb_odometry_reverses_its_yaw_and_sideways_step():
    batch = _batch()
    orb = torch.randn(3, 12, 3)
    batch.ego_past, batch.ego_future = orb[:, :4], orb[:, 4:]
    out = mirrored(batch, torch.ones(3, dtype=torch.bool), WIDTH, "orb")
    assert torch.equal(out.ego_past, orb[:, :4] * torch.tensor([-1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="odometry imu or orb"):
        mirrored(batch, torch.ones(3, dtype=torch.bool), WIDTH, None)


def test_const_vel_commutes_with_the_mirror():
    """A reflection of x is an isometry: Const-Vel of a mirrored past is the mirrored
    Const-Vel, so its error against the mirrored future is the same."""
    batch = _batch(rows=5, seed=1)
    rows = torch.ones(5, dtype=torch.bool)
    out = mirrored(batch, rows, WIDTH, "imu")
    ahead = constant_velocity(out.box_past, 8, scaling=True)  # cx cy w h
    expected = constant_velocity(batch.box_past, 8, scaling=True)
    assert torch.allclose(ahead[..., 0], WIDTH - expected[..., 0], atol=1e-3)
    assert torch.allclose(ahead[..., 1:], expected[..., 1:], atol=1e-3)


def test_an_epoch_sees_each_window_once_a_scene_alike_from_seed_and_epoch():
    spans = [(0, 3), (3, 4), (4, 9), (9, 10)]
    draw = MirrorDraw(spans, 0.5, seed=4)
    offsets = draw.offsets(0)
    assert set(offsets.tolist()) <= {0, 10}
    for start, end in spans:
        assert len(set(offsets[start:end].tolist())) == 1
    assert torch.equal(draw.offsets(0), MirrorDraw(spans, 0.5, seed=4).offsets(0))
    epochs = torch.stack([draw.offsets(e) for e in range(40)])
    assert 0.3 < (epochs > 0).float().mean() < 0.7  # about half, changing with the epoch
    assert not (epochs == epochs[0]).all()
    assert not MirrorDraw(spans, 0.0, seed=4).offsets(3).any()


@pytest.mark.parametrize("batches", ["windows", "scenes"])
def test_training_batches_hold_each_window_once_some_mirrored(tmp_path, batches):
    common = ("experiment=rnn_a", "debug=smoke", f"paths.cache_dir={tmp_path}")
    cfg = compose_config(*common, "data.mirror=0.5", f"data.train_batches={batches}")
    dm = build.data_module(cfg, "box")
    dm.setup()
    windows = dm.sets["train"].windows
    loader = dm.train_dataloader()
    shuffle = loader.batch_sampler.sampler if batches == "scenes" else loader.sampler
    shuffle.set_epoch(1)
    indices = [i for batch in loader.batch_sampler for i in batch]
    size = len(windows)
    assert sorted(i % size for i in indices) == list(range(size))
    flipped = torch.zeros(size, dtype=torch.bool)
    flipped[[i % size for i in indices if i >= size]] = True
    assert 0 < flipped.sum() < size
    for scene in windows.scene.unique():
        assert flipped[windows.scene == scene].unique().numel() == 1
    batch = next(iter(loader))
    first = next(iter(loader.batch_sampler))
    index = torch.tensor(first)
    width = float(dm.data.image_size[0])
    expected = mirrored(windows.select(index % size), index >= size, width, "imu")
    assert torch.equal(batch.box_past, expected.box_past)
    assert torch.equal(batch.ego_future, expected.ego_future)
    assert dm.loader("val").dataset is dm.sets["val"]  # evaluation sees the windows as recorded


def test_no_mirror_gives_the_batches_of_before(tmp_path):
    common = ("experiment=rnn_a", "debug=smoke", f"paths.cache_dir={tmp_path}")
    dm = build.data_module(compose_config(*common), "box")
    dm.setup()
    loader = dm.train_dataloader()
    assert loader.dataset is dm.sets["train"]
    assert list(loader.sampler) == loader.sampler.order().tolist()


@pytest.mark.parametrize("value", ["1.5", "-0.1", "nan"])
def test_a_mirror_probability_outside_zero_to_one_is_refused(tmp_path, value):
    cfg = compose_config("experiment=rnn_a", "debug=smoke", f"data.mirror={value}")
    with pytest.raises(ConfigError, match=r"data\.mirror"):
        build.data_module(cfg, "box")
