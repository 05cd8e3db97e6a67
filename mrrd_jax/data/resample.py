"""Resampling of 2.5 Hz pedestrian tracks to the planner's time step (default 0.1 s).

Interpolation is a C1 cubic Hermite spline whose tangents are finite differences of the
samples (central chords inside, one-sided at the ends). It passes through every sample, is
exact for constant-velocity motion, and never extrapolates: the output grid is
t0, t0 + dt, ... up to the last sample time.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mrrd_jax.config import WorldConfig
from mrrd_jax.data.eth_ucy import DataError, Track, load_scenes

_GRID_TOL = 1e-6  # s, a grid time this close past the last sample counts as the last sample


def finite_difference_tangents(t: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Velocity estimates (L, 2) m/s at the samples t (L,) s, xy (L, 2) m; L >= 2.

    Interior: (xy[i+1] - xy[i-1]) / (t[i+1] - t[i-1]); ends: one-sided differences.
    """
    chord = np.diff(xy, axis=0) / np.diff(t)[:, None]  # (L-1, 2)
    tangents = np.empty_like(xy)
    tangents[0] = chord[0]
    tangents[-1] = chord[-1]
    if xy.shape[0] > 2:
        tangents[1:-1] = (xy[2:] - xy[:-2]) / (t[2:] - t[:-2])[:, None]
    return tangents


def hermite_interpolate(t: np.ndarray, xy: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation of samples (t (L,), xy (L, 2)) at query times tq (Q,).

    Every query must lie in [t[0], t[-1]] (checked). Returns (Q, 2).
    """
    if tq.size and (tq[0] < t[0] or tq[-1] > t[-1]):
        raise DataError(f"query times [{tq[0]}, {tq[-1]}] s leave the track's span [{t[0]}, {t[-1]}] s")
    tangents = finite_difference_tangents(t, xy)
    k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.shape[0] - 2)  # interval index
    h = (t[k + 1] - t[k])[:, None]  # (Q, 1) s
    s = (tq - t[k])[:, None] / h  # (Q, 1) in [0, 1]
    s2, s3 = s * s, s * s * s
    h00 = 2 * s3 - 3 * s2 + 1
    h10 = s3 - 2 * s2 + s
    h01 = -2 * s3 + 3 * s2
    h11 = s3 - s2
    return h00 * xy[k] + h10 * h * tangents[k] + h01 * xy[k + 1] + h11 * h * tangents[k + 1]


def resample_grid(t0: float, t_end: float, dt: float) -> np.ndarray:
    """Times t0 + k dt (s) for k = 0, 1, ... while <= t_end (within 1e-6 s; the last is clamped)."""
    n = int(np.floor((t_end - t0) / dt + _GRID_TOL)) + 1
    grid = t0 + np.arange(n, dtype=np.float64) * dt
    return np.minimum(grid, t_end)


def resample_track(track: Track, dt: float = WorldConfig.dt) -> Track:
    """Resample a track (>= 2 points, strictly increasing t) onto a uniform grid of step dt (s).

    The result starts at the first sample, ends at or before the last one (exactly at it when
    the span is a multiple of dt) and passes through every sample that falls on the grid.
    """
    if not (np.isfinite(dt) and dt > 0):
        raise DataError(f"dt must be a positive number of seconds, got {dt!r}")
    t = np.asarray(track.t, dtype=np.float64)
    xy = np.asarray(track.xy, dtype=np.float64)
    where = f"track {track.scene!r} ped {track.ped_id}"
    if t.ndim != 1 or xy.shape != (t.shape[0], 2):
        raise DataError(f"{where}: expected t (L,) and xy (L, 2), got {t.shape} and {xy.shape}")
    if t.shape[0] < 2:
        raise DataError(f"{where}: needs at least 2 points to resample, has {t.shape[0]}")
    if np.any(np.diff(t) <= 0):
        raise DataError(f"{where}: times must be strictly increasing")
    tq = resample_grid(float(t[0]), float(t[-1]), float(dt))
    return dataclasses.replace(track, t=tq, xy=hermite_interpolate(t, xy, tq))


def resample_tracks(tracks: list[Track], dt: float = WorldConfig.dt, min_duration_s: float = 0.0) -> list[Track]:
    """Resample every track to step dt (s); drop tracks with < 2 points or duration < min_duration_s."""
    out = []
    for track in tracks:
        if len(track.t) < 2 or track.duration < min_duration_s:
            continue
        out.append(resample_track(track, dt))
    return out


def load_resampled(
    data_root,
    scenes,
    split: str = "all",
    dt: float = WorldConfig.dt,
    min_duration_s: float = 0.0,
) -> list[Track]:
    """Load scenes (names of `SCENES`) with `load_scenes` and resample them to step dt (s)."""
    return resample_tracks(load_scenes(data_root, scenes, split), dt, min_duration_s)
