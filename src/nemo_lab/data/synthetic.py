"""The synthetic egocentric driving world: the default data, since HEV-I cannot be obtained here.

Every video is a drive at 10 Hz that cruises, approaches an intersection (a deceleration that
looks alike for every manoeuvre) and then goes straight, turns left, turns right, stops and goes,
or slows down, so one observed second admits several futures. Other vehicles (lead, oncoming,
crossing, turning, parked) are 3D boxes seen through a pinhole camera; the lead car drives the
ego's own route ahead of it, crossing cars yield while the ego enters the intersection and
oncoming cars brake while it turns left across them, so their image motion depends on the ego's
future. IMU odometry is the true speed and yaw rate plus small noise; ORB-style odometry is
monocular (unit translation), with rotation noise and association spikes. Flow is the image
motion field of each box's region on a 5 x 5 grid, plus noise. Simulation is vectorised over
videos and agents; only time is a loop.

Run ``python -m nemo_lab.data.synthetic --out DIR --seed S [--videos N]``.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from nemo_lab.data.recording import FLOW_GRID, Recording, Track
from nemo_lab.data.store import write_dataset

log = logging.getLogger(__name__)

MANOEUVRES = ("straight", "left", "right", "stop_and_go", "slow_down")
BEHAVIOURS = ("lead", "oncoming", "crossing", "turning", "parked")
# Vehicle classes: (length, width, height) in metres, and how often each appears.
CLASS_SIZES = {"car": (4.5, 1.8, 1.5), "van": (5.2, 2.0, 2.2), "truck": (8.0, 2.5, 3.2)}
CLASS_SHARE = {"car": 0.75, "van": 0.15, "truck": 0.10}


@dataclass
class CameraConfig:
    """Pinhole camera on the ego vehicle, looking forward; principal point at the image centre."""

    width: int = 1920
    height: int = 1200
    focal_px: float = 1000.0
    mount_height_m: float = 1.4


@dataclass
class WorldConfig:
    """Size and physics of the synthetic world. Defaults give an HEV-I-sized dataset."""

    videos: int = 230
    seed: int = 0
    min_frames: int = 100
    max_frames: int = 160
    dt: float = 0.1
    agents_per_video: int = 18
    max_speed_mps: float = 19.0
    imu_speed_noise_mps: float = 0.05
    imu_yaw_rate_noise_rps: float = 0.005
    orb_yaw_noise_rad: float = 0.004
    orb_translation_noise: float = 0.03
    orb_spike_probability: float = 0.03
    orb_spike_rad: float = 0.08
    flow_noise_px: float = 0.3
    min_box_height_px: float = 18.0
    max_distance_m: float = 90.0
    min_track_frames: int = 30
    flow: str = "analytic"  # analytic motion field, or "rendered": OpenCV flow on rendered frames
    render_scale: float = 0.25  # rendered frames are this fraction of the camera resolution
    camera: CameraConfig = field(default_factory=CameraConfig)


def _rate_limit(current: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
    return current + np.clip(target - current, -max_step, max_step)


@dataclass
class _Ego:
    pos: np.ndarray  # (V, S, 2) world x forward (initial road), y left
    heading: np.ndarray  # (V, S)
    speed: np.ndarray  # (V, S)
    yaw_rate: np.ndarray  # (V, S)
    manoeuvre: np.ndarray  # (V,) index into MANOEUVRES
    junction_x: np.ndarray  # (V,) x of the intersection centre on the initial road


def _simulate_ego(cfg: WorldConfig, rng: np.random.Generator, steps: int) -> _Ego:
    """Kinematic ego with jerk-limited speed and rate-limited yaw rate (Eq. 7 integration)."""
    V, dt = cfg.videos, cfg.dt
    cruise = rng.uniform(6.0, 17.0, V)
    manoeuvre = rng.integers(0, len(MANOEUVRES), V)
    # The intersection lies 3-9 s of cruising ahead, so the manoeuvre falls inside the video.
    junction_x = cruise * rng.uniform(3.0, 9.0, V) + 20.0
    approach_m = rng.uniform(30.0, 50.0, V)
    approach_speed = cruise * rng.uniform(0.55, 0.8, V)
    turn_radius = rng.uniform(8.0, 14.0, V)
    turn_speed = rng.uniform(4.0, 6.5, V)
    exit_speed = rng.uniform(7.0, 14.0, V)
    slow_speed = approach_speed * rng.uniform(0.25, 0.55, V)
    wait_s = rng.uniform(1.0, 3.0, V)
    direction = np.where(
        manoeuvre == MANOEUVRES.index("left"),
        1.0,
        np.where(manoeuvre == MANOEUVRES.index("right"), -1.0, 0.0),
    )
    is_stop = manoeuvre == MANOEUVRES.index("stop_and_go")
    is_slow = manoeuvre == MANOEUVRES.index("slow_down")
    is_straight = manoeuvre == MANOEUVRES.index("straight")

    pos = np.zeros((V, steps, 2))
    heading = np.zeros((V, steps))
    speed = np.zeros((V, steps))
    yaw_rate = np.zeros((V, steps))
    v = cruise.copy()
    accel = np.zeros(V)
    w = np.zeros(V)
    psi = np.zeros(V)
    xy = np.zeros((V, 2))
    wiggle = np.zeros(V)
    stopped_for = np.zeros(V)
    turned = np.zeros(V, dtype=bool)
    for t in range(steps):
        x = xy[:, 0]
        near = x >= junction_x - approach_m
        target_v = np.where(near, approach_speed, cruise)
        # Manoeuvre-specific speed near the junction.
        turning_zone = (direction != 0) & (x >= junction_x - turn_radius - 15.0) & ~turned
        target_v = np.where(turning_zone, turn_speed, target_v)
        target_v = np.where((direction != 0) & turned, exit_speed, target_v)
        stop_line = junction_x - 8.0
        to_line = np.maximum(stop_line - x, 0.0)
        waiting = is_stop & (stopped_for < wait_s)
        braking = waiting & (x >= junction_x - approach_m - 10.0)
        target_v = np.where(braking, np.minimum(target_v, np.sqrt(2.0 * 2.0 * to_line)), target_v)
        stopped_for = stopped_for + np.where(is_stop & (v < 0.2) & (to_line < 3.0), dt, 0.0)
        target_v = np.where(is_stop & (stopped_for >= wait_s), exit_speed, target_v)
        target_v = np.where(is_slow & (x >= junction_x - 20.0), slow_speed, target_v)
        target_v = np.where(is_straight & (x >= junction_x - 10.0), cruise, target_v)
        target_v = np.clip(target_v, 0.0, cfg.max_speed_mps)
        accel_cmd = np.clip(1.2 * (target_v - v), -3.5, 2.0)
        accel = _rate_limit(accel, accel_cmd, 4.0 * dt)
        v = np.clip(v + accel * dt, 0.0, cfg.max_speed_mps)
        accel = np.where((v <= 0.0) & (accel < 0), 0.0, accel)

        # Heading: follow the road (0), or turn by +-90 degrees once at the junction.
        start_turn = (direction != 0) & (x >= junction_x - turn_radius)
        target_psi = np.where(start_turn | turned, direction * np.pi / 2, 0.0)
        turned = turned | (start_turn & (np.abs(psi - direction * np.pi / 2) < 0.05))
        w_limit = np.minimum(v / turn_radius, 0.7)
        wiggle = 0.9 * wiggle + rng.normal(0.0, 0.004, V)
        w_cmd = np.clip(2.0 * (target_psi - psi), -w_limit, w_limit) + wiggle
        w = _rate_limit(w, w_cmd, 0.8 * dt)
        xy = xy + (v * dt)[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=-1)
        psi = psi + w * dt
        pos[:, t], heading[:, t], speed[:, t], yaw_rate[:, t] = xy, psi, v, w
    return _Ego(pos, heading, speed, yaw_rate, manoeuvre, junction_x)


@dataclass
class _Agents:
    pos: np.ndarray  # (V, A, S, 2)
    heading: np.ndarray  # (V, A, S)
    size: np.ndarray  # (V, A, 3) length, width, height
    behaviour: np.ndarray  # (V, A)


def _interp_time(values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """values (V, S, ...) sampled at fractional steps t (V, A, S) -> (V, A, S, ...)."""
    S = values.shape[1]
    t = np.clip(t, 0, S - 1)
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, S - 1)
    frac = t - lo
    v_idx = np.arange(values.shape[0])[:, None, None]
    a, b = values[v_idx, lo], values[v_idx, hi]
    if values.ndim == 3:
        frac = frac[..., None]
    return a + (b - a) * frac


def _simulate_agents(cfg: WorldConfig, rng: np.random.Generator, ego: _Ego, steps: int) -> _Agents:
    V, A, dt = cfg.videos, cfg.agents_per_video, cfg.dt
    behaviour = rng.choice(len(BEHAVIOURS), size=(V, A), p=[0.14, 0.26, 0.22, 0.12, 0.26])
    classes = rng.choice(list(CLASS_SIZES), size=(V, A), p=list(CLASS_SHARE.values()))
    size = np.array([CLASS_SIZES[c] for c in classes.ravel()]).reshape(V, A, 3)
    size = size * rng.uniform(0.92, 1.08, (V, A, 1))
    jx = ego.junction_x[:, None]
    side = rng.choice([-1.0, 1.0], size=(V, A))

    # Lead cars drive the ego's own route ahead of it: where the ego will be `headway` later,
    # plus a standstill gap, so they slow, stop and turn as the ego is about to.
    headway = rng.uniform(1.0, 2.5, (V, A))
    t_idx = np.arange(steps)[None, None, :] + (headway / dt)[..., None]
    lead_pos = _interp_time(ego.pos, t_idx)
    lead_head = _interp_time(ego.heading, t_idx)
    gap = (7.0 + size[..., 0] / 2)[..., None]
    lead_pos = lead_pos + gap[..., None] * np.stack([np.cos(lead_head), np.sin(lead_head)], -1)

    pos = np.zeros((V, A, steps, 2))
    heading = np.zeros((V, A, steps))
    is_ = {name: behaviour == BEHAVIOURS.index(name) for name in BEHAVIOURS}
    # Roads: the ego's road is y = 0 (its lane), oncoming lane y = +3.5; the crossing road runs
    # along y at x = jx. Everybody drives on the right.
    cross_dir = side  # +1 drives towards +y, -1 towards -y
    speed0 = rng.uniform(7.0, 14.0, (V, A))
    x = np.select(
        [is_["oncoming"], is_["crossing"], is_["turning"]],
        [
            rng.uniform(30.0, 160.0, (V, A)),
            jx + cross_dir * 1.75,
            jx + rng.uniform(8.0, 30.0, (V, A)),
        ],
        default=rng.uniform(5.0, 120.0, (V, A)),
    )
    y = np.select(
        [is_["oncoming"] | is_["turning"], is_["crossing"], is_["parked"]],
        [
            np.full((V, A), 3.5),
            -cross_dir * rng.uniform(25.0, 70.0, (V, A)),
            side * rng.uniform(3.8, 5.5, (V, A)),
        ],
        default=0.0,
    )
    psi = np.select(
        [is_["oncoming"] | is_["turning"], is_["crossing"], is_["parked"]],
        [np.full((V, A), np.pi), cross_dir * np.pi / 2, rng.choice([0.0, np.pi], (V, A))],
        default=0.0,
    )
    cruise = np.where(is_["turning"], 0.6 * speed0, speed0)
    v = np.where(is_["parked"], 0.0, cruise)
    w = np.zeros((V, A))
    turned_heading = psi + side * np.pi / 2
    ego_left = (ego.manoeuvre == MANOEUVRES.index("left"))[:, None]
    for t in range(steps):
        ex = ego.pos[:, t, 0][:, None]
        ey = ego.pos[:, t, 1][:, None]
        ego_in_junction = (np.abs(ex - jx) < 12.0) & (np.abs(ey) < 12.0)
        # Crossing cars yield: stop 6 m short of the ego's road while the ego is in the junction.
        to_conflict = -cross_dir * y - 6.0
        yielding = is_["crossing"] & ego_in_junction & (to_conflict > 0.0)
        stop_speed = np.sqrt(2 * 3.0 * np.maximum(to_conflict, 0.0))
        target = np.where(yielding, np.minimum(cruise, stop_speed), cruise)
        # Oncoming cars brake while the ego turns left across their lane.
        ego_turning_left = (
            ego_left & (np.abs(ex - jx) < 18.0) & (ego.yaw_rate[:, t][:, None] > 0.05)
        )
        target = np.where(
            is_["oncoming"] & ego_turning_left & (x > ex) & (x - ex < 40.0), 0.3 * cruise, target
        )
        accel = np.clip(1.0 * (target - v), -4.0, 2.0)
        v = np.where(is_["parked"], 0.0, np.maximum(v + accel * dt, 0.0))
        # Turning cars turn off, left or right, at the junction centre.
        desired = np.where(is_["turning"] & (x <= jx + 2.0), turned_heading, psi)
        w_limit = np.maximum(v, 0.1) / 8.0
        w = _rate_limit(w, np.clip(2.0 * (desired - psi), -w_limit, w_limit), 1.0 * dt)
        x = x + v * dt * np.cos(psi)
        y = y + v * dt * np.sin(psi)
        psi = psi + w * dt
        pos[:, :, t, 0], pos[:, :, t, 1], heading[:, :, t] = x, y, psi
    pos = np.where(is_["lead"][..., None, None], lead_pos, pos)
    heading = np.where(is_["lead"][..., None], lead_head, heading)
    return _Agents(pos, heading, size, behaviour)


def _box_corners(pos: np.ndarray, heading: np.ndarray, size: np.ndarray) -> np.ndarray:
    """World corners (..., 8, 3) of boxes at pos (..., 2), heading (...), size (..., 3)."""
    sl = np.array([1, 1, -1, -1, 1, 1, -1, -1], float) / 2
    sw = np.array([1, -1, 1, -1, 1, -1, 1, -1], float) / 2
    sh = np.array([0, 0, 0, 0, 1, 1, 1, 1], float)
    length, width, height = size[..., 0:1], size[..., 1:2], size[..., 2:3]
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    dx, dy = sl * length, sw * width
    x = pos[..., 0:1] + c * dx - s * dy
    y = pos[..., 1:2] + s * dx + c * dy
    return np.stack([x, y, np.broadcast_to(sh * height, x.shape)], axis=-1)


def _to_camera(
    points: np.ndarray, ego_pos: np.ndarray, ego_heading: np.ndarray, cam: CameraConfig
) -> np.ndarray:
    """World points (..., 3) -> camera frame (..., 3): X right, Y down, Z forward."""
    dx = points[..., 0] - ego_pos[..., 0]
    dy = points[..., 1] - ego_pos[..., 1]
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    forward = c * dx + s * dy
    left = -s * dx + c * dy
    return np.stack([-left, cam.mount_height_m - points[..., 2], forward], axis=-1)


def _from_camera(
    points: np.ndarray, ego_pos: np.ndarray, ego_heading: np.ndarray, cam: CameraConfig
) -> np.ndarray:
    forward, left = points[..., 2], -points[..., 0]
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    x = ego_pos[..., 0] + c * forward - s * left
    y = ego_pos[..., 1] + s * forward + c * left
    return np.stack([x, y, cam.mount_height_m - points[..., 1]], axis=-1)


def _project(points: np.ndarray, cam: CameraConfig) -> np.ndarray:
    z = np.maximum(points[..., 2], 1e-6)
    u = cam.focal_px * points[..., 0] / z + cam.width / 2
    v = cam.focal_px * points[..., 1] / z + cam.height / 2
    return np.stack([u, v], axis=-1)


def _unproject(uv: np.ndarray, depth: np.ndarray, cam: CameraConfig) -> np.ndarray:
    x = (uv[..., 0] - cam.width / 2) * depth / cam.focal_px
    y = (uv[..., 1] - cam.height / 2) * depth / cam.focal_px
    return np.stack([x, y, np.broadcast_to(depth, x.shape)], axis=-1)


def _runs(mask: np.ndarray, min_length: int) -> list[tuple[int, int]]:
    """Maximal runs [start, stop) of True in a 1-D mask that are at least ``min_length`` long."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= min_length]


