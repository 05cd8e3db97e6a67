"""Input checks at the Python boundary: clear errors naming the field, never inside jit.

Generic array checks (shape, finiteness, bounds, writable folders) and the checks of a
segment's inputs (:func:`build_map`, :func:`check_in_map`, :func:`check_clear_of_obstacles`,
:func:`check_start_separation`, :func:`check_segment_state`) used by
:meth:`mrrd_jax.segment.SegmentState.create` and :func:`mrrd_jax.segment.plan_segment`.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from mrrd_jax.world.maps import CIRCLE_CAPACITY, Map, MapError, capacity_for, get_map, make_map, sdf


class InputError(ValueError):
    """A user-supplied array has the wrong shape, non-finite values or impossible content."""


def as_array(name: str, value, shape: tuple, dtype=np.float32) -> np.ndarray:
    """Convert and check the shape; ``None`` entries of ``shape`` match any size."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: cannot be read as a {np.dtype(dtype).name} array ({exc})") from exc
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name}: expected shape {want}, got {arr.shape}")
    return arr


def check_finite(name: str, arr: np.ndarray) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(f"{name}: contains NaN or infinite values (first at index {idx})")


def points(name: str, value, n: int | None = None) -> np.ndarray:
    """(n, 2) finite float32 array of positions (m) or velocities (m/s)."""
    arr = as_array(name, value, (n, 2))
    check_finite(name, arr)
    return arr


def check_in_bounds(name: str, pts: np.ndarray, bounds, margin: float = 0.0) -> None:
    """pts (..., 2) inside the rectangle bounds = (xmin, ymin, xmax, ymax)."""
    b = np.asarray(bounds, np.float64)
    flat = pts.reshape(-1, 2)
    out = (flat[:, 0] < b[0] + margin) | (flat[:, 1] < b[1] + margin) | (flat[:, 0] > b[2] - margin) | (flat[:, 1] > b[3] - margin)
    if out.any():
        i = int(np.argmax(out))
        raise InputError(f"{name}[{i}] = {flat[i].tolist()} is outside the workspace {b.tolist()}")


def check_writable_dir(name: str, path) -> None:
    """Create ``path`` if needed and prove it is writable; InputError naming ``name`` otherwise."""
    from pathlib import Path

    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".mrrd_write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise InputError(f"{name} {path}: not writable ({exc})") from exc


def robot_arrays(positions, goals, velocities, names=("positions", "goals", "velocities")):
    """Validated (N, 2) starts, goals and velocities (zeros when ``velocities`` is None), N >= 1."""
    pos = points(names[0], positions)
    n = pos.shape[0]
    if n == 0:
        raise InputError(f"{names[0]}: no robots (N = 0)")
    goal = points(names[1], goals, n)
    vel = np.zeros_like(pos) if velocities is None else points(names[2], velocities, n)
    return pos, goal, vel


# ----------------------------------------------------------------------------------------------
# Segment inputs
# ----------------------------------------------------------------------------------------------


def build_map(map_spec, obstacles) -> Map:
    """The map of a segment: a built-in name, JSON path or Map (None: "empty") plus extra circles (Q, 3)."""
    try:
        base = get_map("empty" if map_spec is None else map_spec)
    except MapError as exc:
        raise InputError(f"map: {exc}") from exc
    if obstacles is None:
        return base
    extra = as_array("obstacles", obstacles, (None, 3))
    check_finite("obstacles", extra)
    bad = np.flatnonzero(extra[:, 2] <= 0)
    if bad.size:
        raise InputError(f"obstacles[{int(bad[0])}]: radius must be > 0, got {float(extra[bad[0], 2]):g}")
    circles = np.concatenate([np.asarray(base.circles)[np.asarray(base.circle_mask)], extra], axis=0)
    boxes = np.asarray(base.boxes)[np.asarray(base.box_mask)]
    capacity = capacity_for(len(circles), max(CIRCLE_CAPACITY, base.circles.shape[0]))  # bucketed: few shapes
    try:
        return make_map(circles=circles, boxes=boxes, bounds=np.asarray(base.bounds),
                        circle_capacity=capacity, box_capacity=base.boxes.shape[0])
    except MapError as exc:
        raise InputError(f"obstacles: {exc}") from exc


