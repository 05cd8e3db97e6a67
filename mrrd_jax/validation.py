"""Input checks at the Python boundary: clear errors naming the field, never inside jit."""

from __future__ import annotations

import numpy as np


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
