"""Pedestrian data: ETH/UCY readers, resampling, synthetic walks and jittable window sampling.

`mrrd_jax.data.report` (the data summary CLI) is not imported here so that
``python -m mrrd_jax.data.report`` runs cleanly.
"""

from mrrd_jax.data.eth_ucy import (
    EVAL_SCENES,
    EXTRA_TRAIN_SCENES,
    SCENES,
    TRAIN_SCENES,
    DataError,
    SceneSpec,
    SourceFile,
    Track,
    find_data_root,
    load_scene,
    load_scenes,
    read_four_column,
    read_obsmat,
    split_by_time,
)
from mrrd_jax.data.resample import load_resampled, resample_track, resample_tracks
from mrrd_jax.data.synthetic import synthetic_tracks
from mrrd_jax.data.windows import TrackBank, Windows, build_bank, sample_windows, urgency_reach_counts

__all__ = [
    "DataError",
    "EVAL_SCENES",
    "EXTRA_TRAIN_SCENES",
    "SCENES",
    "SceneSpec",
    "SourceFile",
    "TRAIN_SCENES",
    "Track",
    "TrackBank",
    "Windows",
    "build_bank",
    "find_data_root",
    "load_resampled",
    "load_scene",
    "load_scenes",
    "read_four_column",
    "read_obsmat",
    "resample_track",
    "resample_tracks",
    "sample_windows",
    "split_by_time",
    "synthetic_tracks",
    "urgency_reach_counts",
]
