"""Readers for the ETH / UCY pedestrian files, with physically correct time bases.

Two file formats are read (see ``../shared/data/eth_ucy/README.md``):

* the 4-column world-coordinate files ``frame ped x y`` (tab or whitespace separated);
* the original ETH ``obsmat.txt`` (8 columns ``frame ped x z y vx vz vy``).

Every reader returns a list of `Track` (one per contiguous run of a pedestrian) with times in
seconds and positions in metres. Tracks are split where a pedestrian's frames jump by more than
the expected step; nothing is interpolated across such gaps.

The scene registry `SCENES` fixes the time base of every scene. In particular ``eth`` is read
from the raw ``obsmat.txt`` (frame step 6 = 0.4 s): the popular ``biwi_eth.txt`` runs on a
stretched time base (one of its steps is 0.667 s of real time) and is not used here.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np


class DataError(ValueError):
    """A pedestrian data file, folder or argument is missing or invalid."""


@dataclasses.dataclass(frozen=True)
class Track:
    """One pedestrian's contiguous trajectory."""

    scene: str  # scene (or sub-sequence) name, e.g. "eth" or "univ/students001"
    ped_id: int  # pedestrian id, unique within `scene` (pieces of a split track share it)
    t: np.ndarray  # (L,) float64 s, strictly increasing
    xy: np.ndarray  # (L, 2) float64 m, positions in the scene's world frame

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """s, time from the first to the last point."""
        return float(self.t[-1] - self.t[0]) if len(self) else 0.0


# ----------------------------------------------------------------------------------------------
# Parsing
# ----------------------------------------------------------------------------------------------


