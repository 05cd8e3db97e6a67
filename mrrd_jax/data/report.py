"""Summary statistics of the pedestrian scenes, as a dict / JSON.

    python -m mrrd_jax.data.report [--data PATH] [--scenes eth,hotel,...]

Per scene: track and point counts, step speeds (m/s) at the physical time base, track
durations (s) after resampling to dt, and the train/val split sizes. Per training group
(eth+hotel, and with the extra UCY scenes): how many window starts allow each urgency u.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from mrrd_jax.config import WorldConfig
from mrrd_jax.data.eth_ucy import (
    EXTRA_TRAIN_SCENES,
    SCENES,
    TRAIN_SCENES,
    DataError,
    Track,
    find_data_root,
    load_scene,
)
from mrrd_jax.data.resample import resample_tracks
from mrrd_jax.data.windows import build_bank, urgency_reach_counts

REACH_U = (32, 50, 80, 120, 160, 199)  # urgencies (waypoints) at which reach counts are reported
REACH_GROUPS = {
    "+".join(TRAIN_SCENES): TRAIN_SCENES,
    "+".join(TRAIN_SCENES + EXTRA_TRAIN_SCENES): TRAIN_SCENES + EXTRA_TRAIN_SCENES,
}


def step_speeds(tracks: list[Track]) -> np.ndarray:
    """All per-step speeds |dxy| / dt (m/s) of the tracks, pooled."""
    parts = [np.linalg.norm(np.diff(tr.xy, axis=0), axis=-1) / np.diff(tr.t) for tr in tracks if len(tr) > 1]
    return np.concatenate(parts) if parts else np.zeros(0)


def _quantiles(values: np.ndarray, ndigits: int = 3) -> dict:
    if values.size == 0:
        return {"min": None, "median": None, "p90": None, "max": None}
    q = np.quantile(values, [0.0, 0.5, 0.9, 1.0])
    return {k: round(float(v), ndigits) for k, v in zip(("min", "median", "p90", "max"), q)}


def scene_summary(data_root, name: str, dt: float = WorldConfig.dt) -> dict:
    """Statistics of one scene (see module docstring)."""
    tracks = load_scene(data_root, name, "all")
    speeds = step_speeds(tracks)
    resampled = resample_tracks(tracks, dt)
    durations = np.array([tr.duration for tr in resampled])
    return {
        "files": [src.relpath for src in SCENES[name].files],
        "frame_dt_s": [src.frame_dt for src in SCENES[name].files],
        "frame_step": [src.frame_step for src in SCENES[name].files],
        "n_tracks": len(tracks),
        "n_points": int(sum(len(tr) for tr in tracks)),
        "median_speed_mps": round(float(np.median(speeds)), 3) if speeds.size else None,
        "speed_mps": _quantiles(speeds),
        "n_tracks_resampled": len(resampled),
        "n_waypoints_resampled": int(sum(len(tr) for tr in resampled)),
        "duration_s": _quantiles(durations, 1),
        "n_tracks_train": len(load_scene(data_root, name, "train")),
        "n_tracks_val": len(load_scene(data_root, name, "val")),
    }


def reach_summary(data_root, scenes, split: str, dt: float, horizon: int, u_max: int, reach_u) -> dict:
    """Window starts and per-urgency reach counts for the tracks of `scenes` (one split)."""
    tracks = [tr for name in scenes for tr in load_scene(data_root, name, split)]
    bank = build_bank([tr.xy for tr in resample_tracks(tracks, dt)], horizon=horizon)
    counts = urgency_reach_counts(bank, horizon, u_max)
    return {
        "n_tracks": int(bank.lengths.shape[0]),
        "n_window_starts": bank.num_pairs,
        "reach_counts": {str(u): int(counts[u]) for u in reach_u if horizon <= u < u_max},
    }


def data_report(
    data_root,
    scenes,
    *,
    dt: float = WorldConfig.dt,
    horizon: int = 32,
    u_max: int = 200,
    reach_u=REACH_U,
    splits=("all", "train"),
) -> dict:
    """{"data_root", "dt_s", "scenes": {name: summary}, "reach": {split: {group: summary}}}.

    Reach groups (eth+hotel, eth+hotel+zara3+uni_examples) are included when all their scenes
    are among `scenes`.
    """
    scenes = tuple(scenes)
    unknown = [s for s in scenes if s not in SCENES]
    if unknown:
        raise DataError(f"unknown scene(s) {unknown}; valid scenes: {sorted(SCENES)}")
    report = {
        "data_root": str(data_root),
        "dt_s": dt,
        "horizon": horizon,
        "u_max": u_max,
        "scenes": {name: scene_summary(data_root, name, dt) for name in scenes},
        "reach": {},
    }
    groups = {g: members for g, members in REACH_GROUPS.items() if set(members) <= set(scenes)}
    for split in splits:
        report["reach"][split] = {
            g: reach_summary(data_root, members, split, dt, horizon, u_max, reach_u) for g, members in groups.items()
        }
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="Summarise the ETH/UCY pedestrian scenes as JSON.")
    parser.add_argument("--data", default=None, help="eth_ucy folder (default: $MRRD_DATA or ../shared/data/eth_ucy)")
    parser.add_argument("--scenes", default=",".join(SCENES), help="comma-separated scene names")
    parser.add_argument("--dt", type=float, default=0.1, help="resampling step (s)")
    parser.add_argument("--horizon", type=int, default=32, help="window path length H (waypoints)")
    parser.add_argument("--u-max", type=int, default=200, help="one past the largest urgency (waypoints)")
    args = parser.parse_args(argv)
    try:
        root = find_data_root(args.data)
        if root is None:
            raise DataError("no data folder found: pass --data PATH or set MRRD_DATA")
        scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
        report = data_report(root, scenes, dt=args.dt, horizon=args.horizon, u_max=args.u_max)
    except DataError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
