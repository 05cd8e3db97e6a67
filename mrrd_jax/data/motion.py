"""Examples for the learned human motion predictor: (history, neighbours, future) from ETH/UCY.

A scene's tracks are put on one time grid of step ``dt`` (:func:`scene_grids`: positions
(P, S, 2), present (P, S); grid step k is time k dt, positions interpolated with the same cubic
Hermite spline as the planner's data, exact at the recorded samples), and every (human, step)
whose next ``pred_steps`` positions are all recorded and whose current and previous positions are
seen becomes an example (:func:`build_examples`), observed with the same code the rollouts use
(:func:`mrrd_jax.world.learned.observe`).

Two protocols (:func:`protocol_examples`):

- ``"planner"`` (the bundled predictor): dt 0.1 s, 10 observed / 32 predicted steps, trained on
  the scenes the planner's model uses (eth, hotel, zara3, uni_examples; first 80 % of each
  sequence's time span), validated on their last 20 %; never the evaluation scenes of the tables.
- ``"standard"`` (the ETH/UCY benchmark, Social GAN / Trajectron++ splits): dt 0.4 s, 8 observed /
  12 predicted, leave one scene out: test = the whole test scene, train / val = the first 80 % /
  last 20 % of every other scene, zara3 and uni_examples included. Our eth is read from the raw
  obsmat on its true 0.4 s time base (the popular biwi_eth.txt is time-stretched, see
  :mod:`mrrd_jax.data.eth_ucy`), so eth figures are not comparable digit for digit with papers.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mrrd_jax.config import PredictorModelConfig
from mrrd_jax.data.eth_ucy import EVAL_SCENES, EXTRA_TRAIN_SCENES, TRAIN_SCENES, DataError, Track, load_scenes
from mrrd_jax.data.resample import hermite_interpolate

PROTOCOLS = ("planner", "standard")
STANDARD_SCENES = ("eth", "hotel", "univ", "zara1", "zara2")  # the five test scenes of the benchmark
PLANNER_TRAIN_SCENES = tuple(TRAIN_SCENES) + tuple(EXTRA_TRAIN_SCENES)


def protocol_model(protocol: str) -> PredictorModelConfig:
    """The observation / prediction lengths and dt of a protocol."""
    if protocol == "planner":
        return PredictorModelConfig()
    if protocol == "standard":
        return PredictorModelConfig(obs_steps=8, pred_steps=12, dt=0.4)
    raise DataError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")


@dataclasses.dataclass(frozen=True)
class SceneGrid:
    """One recording's humans on a common time grid."""

    name: str
    positions: np.ndarray  # (P, S, 2) float32 m, 0 where absent
    present: np.ndarray  # (P, S) bool


@dataclasses.dataclass(frozen=True)
class Examples:
    """E prediction examples (numpy; the trainer moves them to the device)."""

    history: np.ndarray  # (E, O, 2) float32 m, world frame, the current step last
    history_mask: np.ndarray  # (E, O) bool
    neighbours: np.ndarray  # (E, N, O, 2) float32 m
    neighbour_mask: np.ndarray  # (E, N, O) bool
    future: np.ndarray  # (E, T, 2) float32 m, the next T positions

    def __len__(self) -> int:
        return int(self.history.shape[0])

    def take(self, index) -> "Examples":
        return Examples(*(np.asarray(a)[index] for a in dataclasses.astuple(self)))

    @staticmethod
    def concatenate(parts: list["Examples"], cfg: PredictorModelConfig) -> "Examples":
        if not parts:
            o, n, t = cfg.obs_steps, cfg.neighbours, cfg.pred_steps
            return Examples(np.zeros((0, o, 2), np.float32), np.zeros((0, o), bool), np.zeros((0, n, o, 2), np.float32),
                            np.zeros((0, n, o), bool), np.zeros((0, t, 2), np.float32))
        return Examples(*(np.concatenate(arrs, axis=0) for arrs in zip(*(dataclasses.astuple(p) for p in parts))))


def scene_grids(tracks: list[Track], dt: float) -> list[SceneGrid]:
    """One grid per recording (``Track.scene``): every track resampled at the grid times k dt
    inside its span (none extrapolated)."""
    by_scene: dict[str, list[Track]] = {}
    for tr in tracks:
        if len(tr) >= 2:
            by_scene.setdefault(tr.scene, []).append(tr)
    grids = []
    for name, group in sorted(by_scene.items()):
        first = [int(np.ceil(tr.t[0] / dt - 1e-6)) for tr in group]
        last = [int(np.floor(tr.t[-1] / dt + 1e-6)) for tr in group]
        k0 = min(first)
        steps = max(last) - k0 + 1
        pos = np.zeros((len(group), steps, 2), np.float32)
        pres = np.zeros((len(group), steps), bool)
        for i, (tr, a, b) in enumerate(zip(group, first, last)):
            if b < a:
                continue
            tq = np.minimum(np.maximum(np.arange(a, b + 1) * dt, tr.t[0]), tr.t[-1])
            pos[i, a - k0 : b - k0 + 1] = hermite_interpolate(np.asarray(tr.t, float), np.asarray(tr.xy, float), tq)
            pres[i, a - k0 : b - k0 + 1] = True
        grids.append(SceneGrid(name, pos, pres))
    return grids


