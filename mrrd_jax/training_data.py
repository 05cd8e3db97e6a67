"""Where training windows come from: real ETH/UCY tracks or synthetic walks.

``training_banks(source, ...)`` returns (train_bank, val_bank, description) for the trainer.
``source`` is ``"synthetic"`` (no files needed), ``"auto"`` (real data when a data folder is
found, else synthetic) or a path to a folder laid out like ``../shared/data/eth_ucy``.
Real data: ETH (eth + hotel) by default, as the paper; ``extra=True`` adds the UCY scenes that
evaluation never uses (zara3, uni_examples), which carry most of the long tracks. Validation
uses the last 20 % of each scene's time span, training the first 80 %.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mrrd_jax.config import WorldConfig
from mrrd_jax.data.eth_ucy import EXTRA_TRAIN_SCENES, TRAIN_SCENES, DataError, find_data_root
from mrrd_jax.data.resample import load_resampled
from mrrd_jax.data.synthetic import synthetic_tracks
from mrrd_jax.data.windows import TrackBank, build_bank, urgency_reach_counts


def training_banks(
    source: str | Path = "auto",
    *,
    horizon: int = 32,
    u_max: int = 200,
    extra: bool = True,
    dt: float = WorldConfig.dt,
    synthetic_paths: int = 2000,
    seed: int = 0,
) -> tuple[TrackBank, TrackBank, dict]:
    if str(source) == "synthetic":
        return _synthetic(horizon, u_max, synthetic_paths, dt, seed)
    if str(source) == "auto":
        root = find_data_root(None)
        if root is None:
            return _synthetic(horizon, u_max, synthetic_paths, dt, seed)
    else:
        root = find_data_root(source)  # raises DataError naming the path if it does not exist
    scenes = tuple(TRAIN_SCENES) + (tuple(EXTRA_TRAIN_SCENES) if extra else ())
    train_tracks = [t.xy for t in load_resampled(root, scenes, "train", dt)]
    val_tracks = [t.xy for t in load_resampled(root, scenes, "val", dt)]
    train_bank = build_bank(train_tracks, horizon)
    val_bank = build_bank(val_tracks, horizon)
    return train_bank, val_bank, _describe("eth_ucy", str(root), scenes, train_bank, val_bank, horizon, u_max, dt)


def _synthetic(horizon, u_max, n, dt, seed):
    train_bank = build_bank(synthetic_tracks(n, 200, dt, seed), horizon)
    val_bank = build_bank(synthetic_tracks(max(n // 10, 16), 200, dt, seed + 1), horizon)
    return train_bank, val_bank, _describe("synthetic", None, (), train_bank, val_bank, horizon, u_max, dt)


def _describe(kind, root, scenes, train_bank, val_bank, horizon, u_max, dt) -> dict:
    lengths = np.asarray(train_bank.lengths)
    reach = urgency_reach_counts(train_bank, horizon, u_max)
    return {
        "source": kind,
        "data_root": root,
        "scenes": list(scenes),
        "dt_s": dt,
        "train_tracks": int(lengths.shape[0]),
        "val_tracks": int(np.asarray(val_bank.lengths).shape[0]),
        "train_window_starts": int(train_bank.num_pairs),
        "val_window_starts": int(val_bank.num_pairs),
        "track_length_s": {
            "min": float(lengths.min() * dt),
            "median": float(np.median(lengths) * dt),
            "p90": float(np.percentile(lengths, 90) * dt),
            "max": float(lengths.max() * dt),
        },
        # urgencies outside [horizon, u_max) are left out (a fixed-time bank has u_max = horizon + 1)
        "starts_reaching_u": {str(u): int(reach[u]) for u in (horizon, 50, 80, 120, 160, u_max - 1) if horizon <= u < u_max},
    }


__all__ = ["training_banks", "DataError"]