def check_in_map(name: str, pts: np.ndarray, mask: np.ndarray, wmap: Map) -> None:
    """Active rows of pts (N, 2) inside the map's bounds; the error names the row index."""
    b = np.asarray(wmap.bounds, np.float64)
    out = mask & ((pts[:, 0] < b[0]) | (pts[:, 1] < b[1]) | (pts[:, 0] > b[2]) | (pts[:, 1] > b[3]))
    if out.any():
        i = int(np.argmax(out))
        raise InputError(f"{name}[{i}] = {pts[i].tolist()} is outside the workspace {b.tolist()}")


def check_clear_of_obstacles(name: str, pts: np.ndarray, mask: np.ndarray, wmap: Map, radius: float) -> None:
    """Active rows of pts (N, 2) at least ``radius`` m (the robot radius) from every obstacle."""
    clearance = np.asarray(sdf(wmap, jnp.asarray(pts)))
    bad = np.flatnonzero(mask & (clearance < radius))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{name}[{i}] = {pts[i].tolist()} is inside or too close to an obstacle "
            f"(clearance {clearance[i]:.3f} m < robot radius {radius} m)"
        )


def check_speeds(name: str, vel: np.ndarray, mask: np.ndarray, limit: float) -> None:
    """Active rows of vel (N, 2) m/s no faster than ``limit`` m/s (a faster robot can follow no sample)."""
    speed = np.linalg.norm(vel, axis=-1)
    bad = np.flatnonzero(mask & (speed > limit))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{name}[{i}] = {vel[i].tolist()}: speed {speed[i]:.3g} m/s exceeds the speed limit {limit:g} m/s "
            "(SamplerConfig.speed_limit; no sample can start that fast, so the robot would only hold; "
            "pass speed_limit= to accept it)"
        )


def check_start_separation(pos: np.ndarray, mask: np.ndarray, min_dist: float) -> None:
    """No two active starts (N, 2) closer than ``min_dist`` m (the robot-robot collision distance)."""
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    close = (d < min_dist) & mask[:, None] & mask[None, :] & ~np.eye(len(pos), dtype=bool)
    if close.any():
        i, j = (int(v) for v in np.argwhere(close)[0])
        raise InputError(
            f"positions[{i}] and positions[{j}] are {d[i, j]:.3f} m apart, closer than the collision "
            f"distance {min_dist} m (pass allow_start_collisions=True to plan anyway)"
        )


def check_segment_state(state, horizon: int) -> None:
    """Structural checks at the boundary (geometry is checked by SegmentState.create)."""
    from mrrd_jax.segment import SegmentState

    if not isinstance(state, SegmentState):
        raise InputError(f"state: expected a SegmentState (use SegmentState.create), got {type(state).__name__}")
    pos = np.asarray(state.positions)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise InputError(f"state.positions: expected shape (N, 2), got {pos.shape}")
    n = pos.shape[0]
    if n == 0:
        raise InputError("state.positions: no robots (N = 0)")
    check_finite("state.positions", pos)
    for name in ("velocities", "goals"):
        check_finite(f"state.{name}", as_array(f"state.{name}", getattr(state, name), (n, 2)))
    as_array("state.robot_mask", state.robot_mask, (n,), bool)
    hum = as_array("state.humans", state.humans, (None, None, 2))
    if hum.shape[1] != horizon:
        raise InputError(f"state.humans: horizon {hum.shape[1]} differs from the planner's H = {horizon}")
    check_finite("state.humans", hum)
    as_array("state.human_mask", state.human_mask, hum.shape[:2], bool)
    if (state.prior_path is None) != (state.prior_mask is None):
        raise InputError("state.prior_path / state.prior_mask: give both or neither")
    if state.prior_path is not None:
        check_finite("state.prior_path", as_array("state.prior_path", state.prior_path, (n, horizon, 2)))
        as_array("state.prior_mask", state.prior_mask, (n,), bool)