def build_examples(grid: SceneGrid, cfg: PredictorModelConfig, *, stride: int = 1, chunk: int = 64) -> Examples:
    """Every ``stride``-th step t of every human seen at t - 1 and t with all of t + 1 .. t + T recorded."""
    p, s = grid.present.shape
    t = cfg.pred_steps
    if p == 0 or s < t + 2:
        return Examples.concatenate([], cfg)
    positions = jnp.asarray(grid.positions)
    present = jnp.asarray(grid.present)
    observe_many = _observe_many(cfg)
    # future fully recorded: a run of T present steps after t
    pres = grid.present
    csum = np.concatenate([np.zeros((p, 1), np.int64), np.cumsum(pres, axis=1)], axis=1)
    starts = np.arange(1, s - t, stride)  # t needs t - 1 seen and t + T inside the grid
    parts = []
    for lo in range(0, len(starts), chunk):
        ts = starts[lo : lo + chunk]
        fut_ok = (csum[:, ts + t + 1] - csum[:, ts + 1]) == t  # (P, C)
        ok = fut_ok & pres[:, ts] & pres[:, ts - 1]
        if not ok.any():
            continue
        obs = observe_many(positions, present, jnp.asarray(ts))  # leaves (C, P, ...)
        obs = jax.tree.map(np.asarray, obs)
        ci, pi = np.nonzero(ok.T)  # (chunk index, human)
        fut_idx = ts[ci][:, None] + 1 + np.arange(t)[None]
        parts.append(Examples(obs.history[ci, pi], obs.history_mask[ci, pi], obs.neighbours[ci, pi],
                              obs.neighbour_mask[ci, pi], grid.positions[pi[:, None], fut_idx]))
    return Examples.concatenate(parts, cfg)


def _observe_many(cfg: PredictorModelConfig):
    from mrrd_jax.world.learned import observe

    return jax.jit(jax.vmap(lambda pos, pres, t0: observe(pos, pres, t0, cfg), in_axes=(None, None, 0)))


def scene_examples(data_root: str | Path, scenes, split: str, cfg: PredictorModelConfig, *, stride: int = 1) -> Examples:
    """Examples of ``scenes`` (names of :data:`mrrd_jax.data.eth_ucy.SCENES`) in ``split``."""
    tracks = load_scenes(data_root, scenes, split)
    parts = [build_examples(g, cfg, stride=stride) for g in scene_grids(tracks, cfg.dt)]
    return Examples.concatenate(parts, cfg)


def protocol_splits(protocol: str, test_scene: str | None = None) -> dict:
    """{"train": [(scene, split)], "val": [...], "test": [...]} of a protocol."""
    if protocol == "planner":
        if test_scene is not None:
            raise DataError("--test-scene belongs to the standard protocol; the planner protocol trains on "
                            f"{', '.join(PLANNER_TRAIN_SCENES)} and never sees {', '.join(EVAL_SCENES)}")
        return {"train": [(s, "train") for s in PLANNER_TRAIN_SCENES], "val": [(s, "val") for s in PLANNER_TRAIN_SCENES],
                "test": [(s, "all") for s in EVAL_SCENES]}
    if protocol == "standard":
        if test_scene not in STANDARD_SCENES:
            raise DataError(f"the standard protocol needs --test-scene, one of {STANDARD_SCENES}; got {test_scene!r}")
        others = [s for s in STANDARD_SCENES if s != test_scene] + list(EXTRA_TRAIN_SCENES)
        return {"train": [(s, "train") for s in others], "val": [(s, "val") for s in others], "test": [(test_scene, "all")]}
    raise DataError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")


def protocol_stride(protocol: str) -> int:
    """Steps between example starts: 1 (every step) in both protocols. On the 0.1 s grid
    neighbouring starts are nearly the same example, but the planner's scenes hold only ~10k
    examples at a 0.4 s stride (~41k at every step), so every step is kept."""
    if protocol not in PROTOCOLS:
        raise DataError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    return 1


def examples_for(data_root, protocol: str, part: str, cfg: PredictorModelConfig, test_scene: str | None = None,
                 stride: int | None = None) -> Examples:
    """Examples of one part ("train", "val", "test") of a protocol."""
    stride = protocol_stride(protocol) if stride is None else stride
    chosen = protocol_splits(protocol, test_scene)[part]
    parts = [scene_examples(data_root, [scene], split, cfg, stride=stride) for scene, split in chosen]
    return Examples.concatenate(parts, cfg)
