"""``mrrd-jax plot DIR``: pictures of an evaluation folder written by ``mrrd-jax eval --out DIR``.

:func:`plot_eval_folder` reads the folder's files and writes PNGs (and optionally one GIF) into
``DIR/plots/`` (or ``out``):

* ``trial_NNNN.png`` -- each chosen trial at its end (:func:`mrrd_jax.viz.plot_trial` at
  :func:`mrrd_jax.viz.trial_end`): robots' executed trajectories, starts, goals, the humans then
  (with the last 2 s of their tracks), obstacles; the title says who arrived and any collision;
* ``trial_NNNN.gif`` -- one trial animated (:func:`mrrd_jax.viz.animate_trial`; slow, on request);
* ``planning_times.png`` -- every planned horizon's planning time against the budget K * dt
  (:func:`mrrd_jax.viz.planning_time_histogram`, the paper's Fig. 4);
* ``metrics.png`` -- the summary's rates (R-R, R-H, R-O, SR, arrived, ...) and the means of
  GR, T_P, T_T and Acc with every trial's value as a dot.

Everything is drawn from ``trials.npz`` (or, for an unfinished run, ``trials/NNNN.npz``),
``summary.json`` (world config, summary metrics) and ``trials.jsonl`` (per-trial metrics).
The folder does not hold the planned segments or the predicted humans of each horizon, so
:func:`mrrd_jax.viz.plot_segments` pictures cannot be made from it.

This module imports no JAX at import time (matplotlib and the viz module load on use).
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

DEFAULT_TRIALS = 4  # trials drawn when none are chosen: the first ones
TRIAL_KEYS = ("positions", "starts", "goals", "robot_mask", "human_positions", "human_present",
              "circles", "circle_mask", "boxes", "box_mask", "bounds")  # what a trajectory picture needs
RATES = (("rr", "R-R"), ("rh", "R-H"), ("ro", "R-O"), ("sr", "SR"), ("arrival", "arrived"), ("halted", "halted"),
         ("rh_full", "R-H full"), ("sr_full", "SR full"))  # fractions of trials
QUANTITIES = (("gr", "GR (m)"), ("tp", "T_P (s)"), ("tt", "T_T (s)"), ("acc", "Acc (m/s$^2$)"))  # means over trials


class EvalFolderError(ValueError):
    """The folder is not a readable ``mrrd-jax eval`` output folder, or a choice does not fit it."""


class EvalFolder:
    """The readable contents of an eval output folder (arrays loaded on first use)."""

    def __init__(self, folder: str | Path):
        self.path = Path(folder)
        if not self.path.is_dir():
            raise EvalFolderError(f"{self.path}: no such folder")
        self.notes: list[str] = []
        self.summary = self._json("summary.json")
        self.options = self._json("options.json")
        self.records = self._records()
        stacked = self.path / "trials.npz"
        self._files = None
        if stacked.is_file():
            self._arrays = _load_npz(stacked)
            self.count = int(self._arrays["positions"].shape[0])
        else:
            files = sorted((self.path / "trials").glob("[0-9][0-9][0-9][0-9].npz"))
            if not files:
                raise EvalFolderError(
                    f"{self.path}: not an eval output folder (no trials.npz and no trials/NNNN.npz); "
                    "write one with `mrrd-jax eval --out DIR`")
            # an unfinished run: the trials written so far, numbered 0, 1, ... without gaps
            numbers = [int(f.stem) for f in files]
            self.count = next((k for k, n in enumerate(numbers) if n != k), len(numbers))
            self._files = files[: self.count]
            self._arrays = None
            self.notes.append(f"no trials.npz (unfinished run?): using the {self.count} trials in {self.path / 'trials'}")
        if self.summary is None:
            self.notes.append("no summary.json: radii and the planning budget are the defaults "
                              "(WorldConfig, with options.json's execute); metrics from trials.jsonl")
        self.world = self._world()

    # -- reading --------------------------------------------------------------------------------

    def _json(self, name: str):
        path = self.path / name
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise EvalFolderError(f"{path}: not readable JSON ({exc})") from exc

    def _records(self) -> list[dict]:
        """The complete trial records (a killed run's torn last line is left out, as a resume does)."""
        from mrrd_jax.evaluation import EvalError, read_trial_log

        try:
            log = read_trial_log(self.path / "trials.jsonl")
        except EvalError as exc:
            raise EvalFolderError(str(exc)) from exc
        return [log.records[k] for k in sorted(log.records)]

    def _world(self):
        from mrrd_jax.config import ConfigError, WorldConfig, _from_dict

        recorded = ((self.summary or {}).get("config") or {}).get("world")
        if recorded is not None:
            try:
                return _from_dict(WorldConfig, recorded, f"{self.path / 'summary.json'}: config.world")
            except ConfigError as exc:
                raise EvalFolderError(str(exc)) from exc
        execute = (self.options or {}).get("execute")
        return WorldConfig() if execute is None else WorldConfig(execute=int(execute))

    def trial(self, i: int) -> dict:
        """Trial ``i``'s arrays (positions (N, T, 2) m, humans (M, T, 2), map arrays, ...)."""
        if not 0 <= i < self.count:
            raise EvalFolderError(f"trial {i}: the folder holds trials 0 to {self.count - 1}")
        if self._arrays is not None:
            return {k: self._arrays[k][i] for k in self._arrays}
        return _load_npz(self._files[i])

    def planning_times(self) -> np.ndarray:
        """Every horizon's planning time (s) of every trial, NaN where no plan ran."""
        if self._arrays is not None:
            return np.ravel(self._arrays["planning_times"])
        return np.concatenate([np.ravel(self.trial(i)["planning_times"]) for i in range(self.count)])

    @property
    def label(self) -> str:
        info = self.summary or self.options or {}
        return str(info.get("planner", "eval"))

    def describe(self) -> str:
        info = self.summary or self.options or {}
        parts = [str(info.get(k)) for k in ("planner", "map", "crowd") if info.get(k) is not None]
        if info.get("robots") is not None:
            parts.append(f"{info['robots']} robots")
        return ", ".join(parts) or self.path.name


def _load_npz(path: Path) -> dict:
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise EvalFolderError(f"{path}: not a readable .npz file ({exc})") from exc
    missing = [k for k in TRIAL_KEYS + ("planning_times",) if k not in arrays]
    if missing:
        raise EvalFolderError(f"{path}: lacks {missing}; not written by `mrrd-jax eval`")
    return arrays


def parse_trials(text: str | None, count: int) -> list[int]:
    """``"0,3"`` -> [0, 3]; ``"all"`` -> every trial; None -> the first DEFAULT_TRIALS."""
    if text is None:
        return list(range(min(DEFAULT_TRIALS, count)))
    if text.strip().lower() == "all":
        return list(range(count))
    try:
        chosen = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise EvalFolderError(f"--trials {text!r}: expected trial numbers separated by commas (e.g. 0,3) or 'all'") from None
    if not chosen:
        raise EvalFolderError(f"--trials {text!r}: no trial given")
    bad = [i for i in chosen if not 0 <= i < count]
    if bad:
        raise EvalFolderError(f"--trials: {bad} not in the folder, which holds trials 0 to {count - 1}")
    return list(dict.fromkeys(chosen))


# ----------------------------------------------------------------------------------------------
# Pictures
# ----------------------------------------------------------------------------------------------


def _trial_map(arrays: dict):
    from mrrd_jax.world.maps import Map

    return Map(circles=arrays["circles"], circle_mask=arrays["circle_mask"], boxes=arrays["boxes"],
               box_mask=arrays["box_mask"], bounds=arrays["bounds"])


def _trial_args(arrays: dict):
    return (arrays["positions"], arrays["goals"], arrays["robot_mask"], arrays["human_positions"],
            arrays["human_present"], _trial_map(arrays))


def _outcome(rec: dict | None) -> str:
    if rec is None:
        return ""
    hits = [name for key, name in (("rr", "R-R"), ("rh", "R-H"), ("ro", "R-O")) if rec.get(key)]
    return f"collision {'/'.join(hits)}" if hits else "no collision"


def plot_trial_png(folder: EvalFolder, i: int, path: Path, dpi: int = 110) -> Path:
    """Trial ``i`` at its end (:func:`mrrd_jax.viz.trial_end`: the last arrival, else the time cap)."""
    from mrrd_jax.viz import plot_trial, trial_end

    arrays = folder.trial(i)
    step, end = trial_end(arrays["arrival_step"], arrays["robot_mask"], arrays["positions"].shape[1], folder.world.dt)
    rec = next((r for r in folder.records if r.get("trial") == i), None)
    outcome = _outcome(rec)
    title = f"trial {i}: {folder.describe()}\n{end}" + (f"; {outcome}" if outcome else "")
    fig = plot_trial(None, *_trial_args(arrays), step=step, starts=arrays["starts"], world=folder.world, title=title)
    fig.axes[0].title.set_fontsize(9)
    fig.savefig(path, dpi=dpi)
    return path


def animate_trial_gif(folder: EvalFolder, i: int, path: Path) -> Path:
    from mrrd_jax.viz import animate_trial

    arrays = folder.trial(i)
    return animate_trial(path, *_trial_args(arrays), starts=arrays["starts"], world=folder.world)


def planning_times_png(folder: EvalFolder, path: Path) -> Path:
    from mrrd_jax.viz import planning_time_histogram

    budget = folder.world.execute * folder.world.dt
    return planning_time_histogram({folder.label: folder.planning_times()}, path, budget=budget)


def _value(d: dict, key: str) -> float:
    v = d.get(key)
    if v is None or isinstance(v, (dict, list, str)):
        return math.nan
    return float(v)


def metrics_png(folder: EvalFolder, path: Path, dpi: int = 100) -> Path:
    """Rates (fractions of trials) and the mean of GR, T_P, T_T, Acc with every trial's value as a dot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    recs = folder.records
    if folder.summary is not None:
        summary = folder.summary
        source = "summary.json"
    elif recs:  # an unfinished run: means over the finished trials' records
        summary = {k: float(np.mean([_value(r, k) for r in recs])) for k, _ in RATES + QUANTITIES if k in recs[0]}
        source = f"trials.jsonl ({len(recs)} trials)"
    else:
        raise EvalFolderError(f"{folder.path}: neither summary.json nor trials.jsonl: no metrics to draw")
    fig = Figure(figsize=(12.0, 3.4))
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(1, 1 + len(QUANTITIES), width_ratios=[3.0] + [1.0] * len(QUANTITIES))
    ax = fig.add_subplot(grid[0, 0])
    names = [name for _, name in RATES]
    values = [_value(summary, key) for key, _ in RATES]
    bars = ax.bar(names, [0.0 if math.isnan(v) else v for v in values], color="tab:blue")
    for bar, v in zip(bars, values):
        ax.annotate("n/a" if math.isnan(v) else f"{v:.2f}", (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                    ha="center", va="bottom", fontsize=8, xytext=(0, 2), textcoords="offset points")
    ax.set_ylim(0.0, 1.12)
    ax.set_ylabel("fraction of trials")
    ax.tick_params(axis="x", labelsize=8, rotation=30)
    count = summary.get("trials", summary.get("count", len(recs)))
    ax.set_title(f"{folder.describe()}: {count} trials (from {source})", fontsize=9)
    for k, (key, name) in enumerate(QUANTITIES):
        ax = fig.add_subplot(grid[0, k + 1])
        mean = _value(summary, key)
        ax.bar([0], [0.0 if math.isnan(mean) else mean], width=0.6, color="tab:orange", alpha=0.7)
        per_trial = np.array([_value(r, key) for r in recs], float)
        per_trial = per_trial[np.isfinite(per_trial)]
        if per_trial.size:
            jitter = np.linspace(-0.15, 0.15, per_trial.size) if per_trial.size > 1 else np.zeros(1)
            ax.plot(jitter, per_trial, "k.", markersize=3, alpha=0.6)
        ax.set_xticks([])
        ax.set_xlim(-0.6, 0.6)
        ax.set_title(f"{name}\nmean {'n/a' if math.isnan(mean) else f'{mean:.3g}'}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi, format="png")
    return path


def plot_eval_folder(folder: str | Path, out: str | Path | None = None, *, trials: str | Sequence[int] | None = None,
                     gif: int | None = None, log: Callable[[str], None] | None = None) -> dict:
    """Write the pictures of eval folder ``folder`` into ``out`` (default ``folder/plots``).

    trials: which trials get a trajectory picture ("0,3", "all", a list of ints; None: the first
    DEFAULT_TRIALS); gif: a trial number to animate (-1: the first chosen trial; None: no GIF).
    log: called with one line per picture as it is drawn (e.g. ``print`` to stderr).
    Returns {"written": [paths], "notes": [what could not be drawn or was read from elsewhere]}.
    """
    say = log or (lambda _msg: None)
    data = EvalFolder(folder)
    chosen = (parse_trials(trials, data.count) if trials is None or isinstance(trials, str)
              else parse_trials(",".join(str(int(t)) for t in trials), data.count))
    if gif is not None and gif != -1 and not 0 <= gif < data.count:
        raise EvalFolderError(f"--gif {gif}: the folder holds trials 0 to {data.count - 1}")
    out = Path(folder) / "plots" if out is None else Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EvalFolderError(f"--out {out}: cannot create the folder ({exc})") from exc
    written = []
    for i in chosen:
        say(f"trial {i} -> {out / f'trial_{i:04d}.png'}")
        written.append(plot_trial_png(data, i, out / f"trial_{i:04d}.png"))
    say(f"planning times -> {out / 'planning_times.png'}")
    written.append(planning_times_png(data, out / "planning_times.png"))
    notes = list(data.notes)
    if data.summary is None and not data.records:
        notes.append("no summary.json and no trials.jsonl: metrics.png not drawn")
    else:
        say(f"metrics -> {out / 'metrics.png'}")
        written.append(metrics_png(data, out / "metrics.png"))
    if gif is not None:
        g = chosen[0] if gif == -1 else gif
        say(f"animating trial {g} (slow) -> {out / f'trial_{g:04d}.gif'}")
        written.append(animate_trial_gif(data, g, out / f"trial_{g:04d}.gif"))
    return {"written": [str(p) for p in written], "notes": notes}


__all__ = ["EvalFolder", "EvalFolderError", "plot_eval_folder", "parse_trials"]