def _roi_flow(
    boxes: np.ndarray,
    depth: np.ndarray,
    ego: _Ego,
    agents: _Agents,
    v: int,
    a: int,
    frames: np.ndarray,
    cam: CameraConfig,
) -> np.ndarray:
    """Motion field (T, 5, 5, 2) of the box region between frame t-1 and t, on a 5 x 5 grid.

    Each grid cell's centre is back-projected at the object's depth, carried rigidly with the
    object from t to t-1 and projected with the camera of t-1; flow = position at t minus
    position at t-1. Both the ego's rotation and translation and the object's motion show.
    """
    grid = (np.arange(FLOW_GRID) + 0.5) / FLOW_GRID
    gx, gy = np.meshgrid(grid, grid)  # (5, 5), row = y
    u = boxes[:, None, None, 0] + gx * (boxes[:, None, None, 2] - boxes[:, None, None, 0])
    w = boxes[:, None, None, 1] + gy * (boxes[:, None, None, 3] - boxes[:, None, None, 1])
    uv = np.stack([u, w], axis=-1)  # (T, 5, 5, 2)
    prev = np.maximum(frames - 1, 0)
    cam_pts = _unproject(uv, depth[:, None, None], cam)
    e_pos, e_head = ego.pos[v, frames][:, None, None], ego.heading[v, frames][:, None, None]
    world = _from_camera(cam_pts, e_pos, e_head, cam)
    a_pos, a_head = (
        agents.pos[v, a, frames][:, None, None],
        agents.heading[v, a, frames][:, None, None],
    )
    p_pos, p_head = agents.pos[v, a, prev][:, None, None], agents.heading[v, a, prev][:, None, None]
    rel = world[..., :2] - a_pos
    c, s = np.cos(p_head - a_head), np.sin(p_head - a_head)
    moved = np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], -1)
    world_prev = np.concatenate([p_pos + moved, world[..., 2:]], axis=-1)
    uv_prev = _project(
        _to_camera(
            world_prev, ego.pos[v, prev][:, None, None], ego.heading[v, prev][:, None, None], cam
        ),
        cam,
    )
    flow = uv - uv_prev
    flow[frames == 0] = 0.0
    return flow


