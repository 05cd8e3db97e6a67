"""Pictures of MRRD trials and plans (matplotlib, Agg canvas, never ``plt.show``).

Figures are built as ``matplotlib.figure.Figure`` objects on an Agg canvas without pyplot, so
nothing here changes the global backend or opens a window; Jupyter still displays a returned
Figure. Conventions follow the paper's Fig. 3: robots are coloured circles of their true
radius moving from starts (squares) to goals (stars, same colour), humans light grey circles
(radius 0.3 m), obstacles tan.

Shapes: positions (N, T, 2) m executed robot positions every dt (index 0 = start), goals (N, 2),
robot_mask (N,) bool, human_positions (M, T, 2), human_present (M, T) bool, world_map a `Map`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
from matplotlib import colormaps
from matplotlib.animation import PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from mrrd_jax.config import WorldConfig
from mrrd_jax.validation import InputError, as_array
from mrrd_jax.world.maps import Map

__all__ = ["animate_trial", "figure_axes", "planning_time_histogram", "plot_segments", "plot_trial", "trial_end"]

OBSTACLE_COLOR = "tan"
HUMAN_COLOR = "0.6"
HUMAN_TRAIL_STEPS = 20  # steps of faint trail drawn behind each human (2 s)


# ----------------------------------------------------------------------------------------------
# Shared pieces
# ----------------------------------------------------------------------------------------------


def figure_axes(ax=None, figsize=(6.0, 6.0)):
    """(Figure, Axes): a new Agg-backed figure, or the figure of the given Axes."""
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _robot_colors(n: int) -> list:
    cmap = colormaps["tab10" if n <= 10 else "tab20" if n <= 20 else "turbo"]
    if n > 20:
        return [cmap(i / max(n - 1, 1)) for i in range(n)]
    return [cmap(i) for i in range(n)]


def _draw_map(ax, world_map: Map, margin: float = 0.5) -> None:
    """Obstacles (tan circles and boxes), workspace bounds, limits and equal aspect."""
    circles = np.asarray(world_map.circles)[np.asarray(world_map.circle_mask, bool)]
    boxes = np.asarray(world_map.boxes)[np.asarray(world_map.box_mask, bool)]
    for x, y, r in circles:
        ax.add_patch(Circle((x, y), r, facecolor=OBSTACLE_COLOR, edgecolor="none", zorder=1))
    for cx, cy, hw, hh in boxes:
        ax.add_patch(Rectangle((cx - hw, cy - hh), 2 * hw, 2 * hh, facecolor=OBSTACLE_COLOR, edgecolor="none", zorder=1))
    xmin, ymin, xmax, ymax = (float(v) for v in np.asarray(world_map.bounds))
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, edgecolor="0.3", linewidth=1.0, zorder=0))
    ax.set_xlim(xmin - margin, xmax + margin)
    ax.set_ylim(ymin - margin, ymax + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _check_trial(positions, goals, robot_mask, human_positions, human_present, starts):
    pos = as_array("positions", positions, (None, None, 2), np.float64)
    n, t_len = pos.shape[:2]
    if t_len < 1:
        raise InputError(f"positions: need at least one step, got shape {pos.shape}")
    gl = as_array("goals", goals, (n, 2), np.float64)
    mask = as_array("robot_mask", robot_mask, (n,), bool)
    hpos = as_array("human_positions", human_positions, (None, t_len, 2), np.float64)
    hpres = as_array("human_present", human_present, (hpos.shape[0], t_len), bool)
    st = pos[:, 0] if starts is None else as_array("starts", starts, (n, 2), np.float64)
    return pos, gl, mask, hpos, hpres, st


def _human_trail(hpos: np.ndarray, hpres: np.ndarray, step: int, length: int | None) -> np.ndarray:
    """(M, S, 2) trail up to ``step`` with NaN where absent (breaks the line)."""
    first = 0 if length is None else max(0, step - length)
    seg = hpos[:, first : step + 1].copy()
    seg[~hpres[:, first : step + 1]] = np.nan
    return seg


def _draw_starts_goals(ax, starts, goals, mask, colors) -> None:
    for i in np.flatnonzero(mask):
        ax.plot(*starts[i], marker="s", markersize=7, color=colors[i], markeredgecolor="k", markeredgewidth=0.5,
                linestyle="none", zorder=3)
        ax.plot(*goals[i], marker="*", markersize=12, color=colors[i], markeredgecolor="k", markeredgewidth=0.5,
                linestyle="none", zorder=3)


class _TrialArtists:
    """Artists of one trial frame, updated in place by :meth:`show` (robots, humans, trails, title)."""

    def __init__(self, ax, pos, goals, mask, hpos, hpres, starts, world_map, world, human_trail):
        self.pos, self.mask, self.hpos, self.hpres = pos, mask, hpos, hpres
        self.dt, self.human_trail, self.ax = world.dt, human_trail, ax
        colors = _robot_colors(pos.shape[0])
        _draw_map(ax, world_map)
        _draw_starts_goals(ax, starts, goals, mask, colors)
        self.robots = np.flatnonzero(mask)
        self.robot_trails = [ax.plot([], [], color=colors[i], linewidth=1.5, zorder=4)[0] for i in self.robots]
        self.robot_discs = []
        for i in self.robots:
            disc = Circle(tuple(pos[i, 0]), world.robot_radius, facecolor=colors[i], edgecolor="k", linewidth=0.6, zorder=6)
            ax.add_patch(disc)
            self.robot_discs.append(disc)
        self.human_trails = [ax.plot([], [], color=HUMAN_COLOR, alpha=0.35, linewidth=1.0, zorder=2)[0]
                             for _ in range(hpos.shape[0])]
        self.human_discs = []
        for j in range(hpos.shape[0]):
            disc = Circle(tuple(hpos[j, 0]), world.human_radius, facecolor=HUMAN_COLOR, edgecolor="0.4",
                          alpha=0.7, linewidth=0.5, zorder=5)
            ax.add_patch(disc)
            self.human_discs.append(disc)
        self.title = ax.set_title("")

    def show(self, step: int) -> None:
        for line, disc, i in zip(self.robot_trails, self.robot_discs, self.robots):
            line.set_data(self.pos[i, : step + 1, 0], self.pos[i, : step + 1, 1])
            disc.set_center(tuple(self.pos[i, step]))
        trail = _human_trail(self.hpos, self.hpres, step, self.human_trail)
        for j, (line, disc) in enumerate(zip(self.human_trails, self.human_discs)):
            line.set_data(trail[j, :, 0], trail[j, :, 1])
            disc.set_center(tuple(self.hpos[j, step]))
            disc.set_visible(bool(self.hpres[j, step]))
        self.title.set_text(f"t = {step * self.dt:.1f} s")


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def trial_end(arrival_step, robot_mask, steps: int, dt: float = WorldConfig.dt) -> tuple[int, str]:
    """(step, title) of the end of an executed trial, as the metrics define it (``tt``).

    arrival_step: (N,) int, first position index at the goal, -1 never (``Rollout.arrival_step``);
    robot_mask: (N,) bool; steps: T, positions per robot (index T - 1 = the time cap).
    When every real robot arrived the trial ends at the last arrival ("all 6 robots arrived:
    t = 12.3 s"); otherwise at the time cap ("time cap t = 17.6 s: 4 of 6 robots arrived").
    """
    mask = as_array("robot_mask", robot_mask, (None,), bool)
    arrival = as_array("arrival_step", arrival_step, mask.shape, np.int64)[mask]
    if arrival.size == 0:
        raise InputError("robot_mask: no real robot in the trial")
    if int(steps) < 1 or np.any(arrival >= int(steps)):
        raise InputError(f"steps: {steps} positions per robot cannot hold arrival steps {arrival.tolist()}")
    arrived = int(np.sum(arrival >= 0))
    if arrived == arrival.size:
        step = int(arrival.max(initial=0))
        return step, f"all {arrived} robots arrived: t = {step * dt:.1f} s"
    step = int(steps) - 1
    return step, f"time cap t = {step * dt:.1f} s: {arrived} of {arrival.size} robots arrived"


def plot_trial(ax, positions, goals, robot_mask, human_positions, human_present, world_map: Map, *,
               step: int | None = None, starts=None, world: WorldConfig = WorldConfig(),
               human_trail: int | None = HUMAN_TRAIL_STEPS, title: str | None = None) -> Figure:
    """Snapshot of an executed trial at ``step`` (default: the last) -> Figure.

    Robots: coloured circles of radius ``world.robot_radius`` with their executed trails;
    starts (default positions[:, 0]) squares, goals stars of the same colour; present humans
    grey circles of radius ``world.human_radius`` with faint trails of ``human_trail`` steps
    (None: the whole history); obstacles tan; workspace bounds outlined; title = ``title``
    (None: the time of ``step``; :func:`trial_end` gives the step and title of a trial's end).
    ``ax`` None creates a new figure; otherwise draws into it and returns its figure.
    """
    pos, gl, mask, hpos, hpres, st = _check_trial(positions, goals, robot_mask, human_positions, human_present, starts)
    last = pos.shape[1] - 1
    step = last if step is None else int(step)
    if not 0 <= step <= last:
        raise InputError(f"step: must be in [0, {last}], got {step}")
    fig, ax = figure_axes(ax)
    _TrialArtists(ax, pos, gl, mask, hpos, hpres, st, world_map, world, human_trail).show(step)
    if title is not None:
        ax.set_title(title)
    return fig


def animate_trial(path_gif, positions, goals, robot_mask, human_positions, human_present, world_map: Map, *,
                  starts=None, every: int = 2, fps: float = 10, world: WorldConfig = WorldConfig(),
                  dpi: int = 72, figsize=(6.0, 6.0), human_trail: int | None = HUMAN_TRAIL_STEPS) -> Path:
    """Animated GIF of an executed trial, one frame every ``every`` steps (last step always shown).

    The scene is drawn once; each frame only moves the circles and extends the trails
    (PillowWriter). Playback speed is fps * every * dt times real time (defaults: 2x).
    Returns the written path (parent folders are created).
    """
    path = Path(path_gif)
    if path.suffix.lower() != ".gif":
        raise InputError(f"path_gif: expected a .gif file name, got {str(path)!r}")
    if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
        raise InputError(f"every: must be an int >= 1, got {every!r}")
    if not fps > 0:
        raise InputError(f"fps: must be > 0, got {fps!r}")
    pos, gl, mask, hpos, hpres, st = _check_trial(positions, goals, robot_mask, human_positions, human_present, starts)
    last = pos.shape[1] - 1
    frames = list(range(0, last + 1, int(every)))
    if frames[-1] != last:
        frames.append(last)
    fig, ax = figure_axes(None, figsize)
    artists = _TrialArtists(ax, pos, gl, mask, hpos, hpres, st, world_map, world, human_trail)
    # fixed margins, no layout engine: with one, every savefig draws the figure twice
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.09, top=0.94)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps)
    with writer.saving(fig, str(path), dpi):
        for step in frames:
            artists.show(step)
            writer.grab_frame()
    return path


def plot_segments(positions, goals, paths, humans, human_mask, world_map: Map, *, robot_mask=None, ax=None,
                  title: str | None = None, world: WorldConfig = WorldConfig()) -> Figure:
    """One planned segment (``plan_segment`` output) -> Figure.

    Args:
      positions: (N, 2) m current robot positions; goals (N, 2) m.
      paths: (N, H, 2) m planned segments (waypoint 0 = position).
      humans: (M, H, 2) m predicted human paths; human_mask (M, H) bool.
      robot_mask: (N,) bool (default all True).
    Robots are circles of their radius with the plan as a dotted line, goals stars; humans
    grey circles at their first present step with their predicted paths faint.
    """
    pos = as_array("positions", positions, (None, 2), np.float64)
    n = pos.shape[0]
    gl = as_array("goals", goals, (n, 2), np.float64)
    pl = as_array("paths", paths, (n, None, 2), np.float64)
    h = pl.shape[1]
    hp = as_array("humans", humans, (None, h, 2), np.float64)
    hm = as_array("human_mask", human_mask, (hp.shape[0], h), bool)
    mask = np.ones(n, bool) if robot_mask is None else as_array("robot_mask", robot_mask, (n,), bool)
    fig, ax = figure_axes(ax)
    _draw_map(ax, world_map)
    colors = _robot_colors(n)
    for j in range(hp.shape[0]):
        if not hm[j].any():
            continue
        track = np.where(hm[j][:, None], hp[j], np.nan)
        ax.plot(track[:, 0], track[:, 1], color=HUMAN_COLOR, alpha=0.4, linewidth=1.0, zorder=2)
        first = int(np.argmax(hm[j]))
        ax.add_patch(Circle(tuple(hp[j, first]), world.human_radius, facecolor=HUMAN_COLOR, edgecolor="0.4",
                            alpha=0.7, linewidth=0.5, zorder=5))
    _draw_starts_goals(ax, pos, gl, mask, colors)
    for i in np.flatnonzero(mask):
        ax.plot(pl[i, :, 0], pl[i, :, 1], color=colors[i], marker=".", markersize=3, linewidth=1.0, zorder=4)
        ax.add_patch(Circle(tuple(pos[i]), world.robot_radius, facecolor=colors[i], edgecolor="k", linewidth=0.6,
                            zorder=6))
    ax.set_title(title or f"planned segment: {int(mask.sum())} robots, H = {h}")
    return fig


def planning_time_histogram(times_by_label: Mapping[str, object], path, budget: float = 1.6, *, bins: int = 30,
                            dpi: int = 100) -> Path:
    """Paper Fig. 4: one histogram of per-horizon planning times (s) per label -> PNG path.

    NaN entries (horizons that did not plan) are dropped; a dashed red line marks ``budget``
    and each panel's title gives the count and the fraction over budget. All panels share
    the x range [0, max(largest time, budget) * 1.05].
    """
    if not isinstance(times_by_label, Mapping) or not times_by_label:
        raise InputError("times_by_label: expected a non-empty dict {label: times}")
    if not budget > 0:
        raise InputError(f"budget: must be > 0 s, got {budget!r}")
    cleaned = {}
    for label, times in times_by_label.items():
        arr = as_array(f"times_by_label[{label!r}]", np.ravel(np.asarray(times, np.float64)), (None,), np.float64)
        arr = arr[~np.isnan(arr)]
        if np.any(~np.isfinite(arr)) or np.any(arr < 0):
            raise InputError(f"times_by_label[{label!r}]: times must be finite and >= 0 s")
        cleaned[str(label)] = arr
    top = max([budget] + [float(a.max()) for a in cleaned.values() if a.size]) * 1.05
    count = len(cleaned)
    cols = min(count, 4)
    rows = -(-count // cols)
    fig = Figure(figsize=(3.2 * cols, 2.6 * rows))
    FigureCanvasAgg(fig)
    edges = np.linspace(0.0, top, bins + 1)
    for k, (label, arr) in enumerate(cleaned.items()):
        ax = fig.add_subplot(rows, cols, k + 1)
        if arr.size:
            ax.hist(arr, bins=edges, color="tab:blue", edgecolor="white", linewidth=0.4)
            over = float(np.mean(arr > budget))
            ax.set_title(f"{label}  (n={arr.size}, {100 * over:.0f}% > budget)", fontsize=9)
        else:
            ax.set_title(f"{label}  (no planned horizon)", fontsize=9)
        ax.axvline(budget, color="tab:red", linestyle="--", linewidth=1.2)
        ax.set_xlim(0.0, top)
        ax.set_xlabel("planning time per horizon (s)")
        ax.set_ylabel("count")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, format="png")
    return out
