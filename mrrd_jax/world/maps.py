"""Static obstacle maps with analytic signed distance fields (the paper's evaluation maps).

A `Map` holds fixed-capacity arrays of circles and axis-aligned boxes plus a validity mask per
slot, so maps with different contents have identical shapes and can be stacked and vmapped.
Everything is in metres. `sdf` and `inside_bounds` are pure jnp functions (jit / vmap / grad).

Built-in maps (`MAP_NAMES`), all on the workspace [-10, 10]^2:
  empty           no obstacles
  simple          circles r 0.9 m at (-5, 0) and (5, 0)
  spheres         the 15 circles of the paper's "spheres" map
  spheres_sparse  the first 7 of those

A map file is JSON: ``{"bounds": [xmin, ymin, xmax, ymax], "circles": [[x, y, r], ...],
"boxes": [[cx, cy, half_w, half_h], ...]}``; every key is optional (defaults: the standard
workspace, no circles, no boxes); "name" and "description" keys are allowed and ignored.
A file may hold any number of circles and boxes: its slot counts are rounded up to the next
capacity bucket (:func:`capacity_for`: 16, 32, 64, ... circles; 4, 8, 16, ... boxes), so maps of
similar size share one compiled shape. ``docs/maps/thirty_circles.json`` is an example.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


class MapError(ValueError):
    """A map name, file or obstacle specification is invalid."""


CIRCLE_CAPACITY = 16  # circle slots in every Map
BOX_CAPACITY = 4  # box slots in every Map
# A larger map doubles the slot count (16 -> 32 -> 64 circles): a few shapes to compile, not one per count.
DEFAULT_BOUNDS = (-10.0, -10.0, 10.0, 10.0)  # m, (xmin, ymin, xmax, ymax)
NO_OBSTACLE_DISTANCE = 1.0e3  # m, what `sdf` returns where no obstacle exists (finite on purpose)

MAP_NAMES = ("empty", "simple", "spheres", "spheres_sparse")

# (x, y, r) in m, the paper's circles in its order (spheres_sparse = the first 7).
_SPHERES = (
    (8.0, -3.0, 0.5),
    (4.0, 5.0, 0.75),
    (-3.0, 0.0, 0.75),
    (-8.0, 7.0, 0.8),
    (6.0, -8.0, 0.6),
    (-5.0, -6.0, 0.9),
    (9.0, 2.0, 0.7),
    (-2.0, 8.0, 0.5),
    (-9.0, -2.0, 1.0),
    (1.0, -9.0, 0.6),
    (7.0, 7.0, 0.8),
    (-6.0, 4.0, 0.7),
    (-3.0, -8.0, 0.9),
    (4.0, -4.0, 0.6),
    (-8.0, -8.0, 0.8),
)
_BUILTIN_CIRCLES = {
    "empty": (),
    "simple": ((-5.0, 0.0, 0.9), (5.0, 0.0, 0.9)),
    "spheres": _SPHERES,
    "spheres_sparse": _SPHERES[:7],
}


@struct.dataclass
class Map:
    """Fixed-capacity obstacle map. Masked-out slots hold zeros and are ignored everywhere."""

    circles: jax.Array  # (Q, 3) float32: x, y, r in m
    circle_mask: jax.Array  # (Q,) bool: slot holds a real circle
    boxes: jax.Array  # (P, 4) float32: cx, cy, half_w, half_h in m (axis-aligned)
    box_mask: jax.Array  # (P,) bool: slot holds a real box
    bounds: jax.Array  # (4,) float32: xmin, ymin, xmax, ymax in m


SAFE_NORM_EPS = 1e-12  # m^2, squared-norm floor of safe_norm (its gradient is 0 below it)


def safe_norm(x: jax.Array, axis: int = -1, eps: float = SAFE_NORM_EPS) -> jax.Array:
    """Euclidean norm along `axis` with a finite gradient everywhere.

    Computes sqrt(max(sum x^2, eps)): exact for |x| >= sqrt(eps) (1e-6 m by default), floored
    at sqrt(eps) below that, where the gradient is exactly 0 instead of NaN.
    """
    sq = jnp.sum(jnp.square(x), axis=axis)
    return jnp.sqrt(jnp.maximum(sq, eps))


# ----------------------------------------------------------------------------------------------
# Construction and validation (Python, at the edges)
# ----------------------------------------------------------------------------------------------


def _as_rows(value, field: str, width: int, names: str) -> np.ndarray:
    """Convert `value` to a finite (K, width) float array, or raise MapError naming `field`."""
    if value is None:
        return np.zeros((0, width), np.float64)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MapError(f"{field}: expected a list of [{names}] rows of numbers ({exc})") from exc
    if arr.size == 0:
        return np.zeros((0, width), np.float64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise MapError(f"{field}: expected shape (K, {width}) with rows [{names}], got {arr.shape}")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        row = int(bad[0][0])
        raise MapError(f"{field}: row {row} has a non-finite value {arr[row].tolist()}")
    return arr


def _check_capacity(count: int, capacity: int, field: str) -> None:
    if not isinstance(capacity, (int, np.integer)) or capacity < 0:
        raise MapError(f"{field}: capacity must be a non-negative int, got {capacity!r}")
    if count > capacity:
        raise MapError(f"{field}: {count} entries exceed the capacity of {capacity}")


def capacity_for(count: int, smallest: int) -> int:
    """Slots for ``count`` entries: ``smallest`` doubled until it holds them (16 -> 32 -> 64 ...)."""
    capacity = int(smallest)
    while capacity < count:
        capacity *= 2
    return capacity


def _pad(rows: np.ndarray, capacity: int) -> tuple[jax.Array, jax.Array]:
    count, width = rows.shape
    padded = np.zeros((capacity, width), np.float32)
    padded[:count] = rows
    mask = np.zeros((capacity,), bool)
    mask[:count] = True
    return jnp.asarray(padded), jnp.asarray(mask)


def _check_bounds(bounds) -> np.ndarray:
    try:
        arr = np.asarray(bounds, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MapError(f"bounds: expected [xmin, ymin, xmax, ymax] numbers ({exc})") from exc
    if arr.shape != (4,):
        raise MapError(f"bounds: expected 4 numbers [xmin, ymin, xmax, ymax], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MapError(f"bounds: values must be finite, got {arr.tolist()}")
    xmin, ymin, xmax, ymax = arr
    if not (xmin < xmax and ymin < ymax):
        raise MapError(f"bounds: need xmin < xmax and ymin < ymax, got {arr.tolist()}")
    return arr


def make_map(
    circles=None,
    boxes=None,
    bounds: Sequence[float] = DEFAULT_BOUNDS,
    circle_capacity: int = CIRCLE_CAPACITY,
    box_capacity: int = BOX_CAPACITY,
) -> Map:
    """Build a validated, padded `Map`.

    Args:
      circles: (K, 3) rows [x, y, r] in m (r > 0), K <= circle_capacity; None or [] for none.
      boxes: (L, 4) rows [cx, cy, half_w, half_h] in m (half extents > 0), L <= box_capacity.
      bounds: (4,) [xmin, ymin, xmax, ymax] in m with xmin < xmax, ymin < ymax.
      circle_capacity, box_capacity: slot counts Q and P of the result.
    Raises:
      MapError naming the field ("circles", "boxes", "bounds") and the problem.
    """
    c = _as_rows(circles, "circles", 3, "x, y, r")
    b = _as_rows(boxes, "boxes", 4, "cx, cy, half_w, half_h")
    bnd = _check_bounds(bounds)
    bad_r = np.flatnonzero(c[:, 2] <= 0) if len(c) else np.zeros(0, int)
    if bad_r.size:
        row = int(bad_r[0])
        raise MapError(f"circles: radius must be > 0, row {row} has r={c[row, 2]:g}")
    bad_h = np.flatnonzero(np.any(b[:, 2:] <= 0, axis=1)) if len(b) else np.zeros(0, int)
    if bad_h.size:
        row = int(bad_h[0])
        raise MapError(
            f"boxes: half extents must be > 0, row {row} has half_w={b[row, 2]:g}, half_h={b[row, 3]:g}"
        )
    _check_capacity(len(c), circle_capacity, "circles")
    _check_capacity(len(b), box_capacity, "boxes")
    circ, circ_mask = _pad(c, int(circle_capacity))
    box, box_mask = _pad(b, int(box_capacity))
    return Map(
        circles=circ,
        circle_mask=circ_mask,
        boxes=box,
        box_mask=box_mask,
        bounds=jnp.asarray(bnd, jnp.float32),
    )


_FILE_KEYS = {"bounds", "circles", "boxes", "name", "description"}


def _load_map_file(path: Path) -> Map:
    try:
        text = path.read_text()
    except OSError as exc:
        raise MapError(f"{path}: cannot read map file ({exc})") from exc
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MapError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise MapError(f"{path}: expected a JSON object with bounds/circles/boxes, got {type(data).__name__}")
    unknown = sorted(set(data) - _FILE_KEYS)
    if unknown:
        raise MapError(f"{path}: unknown field(s) {unknown}; allowed: {sorted(_FILE_KEYS)}")
    for key in ("circles", "boxes"):
        if key in data and not isinstance(data[key], list):
            raise MapError(f"{path}: {key}: expected a list of rows, got {type(data[key]).__name__}")
    circles, boxes = data.get("circles") or [], data.get("boxes") or []
    try:
        return make_map(
            circles=circles,
            boxes=boxes,
            bounds=data.get("bounds", DEFAULT_BOUNDS),
            circle_capacity=capacity_for(len(circles), CIRCLE_CAPACITY),
            box_capacity=capacity_for(len(boxes), BOX_CAPACITY),
        )
    except MapError as exc:
        raise MapError(f"{path}: {exc}") from exc


def get_map(name_or_path: Union[str, os.PathLike, Map]) -> Map:
    """A built-in map by name (see `MAP_NAMES`), or a map loaded from a JSON file path.

    A `Map` passed in is returned unchanged. Raises MapError for an unknown name (listing the
    valid ones) or a malformed file (naming the file and the field).
    """
    if isinstance(name_or_path, Map):
        return name_or_path
    if isinstance(name_or_path, str) and name_or_path in _BUILTIN_CIRCLES:
        return make_map(circles=_BUILTIN_CIRCLES[name_or_path])
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise MapError(f"map: expected a name or a path, got {type(name_or_path).__name__}")
    path = Path(name_or_path)
    if path.is_file():
        return _load_map_file(path)
    if path.suffix.lower() == ".json" or os.sep in str(name_or_path):
        raise MapError(f"{path}: map file not found")
    raise MapError(
        f"unknown map {str(name_or_path)!r}; valid names: {', '.join(MAP_NAMES)} "
        "(or a path to a JSON map file)"
    )


# ----------------------------------------------------------------------------------------------
# Geometry (pure jnp)
# ----------------------------------------------------------------------------------------------


def circle_sdf(circles: jax.Array, points: jax.Array) -> jax.Array:
    """Signed distance (m) from points (..., 2) to each circle (Q, 3) -> (..., Q)."""
    offset = points[..., None, :] - circles[:, :2]
    return safe_norm(offset) - circles[:, 2]


def box_sdf(boxes: jax.Array, points: jax.Array) -> jax.Array:
    """Signed distance (m) from points (..., 2) to each axis-aligned box (P, 4) -> (..., P)."""
    q = jnp.abs(points[..., None, :] - boxes[:, :2]) - boxes[:, 2:]  # (..., P, 2)
    outside = safe_norm(jnp.maximum(q, 0.0))
    inside = jnp.minimum(jnp.max(q, axis=-1), 0.0)
    return outside + inside


def sdf(m: Map, points: jax.Array) -> jax.Array:
    """Signed distance (m) from points (..., 2) to the nearest obstacle -> (...).

    Negative inside an obstacle. Masked slots are ignored; with no obstacle at all the result is
    NO_OBSTACLE_DISTANCE (1e3 m, finite). Gradients are finite everywhere, including at a circle
    centre (where it is 0). The workspace bounds are not obstacles (see `inside_bounds`).
    """
    points = jnp.asarray(points)
    big = jnp.asarray(NO_OBSTACLE_DISTANCE, points.dtype)
    d_circ = jnp.where(m.circle_mask, circle_sdf(m.circles, points), big)
    d_box = jnp.where(m.box_mask, box_sdf(m.boxes, points), big)
    nearest = jnp.minimum(jnp.min(d_circ, axis=-1, initial=big), jnp.min(d_box, axis=-1, initial=big))
    return nearest


def inside_bounds(m: Map, points: jax.Array, margin: float = 0.0) -> jax.Array:
    """(...) bool: points (..., 2) lie within the workspace shrunk by `margin` m (edges count)."""
    xmin, ymin, xmax, ymax = m.bounds[0], m.bounds[1], m.bounds[2], m.bounds[3]
    x, y = points[..., 0], points[..., 1]
    return (x >= xmin + margin) & (x <= xmax - margin) & (y >= ymin + margin) & (y <= ymax - margin)


def outside_distance(m: Map, points: jax.Array) -> jax.Array:
    """(...) m: how far points (..., 2) lie outside the workspace (0 inside it or on its edge; the
    larger of the two axes' overshoots)."""
    low, high = m.bounds[:2] - points, points - m.bounds[2:]
    return jnp.maximum(jnp.max(jnp.maximum(low, high), axis=-1), 0.0)


__all__ = [
    "BOX_CAPACITY",
    "CIRCLE_CAPACITY",
    "capacity_for",
    "DEFAULT_BOUNDS",
    "MAP_NAMES",
    "NO_OBSTACLE_DISTANCE",
    "Map",
    "MapError",
    "box_sdf",
    "circle_sdf",
    "get_map",
    "inside_bounds",
    "make_map",
    "outside_distance",
    "safe_norm",
    "sdf",
]
