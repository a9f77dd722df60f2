"""Who moves how: the ego's kinematic drive through an intersection (one of five manoeuvres) and
the other vehicles' behaviours, which react to the ego. Vectorised over videos and agents."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nemo_lab.data.synthetic.config import (
    BEHAVIOURS,
    CLASS_SHARE,
    CLASS_SIZES,
    MANOEUVRES,
    WorldConfig,
)


def rate_limit(current: np.ndarray, target: np.ndarray, max_step: float) -> np.ndarray:
    return current + np.clip(target - current, -max_step, max_step)


@dataclass
class EgoPath:
    pos: np.ndarray  # (V, S, 2) world x forward (initial road), y left
    heading: np.ndarray  # (V, S)
    speed: np.ndarray  # (V, S)
    yaw_rate: np.ndarray  # (V, S)
    manoeuvre: np.ndarray  # (V,) index into MANOEUVRES
    junction_x: np.ndarray  # (V,) x of the intersection centre on the initial road


def simulate_ego(cfg: WorldConfig, rng: np.random.Generator, steps: int) -> EgoPath:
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
        accel = rate_limit(accel, accel_cmd, 4.0 * dt)
        v = np.clip(v + accel * dt, 0.0, cfg.max_speed_mps)
        accel = np.where((v <= 0.0) & (accel < 0), 0.0, accel)

        # Heading: follow the road (0), or turn by +-90 degrees once at the junction.
        start_turn = (direction != 0) & (x >= junction_x - turn_radius)
        target_psi = np.where(start_turn | turned, direction * np.pi / 2, 0.0)
        turned = turned | (start_turn & (np.abs(psi - direction * np.pi / 2) < 0.05))
        w_limit = np.minimum(v / turn_radius, 0.7)
        wiggle = 0.9 * wiggle + rng.normal(0.0, 0.004, V)
        w_cmd = np.clip(2.0 * (target_psi - psi), -w_limit, w_limit) + wiggle
        w = rate_limit(w, w_cmd, 0.8 * dt)
        xy = xy + (v * dt)[:, None] * np.stack([np.cos(psi), np.sin(psi)], axis=-1)
        psi = psi + w * dt
        pos[:, t], heading[:, t], speed[:, t], yaw_rate[:, t] = xy, psi, v, w
    return EgoPath(pos, heading, speed, yaw_rate, manoeuvre, junction_x)


@dataclass
class AgentPaths:
    pos: np.ndarray  # (V, A, S, 2)
    heading: np.ndarray  # (V, A, S)
    size: np.ndarray  # (V, A, 3) length, width, height
    behaviour: np.ndarray  # (V, A)


def interp_time(values: np.ndarray, t: np.ndarray) -> np.ndarray:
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


def simulate_agents(
    cfg: WorldConfig, rng: np.random.Generator, ego: EgoPath, steps: int
) -> AgentPaths:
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
    lead_pos = interp_time(ego.pos, t_idx)
    lead_head = interp_time(ego.heading, t_idx)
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
        w = rate_limit(w, np.clip(2.0 * (desired - psi), -w_limit, w_limit), 1.0 * dt)
        x = x + v * dt * np.cos(psi)
        y = y + v * dt * np.sin(psi)
        psi = psi + w * dt
        pos[:, :, t, 0], pos[:, :, t, 1], heading[:, :, t] = x, y, psi
    pos = np.where(is_["lead"][..., None, None], lead_pos, pos)
    heading = np.where(is_["lead"][..., None], lead_head, heading)
    return AgentPaths(pos, heading, size, behaviour)