def _odometry(
    cfg: WorldConfig, rng: np.random.Generator, ego: _Ego, v: int, n: int
) -> tuple[np.ndarray, np.ndarray]:
    speed, yaw_rate = ego.speed[v, :n], ego.yaw_rate[v, :n]
    imu = np.stack(
        [
            np.maximum(speed + rng.normal(0, cfg.imu_speed_noise_mps, n), 0.0),
            yaw_rate + rng.normal(0, cfg.imu_yaw_rate_noise_rps, n),
        ],
        axis=-1,
    )
    d_yaw = yaw_rate * cfg.dt + rng.normal(0, cfg.orb_yaw_noise_rad, n)
    spikes = rng.random(n) < cfg.orb_spike_probability
    d_yaw = (
        d_yaw + spikes * rng.choice([-1.0, 1.0], n) * rng.uniform(0.3, 1.0, n) * cfg.orb_spike_rad
    )
    # Camera translation from t-1 to t in the camera frame of t-1 (x right, z forward), unit
    # length: monocular odometry knows the direction of travel, not the distance. When standing
    # still the direction is noise.
    chord = yaw_rate * cfg.dt / 2
    direction = np.stack([-np.sin(chord), np.cos(chord)], axis=-1)
    direction = direction + rng.normal(0, cfg.orb_translation_noise, (n, 2))
    still = speed < 0.3
    direction[still] = rng.normal(0, 1.0, (int(still.sum()), 2))
    direction /= np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-9)
    orb = np.column_stack([d_yaw, direction])
    orb[0] = 0.0
    return imu, orb


