"""Synthetic human-like walks for training and tests when no real data is available.

Each walker is a unicycle: its speed tracks a slowly varying preferred speed (1.0-1.5 m/s
base, Ornstein-Uhlenbeck drift) with bounded acceleration, occasionally slowing down or
stopping for 1-3 s; its heading turns smoothly (rate-limited, low-pass yaw rate) toward a
sequence of random waypoints 3-10 m ahead. Everything is vectorised over walkers and
deterministic under `seed`.
"""

from __future__ import annotations

import numpy as np

from mrrd_jax.config import WorldConfig
from mrrd_jax.data.eth_ucy import DataError

# Behaviour constants (SI units).
BASE_SPEED_RANGE = (1.0, 1.5)  # m/s, each walker's mean preferred speed
SPEED_DRIFT_STD = 0.1  # m/s, stationary std of the preferred-speed drift
SPEED_DRIFT_TAU = 5.0  # s, correlation time of that drift
SPEED_LIMITS = (0.8, 1.7)  # m/s, clip of the preferred speed
SPEED_TAU = 0.8  # s, time constant of speed tracking
MAX_ACCEL = 1.0  # m/s^2, bound on |dv/dt|
HEADING_GAIN = 1.5  # 1/s, desired yaw rate per radian of heading error
MAX_YAW_RATE = 1.2  # rad/s
YAW_TAU = 0.5  # s, low-pass time constant of the yaw rate
YAW_NOISE = 0.15  # rad/s, std of the yaw-rate disturbance per step
WAYPOINT_DIST = (3.0, 10.0)  # m, distance of the next waypoint
WAYPOINT_SPREAD = np.deg2rad(60.0)  # rad, std of the next waypoint's bearing from the heading
WAYPOINT_REACHED = 1.0  # m, a waypoint this close is replaced
SLOWDOWN_RATE = 1.0 / 12.0  # 1/s, rate of slow-down / stop events
SLOWDOWN_DURATION = (1.0, 3.0)  # s
SLOWDOWN_SPEED = (0.2, 0.6)  # m/s, target speed of a slow-down (half of the events are full stops)
START_BOX = 8.0  # m, starts are uniform in [-START_BOX, START_BOX]^2


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Wrap angles to [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _new_waypoints(rng: np.random.Generator, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Waypoints (k, 2) m ahead of positions pos (k, 2) with headings (k,) rad."""
    bearing = heading + rng.normal(0.0, WAYPOINT_SPREAD, size=heading.shape)
    dist = rng.uniform(*WAYPOINT_DIST, size=heading.shape)
    return pos + dist[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=-1)


def synthetic_tracks(n: int, length: int = 200, dt: float = WorldConfig.dt, seed: int = 0) -> list[np.ndarray]:
    """`n` synthetic walks, each (length, 2) float64 m sampled every dt s. Deterministic in seed."""
    if int(n) != n or n < 1:
        raise DataError(f"n must be a positive integer, got {n!r}")
    if int(length) != length or length < 2:
        raise DataError(f"length must be an integer >= 2 waypoints, got {length!r}")
    if not (np.isfinite(dt) and dt > 0):
        raise DataError(f"dt must be a positive number of seconds, got {dt!r}")
    n, length = int(n), int(length)
    rng = np.random.default_rng(seed)

    pos = rng.uniform(-START_BOX, START_BOX, size=(n, 2))
    heading = rng.uniform(-np.pi, np.pi, size=n)
    base = rng.uniform(*BASE_SPEED_RANGE, size=n)
    drift = rng.normal(0.0, SPEED_DRIFT_STD, size=n)
    speed = base * rng.uniform(0.6, 1.0, size=n)
    yaw_rate = np.zeros(n)
    waypoint = _new_waypoints(rng, pos, heading)
    slow_left = np.zeros(n)  # s remaining in the current slow-down (0: none)
    slow_target = np.zeros(n)  # m/s, target speed during that slow-down

    drift_decay = np.exp(-dt / SPEED_DRIFT_TAU)
    drift_noise = SPEED_DRIFT_STD * np.sqrt(1.0 - drift_decay**2)
    out = np.empty((n, length, 2))
    out[:, 0] = pos
    for k in range(1, length):
        # Waypoint sequence.
        reached = np.linalg.norm(waypoint - pos, axis=-1) < WAYPOINT_REACHED
        if np.any(reached):
            waypoint[reached] = _new_waypoints(rng, pos[reached], heading[reached])
        # Slow-down / stop events.
        start = (slow_left <= 0) & (rng.random(n) < SLOWDOWN_RATE * dt)
        slow_left = np.where(start, rng.uniform(*SLOWDOWN_DURATION, size=n), slow_left - dt)
        stop = rng.random(n) < 0.5
        slow_target = np.where(start, np.where(stop, 0.0, rng.uniform(*SLOWDOWN_SPEED, size=n)), slow_target)
        # Speed: preferred speed with slow drift, tracked with bounded acceleration.
        drift = drift * drift_decay + drift_noise * rng.normal(size=n)
        preferred = np.clip(base + drift, *SPEED_LIMITS)
        target = np.where(slow_left > 0, slow_target, preferred)
        accel = np.clip((target - speed) / SPEED_TAU, -MAX_ACCEL, MAX_ACCEL)
        speed = np.maximum(speed + accel * dt, 0.0)
        # Heading: smooth, rate-limited turn toward the waypoint.
        to_wp = waypoint - pos
        error = _wrap(np.arctan2(to_wp[:, 1], to_wp[:, 0]) - heading)
        desired_rate = np.clip(HEADING_GAIN * error, -MAX_YAW_RATE, MAX_YAW_RATE)
        yaw_rate += (desired_rate - yaw_rate) * (dt / YAW_TAU) + YAW_NOISE * np.sqrt(dt) * rng.normal(size=n)
        yaw_rate = np.clip(yaw_rate, -MAX_YAW_RATE, MAX_YAW_RATE)
        heading = _wrap(heading + yaw_rate * dt)
        pos = pos + (speed * dt)[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        out[:, k] = pos
    return [out[i] for i in range(n)]