def _read_table(path: str | Path, ncols: int) -> tuple[np.ndarray, np.ndarray]:
    """Read a whitespace-separated numeric table.

    Returns (rows (N, ncols) float64, line_numbers (N,) int: 1-based line of each row).
    Blank lines are skipped. Raises DataError naming the file and line on any bad row.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    rows: list[list[float]] = []
    lines: list[int] = []
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != ncols:
                raise DataError(
                    f"{path}:{lineno}: expected {ncols} numeric columns, got {len(fields)} ({line.strip()!r})"
                )
            try:
                values = [float(v) for v in fields]
            except ValueError:
                raise DataError(f"{path}:{lineno}: non-numeric value in row ({line.strip()!r})") from None
            if not all(math.isfinite(v) for v in values):
                raise DataError(f"{path}:{lineno}: NaN or infinite value in row ({line.strip()!r})")
            rows.append(values)
            lines.append(lineno)
    if not rows:
        raise DataError(f"{path}: file is empty (no data rows)")
    return np.asarray(rows, dtype=np.float64), np.asarray(lines, dtype=np.int64)


def _integer_column(values: np.ndarray, lines: np.ndarray, path: Path, name: str) -> np.ndarray:
    """Check that a column holds integers (written as floats) and return it as int64."""
    rounded = np.round(values)
    bad = np.nonzero(np.abs(values - rounded) > 1e-6)[0]
    if bad.size:
        i = bad[0]
        raise DataError(f"{path}:{lines[i]}: {name} must be an integer, got {values[i]!r}")
    return rounded.astype(np.int64)


def _infer_frame_step(frames: np.ndarray, peds: np.ndarray, path: Path) -> int:
    """Most common positive frame difference between consecutive rows of the same pedestrian."""
    order = np.lexsort((frames, peds))
    f, p = frames[order], peds[order]
    same = p[1:] == p[:-1]
    diffs = (f[1:] - f[:-1])[same]
    diffs = diffs[diffs > 0]
    if diffs.size == 0:
        raise DataError(f"{path}: cannot infer the frame step (no pedestrian has two frames)")
    values, counts = np.unique(diffs, return_counts=True)
    return int(values[np.argmax(counts)])


def _tracks_from_rows(
    frames: np.ndarray,
    peds: np.ndarray,
    xy: np.ndarray,
    lines: np.ndarray,
    path: Path,
    frame_dt: float,
    expected_frame_step: int | None,
    scene: str,
) -> list[Track]:
    """Group rows by pedestrian, check frame steps, split at gaps, convert frames to seconds."""
    try:
        frame_dt = float(frame_dt)
    except (TypeError, ValueError):
        raise DataError(f"{path}: frame_dt must be a number of seconds, got {frame_dt!r}") from None
    if not (math.isfinite(frame_dt) and frame_dt > 0):
        raise DataError(f"{path}: frame_dt must be a positive number of seconds, got {frame_dt!r}")
    step = _infer_frame_step(frames, peds, path) if expected_frame_step is None else int(expected_frame_step)
    if step <= 0:
        raise DataError(f"{path}: expected_frame_step must be positive, got {expected_frame_step!r}")
    scene = scene or path.stem
    tracks: list[Track] = []
    order = np.lexsort((frames, peds))  # by pedestrian, then frame (stable for equal keys)
    frames, peds, xy, lines = frames[order], peds[order], xy[order], lines[order]
    boundaries = np.nonzero(np.diff(peds))[0] + 1
    for idx in np.split(np.arange(frames.shape[0]), boundaries):
        f = frames[idx]
        diffs = np.diff(f)
        bad = np.nonzero((diffs < step) | (diffs % step != 0))[0]
        if bad.size:
            i = idx[bad[0] + 1]
            raise DataError(
                f"{path}:{lines[i]}: pedestrian {int(peds[i])} frame {int(frames[i])} follows frame "
                f"{int(f[bad[0]])}; expected a frame step of {step} (or a multiple of it for a gap)"
            )
        pieces = np.split(np.arange(f.shape[0]), np.nonzero(diffs > step)[0] + 1)
        for piece in pieces:
            rows = idx[piece]
            t = frames[rows].astype(np.float64) / step * frame_dt
            tracks.append(Track(scene=scene, ped_id=int(peds[rows[0]]), t=t, xy=xy[rows].copy()))
    tracks.sort(key=lambda tr: (tr.t[0], tr.ped_id))
    return tracks


def read_four_column(
    path: str | Path,
    frame_dt: float,
    expected_frame_step: int | None = 10,
    scene: str = "",
) -> list[Track]:
    """Read a ``frame ped x y`` file (metres) into tracks.

    Args:
      path: the file.
      frame_dt: s, real time covered by one expected frame step.
      expected_frame_step: frame difference between consecutive points of a pedestrian; None
        infers it as the most common difference in the file.
      scene: name stored in every track (default: the file stem).

    Returns tracks sorted by start time; t = frame / expected_frame_step * frame_dt (s).
    A pedestrian whose frames jump by a multiple of the step is split into several tracks.
    Raises DataError (naming file and line) for a missing/empty file, a row without 4 numeric
    columns, NaN/inf, non-integer frame/ped, duplicate frames or a step that is not a multiple
    of the expected one.
    """
    path = Path(path)
    table, lines = _read_table(path, 4)
    frames = _integer_column(table[:, 0], lines, path, "frame")
    peds = _integer_column(table[:, 1], lines, path, "ped_id")
    return _tracks_from_rows(frames, peds, table[:, 2:4], lines, path, frame_dt, expected_frame_step, scene)


def read_obsmat(
    path: str | Path,
    frame_dt: float = 0.4,
    expected_frame_step: int | None = 6,
    scene: str = "",
) -> list[Track]:
    """Read an ETH ``obsmat.txt`` (``frame ped pos_x pos_z pos_y v_x v_z v_y``) into tracks.

    x = column 3 and y = column 5 (1-based); the velocity columns are ignored. Defaults match
    ``seq_eth`` (frame step 6 = 0.4 s); ``seq_hotel`` uses step 10. Same validation as
    `read_four_column`.
    """
    path = Path(path)
    table, lines = _read_table(path, 8)
    frames = _integer_column(table[:, 0], lines, path, "frame")
    peds = _integer_column(table[:, 1], lines, path, "ped_id")
    xy = table[:, [2, 4]]
    return _tracks_from_rows(frames, peds, xy, lines, path, frame_dt, expected_frame_step, scene)


# ----------------------------------------------------------------------------------------------
# Scene registry
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SourceFile:
    """One file of a scene and how to read it."""

    relpath: str  # path relative to the data root (the eth_ucy folder)
    kind: str  # "four_column" or "obsmat"
    frame_dt: float  # s per expected frame step
    frame_step: int  # expected frame difference between consecutive points
    scene: str  # name stored in the tracks


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """A scene: one or more source files; ped ids are made unique across files."""

    name: str
    files: tuple  # tuple[SourceFile, ...]


def _ucy(name: str, *relpaths: str) -> SceneSpec:
    if len(relpaths) == 1:
        files = (SourceFile(relpaths[0], "four_column", 0.4, 10, name),)
    else:
        files = tuple(
            SourceFile(rp, "four_column", 0.4, 10, f"{name}/{Path(rp).stem}") for rp in relpaths
        )
    return SceneSpec(name, files)


SCENES: dict[str, SceneSpec] = {
    # ETH main building: raw obsmat, frame step 6 = 0.4 s (biwi_eth.txt is time-stretched).
    "eth": SceneSpec("eth", (SourceFile("raw/eth/seq_eth/obsmat.txt", "obsmat", 0.4, 6, "eth"),)),
    # ETH hotel: the 4-column file has the correct time base (step 10 = 0.4 s).
    "hotel": SceneSpec("hotel", (SourceFile("hotel/biwi_hotel.txt", "four_column", 0.4, 10, "hotel"),)),
    "zara1": _ucy("zara1", "zara1/crowds_zara01.txt"),
    "zara2": _ucy("zara2", "zara2/crowds_zara02.txt"),
    "univ": _ucy("univ", "univ/students001.txt", "univ/students003.txt"),
    "zara3": _ucy("zara3", "extra/crowds_zara03.txt"),
    "uni_examples": _ucy("uni_examples", "extra/uni_examples.txt"),
}

TRAIN_SCENES = ("eth", "hotel")
EXTRA_TRAIN_SCENES = ("zara3", "uni_examples")
EVAL_SCENES = ("zara1", "zara2", "univ")

SPLITS = ("all", "train", "val")
TRAIN_FRACTION = 0.8  # first 80 % of each sequence's time span is "train", the rest "val"


def _read_source(root: Path, src: SourceFile) -> list[Track]:
    path = root / src.relpath
    if not path.is_file():
        raise DataError(f"{path}: file of scene {src.scene!r} not found under data root {root}")
    if src.kind == "obsmat":
        return read_obsmat(path, src.frame_dt, src.frame_step, src.scene)
    return read_four_column(path, src.frame_dt, src.frame_step, src.scene)


def _cut_track(track: Track, lo: float, hi: float) -> Track | None:
    """Points with lo <= t < hi (hi = inf keeps the end); None if nothing remains."""
    keep = (track.t >= lo) & (track.t < hi)
    if not np.any(keep):
        return None
    return dataclasses.replace(track, t=track.t[keep], xy=track.xy[keep])


def split_by_time(tracks: list[Track], split: str, train_fraction: float = TRAIN_FRACTION) -> list[Track]:
    """Time split of one sequence: "train" = t < t0 + f (t1 - t0), "val" = the rest.

    t0, t1 are the first and last time over all tracks. Tracks crossing the boundary are cut at
    it, so train and val hold disjoint time ranges.
    """
    if split not in SPLITS:
        raise DataError(f"split must be one of {SPLITS}, got {split!r}")
    if split == "all" or not tracks:
        return list(tracks)
    t0 = min(float(tr.t[0]) for tr in tracks)
    t1 = max(float(tr.t[-1]) for tr in tracks)
    boundary = t0 + train_fraction * (t1 - t0)
    lo, hi = (-np.inf, boundary) if split == "train" else (boundary, np.inf)
    cut = (_cut_track(tr, lo, hi) for tr in tracks)
    return [tr for tr in cut if tr is not None]


def load_scene(data_root: str | Path, name: str, split: str = "all") -> list[Track]:
    """Load one registered scene with its physical time base.

    Args:
      data_root: the ``eth_ucy`` folder.
      name: a key of `SCENES`.
      split: "all", "train" (first 80 % of each sequence's time span) or "val" (last 20 %).

    Returns tracks (t in s, xy in m). For multi-file scenes (univ) each file keeps its own
    scene name ("univ/students001", ...), is split in time on its own, and ped ids of later
    files are offset so that they are unique across the scene.
    """
    if name not in SCENES:
        raise DataError(f"unknown scene {name!r}; valid scenes: {sorted(SCENES)}")
    if split not in SPLITS:
        raise DataError(f"split must be one of {SPLITS}, got {split!r}")
    root = Path(data_root)
    if not root.is_dir():
        raise DataError(f"{root}: data root folder not found")
    out: list[Track] = []
    offset = 0
    for src in SCENES[name].files:
        tracks = _read_source(root, src)
        next_offset = offset + max(tr.ped_id for tr in tracks) + 1
        if offset:
            tracks = [dataclasses.replace(tr, ped_id=tr.ped_id + offset) for tr in tracks]
        out.extend(split_by_time(tracks, split))
        offset = next_offset
    return out


def load_scenes(data_root: str | Path, names, split: str = "all") -> list[Track]:
    """Concatenate `load_scene` over several scene names."""
    out: list[Track] = []
    for name in names:
        out.extend(load_scene(data_root, name, split))
    return out


def default_data_root() -> Path:
    """``<repo>/../shared/data/eth_ucy`` where repo is the folder holding the mrrd_jax package."""
    repo = Path(__file__).resolve().parents[2]
    return repo.parent / "shared" / "data" / "eth_ucy"


def find_data_root(explicit: str | Path | None = None) -> Path | None:
    """Locate the ``eth_ucy`` folder.

    Order: `explicit` (must exist, else DataError) > env var ``MRRD_DATA`` (must exist, else
    DataError) > ``<repo>/../shared/data/eth_ucy`` if it exists > None.
    """
    if explicit is not None:
        path = Path(explicit)
        if not path.is_dir():
            raise DataError(f"{path}: data folder not found (explicit data path)")
        return path
    env = os.environ.get("MRRD_DATA")
    if env:
        path = Path(env)
        if not path.is_dir():
            raise DataError(f"{path}: data folder not found (from environment variable MRRD_DATA)")
        return path
    path = default_data_root()
    return path if path.is_dir() else None