@dataclass
class Scene:
    """The simulated world before it is turned into recordings (the renderer draws from it)."""

    cfg: WorldConfig
    lengths: np.ndarray  # (V,) frames per video
    ego: _Ego
    agents: _Agents
    raw_boxes: np.ndarray  # (V, A, S, 4) projected box bounds, unclipped, px
    in_front: np.ndarray  # (V, A, S) every corner at least 3 m in front of the camera


def generate_world(cfg: WorldConfig) -> list[Recording]:
    """Generate every video of the world; deterministic for a given config (seed included)."""
    return generate_with_scene(cfg)[0]


def generate_with_scene(cfg: WorldConfig) -> tuple[list[Recording], Scene]:
    """The recordings and the scene (ego and agents over time) they were made from."""
    rng = np.random.default_rng(cfg.seed)
    cam = cfg.camera
    steps = cfg.max_frames
    lengths = rng.integers(cfg.min_frames, cfg.max_frames + 1, cfg.videos)
    ego = _simulate_ego(cfg, rng, steps + 40)
    agents = _simulate_agents(cfg, rng, ego, steps)
    ego_pos, ego_head = ego.pos[:, :steps], ego.heading[:, :steps]
    corners = _box_corners(agents.pos, agents.heading, agents.size[:, :, None, :])  # V,A,S,8,3
    cam_pts = _to_camera(corners, ego_pos[:, None, :, None, :], ego_head[:, None, :, None], cam)
    in_front = np.all(cam_pts[..., 2] > 3.0, axis=-1)
    uv = _project(cam_pts, cam)
    raw = np.concatenate([uv.min(axis=-2), uv.max(axis=-2)], axis=-1)  # V,A,S,4
    clipped = np.stack(
        [
            np.clip(raw[..., 0], 0, cam.width),
            np.clip(raw[..., 1], 0, cam.height),
            np.clip(raw[..., 2], 0, cam.width),
            np.clip(raw[..., 3], 0, cam.height),
        ],
        axis=-1,
    )
    area = lambda b: np.maximum(b[..., 2] - b[..., 0], 0) * np.maximum(b[..., 3] - b[..., 1], 0)  # noqa: E731
    inside = area(clipped) / np.maximum(area(raw), 1e-9)
    centre_depth = _to_camera(
        np.concatenate(
            [agents.pos, agents.size[:, :, None, 2:3] / 2 * np.ones_like(agents.pos[..., :1])], -1
        ),
        ego_pos[:, None],
        ego_head[:, None],
        cam,
    )[..., 2]
    visible = (
        in_front
        & (inside > 0.6)
        & (clipped[..., 3] - clipped[..., 1] >= cfg.min_box_height_px)
        & (clipped[..., 2] - clipped[..., 0] >= 0.5 * cfg.min_box_height_px)
        & (centre_depth < cfg.max_distance_m)
    )
    recordings = []
    for v in range(cfg.videos):
        n = int(lengths[v])
        imu, orb = _odometry(cfg, rng, ego, v, n)
        tracks = []
        for a in range(cfg.agents_per_video):
            for run, (start, stop) in enumerate(_runs(visible[v, a, :n], cfg.min_track_frames)):
                frames = np.arange(start, stop)
                boxes = clipped[v, a, start:stop]
                flow = _roi_flow(
                    boxes, centre_depth[v, a, start:stop], ego, agents, v, a, frames, cam
                )
                flow = (flow + rng.normal(0, cfg.flow_noise_px, flow.shape)).astype(np.float32)
                behaviour = BEHAVIOURS[int(agents.behaviour[v, a])]
                tracks.append(
                    Track(
                        f"{a:02d}_{run}_{behaviour}",
                        frames.astype(np.int64),
                        boxes.astype(np.float64),
                        flow,
                        behaviour,
                    )
                )
        recordings.append(
            Recording(
                video_id=f"video_{v:04d}_{MANOEUVRES[int(ego.manoeuvre[v])]}",
                frame_ids=np.arange(n, dtype=np.int64),
                ego_imu=imu,
                ego_orb=orb,
                image_size=(cam.width, cam.height),
                dt=cfg.dt,
                tracks=tuple(tracks),
            )
        )
    scene = Scene(cfg, lengths, ego, agents, raw, in_front)
    if cfg.flow == "rendered":
        from nemo_lab.data.render import with_rendered_flow

        recordings = with_rendered_flow(scene, recordings)
    elif cfg.flow != "analytic":
        raise ValueError(f"data.synthetic.flow must be 'analytic' or 'rendered', got {cfg.flow!r}")
    return recordings, scene


def write_world(cfg: WorldConfig, out: str | Path) -> Path:
    """Generate the world and write it in our on-disk layout (atomically)."""
    recordings = generate_world(cfg)
    camera = {
        "model": "pinhole",
        "focal_px": cfg.camera.focal_px,
        "principal_point": [cfg.camera.width / 2, cfg.camera.height / 2],
        "mount_height_m": cfg.camera.mount_height_m,
    }
    generator = {
        "name": "nemo_lab.synthetic",
        **{k: v for k, v in asdict(cfg).items() if k != "camera"},
    }
    return write_dataset(out, recordings, camera=camera, generator=generator)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="folder to write the dataset to")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--videos", type=int, default=WorldConfig.videos)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    start = time.perf_counter()
    root = write_world(WorldConfig(videos=args.videos, seed=args.seed), args.out)
    from nemo_lab.data.store import read_manifest

    counts = read_manifest(root)["counts"]
    print(f"wrote {root}: {counts} in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
