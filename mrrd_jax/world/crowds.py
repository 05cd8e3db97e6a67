"""Human crowds as fixed-capacity timelines, and the UCY replay catalogue.

A `Crowd` holds M human slots over T steps of dt = 0.1 s. Slots are padded with
``present = False`` so that every trial of a batch has the same shape and code that
consumes crowds can jit and vmap.

Placeholder convention for absent slots: positions are always finite. A real human who
has not entered yet holds its first known position in the window, one who has left holds
its last known position, and a padding slot (no human at all) sits at the origin. These
placeholders carry no meaning: every consumer must mask with ``present``. (Far-away
sentinels were avoided on purpose: they blow up normalisations and squared distances.)

The UCY replay (`ucy_catalogue`) cuts windows of the evaluation scenes' real
trajectories, resampled to 0.1 s, as in the paper's evaluation ("10-20 humans replayed
from UCY"). A recorded walker is present exactly while its annotation lasts: it appears where the
recording first saw it, usually at the edge of the recorded area (about 15 x 14 m, centred in
the 20 m maps, so 2-3 m inside them) and sometimes in the middle, and no robot could have seen
it coming. With ``entry="walk"`` (`walk_in_out`, ``--replay-entry walk``) every track is extended
at its entry and exit velocity, so walkers come in from beyond the map's bounds (or from behind
an obstacle) and leave the same way; the windows, and so the trials, are the same.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import flax
import jax
import jax.numpy as jnp
import numpy as np

from mrrd_jax.config import REPLAY_ENTRIES, ReplayEntryConfig, WorldConfig
from mrrd_jax.data.eth_ucy import EVAL_SCENES, DataError, find_data_root, load_scene
from mrrd_jax.data.resample import resample_tracks
from mrrd_jax.world.maps import Map, sdf

DT = WorldConfig.dt  # s, the crowd time grid (the planner's waypoint spacing)


class CrowdError(ValueError):
    """A crowd could not be built (bad arguments, missing or malformed data)."""


@flax.struct.dataclass
class Crowd:
    """Human positions on the 0.1 s grid; any leading batch axes go before M.

    Positions where ``present`` is False are finite placeholders (see the module doc).
    """

    positions: jax.Array  # (..., M, T, 2) float32, m, human centres
    present: jax.Array  # (..., M, T) bool, human in the scene at that step

    @property
    def capacity(self) -> int:
        """M, number of human slots."""
        return self.present.shape[-2]

    @property
    def steps(self) -> int:
        """T, number of time steps."""
        return self.present.shape[-1]


def empty_crowd(capacity: int, steps: int) -> Crowd:
    """A crowd of `capacity` absent slots over `steps` steps (all at the origin)."""
    return Crowd(
        positions=jnp.zeros((capacity, steps, 2), jnp.float32),
        present=jnp.zeros((capacity, steps), bool),
    )


# --------------------------------------------------------------------------------------
# Dense scene timelines (numpy, edge code)
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SceneTimeline:
    """All tracks of one recording on a common clock of dt = 0.1 s (numpy)."""

    scene: str  # recording name as in Track.scene (e.g. 'zara1' or 'univ/students003')
    ped_ids: np.ndarray  # (P,) int, pedestrian ids as in the data file
    positions: np.ndarray  # (P, K, 2) float64, m; hold-nearest where absent
    present: np.ndarray  # (P, K) bool
    first_step: int  # absolute step index (t / dt) of column 0
    recorded: np.ndarray | None = None  # (P, K) bool, the recording's own presence where `present` was
    #                                     extended by `walk_in_out` (None: `present` is the recording's)

    @property
    def recorded_present(self) -> np.ndarray:
        """(P, K) bool, the steps the recording itself tracked each pedestrian."""
        return self.present if self.recorded is None else self.recorded


def _track_steps(t: np.ndarray, dt: float, where: str) -> np.ndarray:
    """Absolute integer step indices of a resampled track (start rounded to the grid)."""
    if t.ndim != 1 or t.size == 0:
        raise CrowdError(f"{where}: track has no time stamps")
    if t.size > 1 and not np.allclose(np.diff(t), dt, atol=1e-3):
        raise CrowdError(f"{where}: track is not on a {dt} s grid after resampling")
    k0 = int(np.rint(t[0] / dt))
    return k0 + np.arange(t.size)


def _hold_nearest(positions: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Fill absent steps of each row with the nearest present position (forward then
    backward fill along time); rows never present become 0."""
    n_rows, n_steps = present.shape
    idx = np.where(present, np.arange(n_steps)[None, :], -1)
    forward = np.maximum.accumulate(idx, axis=1)  # last present step at or before k
    rev = np.where(present, np.arange(n_steps)[None, :], n_steps)
    backward = np.minimum.accumulate(rev[:, ::-1], axis=1)[:, ::-1]  # next present step
    src = np.where(forward >= 0, forward, backward)
    never = src >= n_steps
    src = np.clip(src, 0, n_steps - 1)
    rows = np.arange(n_rows)[:, None]
    out = positions[rows, src]
    out[never] = 0.0
    return out


def build_timelines(tracks: Sequence, dt: float = DT) -> list[SceneTimeline]:
    """Group resampled tracks by recording and lay them on a dense common clock.

    Each track's first time stamp is rounded to the dt grid (the UCY frames are
    multiples of 0.4 s, so this is exact for them). A recording's positions are recentred
    so that the bounding box of everything ever occupied is centred at the origin.
    """
    groups: dict[str, dict[int, list]] = {}
    for tr in tracks:
        groups.setdefault(str(tr.scene), {}).setdefault(int(tr.ped_id), []).append(tr)
    timelines = []
    for scene, by_id in groups.items():
        ids = sorted(by_id)
        # one row per pedestrian; the pieces of a track split at a gap share the row
        steps = {i: [_track_steps(np.asarray(tr.t, float), dt, f"{scene} ped {i}") for tr in by_id[i]] for i in ids}
        k_min = min(int(s[0]) for i in ids for s in steps[i])
        k_max = max(int(s[-1]) for i in ids for s in steps[i])
        n_steps = k_max - k_min + 1
        pos = np.zeros((len(ids), n_steps, 2))
        present = np.zeros((len(ids), n_steps), bool)
        for p, i in enumerate(ids):
            for tr, s in zip(by_id[i], steps[i]):
                xy = np.asarray(tr.xy, float)
                if xy.shape != (s.size, 2) or not np.all(np.isfinite(xy)):
                    raise CrowdError(f"{scene} ped {i}: xy must be finite with shape ({s.size}, 2), got {xy.shape}")
                pos[p, s - k_min] = xy
                present[p, s - k_min] = True
        occupied = pos[present]
        centre = 0.5 * (occupied.min(axis=0) + occupied.max(axis=0))
        pos = _hold_nearest(pos - centre, present)
        timelines.append(
            SceneTimeline(
                scene=scene,
                ped_ids=np.array(ids),
                positions=pos,
                present=present,
                first_step=k_min,
            )
        )
    return timelines


_jit_sdf = jax.jit(sdf)


def _clear_of_map(points: np.ndarray, m: Map | None, human_radius: float, outside: float) -> np.ndarray:
    """(...,) bool: points at least human_radius from every obstacle of m and no more than
    `outside` m beyond its bounds (all True when m is None). points (..., 2) m."""
    if m is None:
        return np.ones(points.shape[:-1], bool)
    flat = points.reshape(-1, 2)
    dist = np.asarray(_jit_sdf(m, jnp.asarray(flat, jnp.float32))).reshape(points.shape[:-1])
    xmin, ymin, xmax, ymax = (float(v) for v in np.asarray(m.bounds))
    x, y = points[..., 0], points[..., 1]
    near = (x >= xmin - outside) & (x <= xmax + outside) & (y >= ymin - outside) & (y <= ymax + outside)
    return near & (dist >= human_radius)


def _mean_velocity(positions: np.ndarray, start: np.ndarray, stop: np.ndarray, max_speed: float, dt: float) -> np.ndarray:
    """(P, 2) m/s: each row's mean velocity from step start (P,) to step stop (P,) >= start,
    clipped to max_speed; 0 where start == stop (a single recorded position)."""
    rows = np.arange(positions.shape[0])
    span = stop - start
    disp = positions[rows, stop] - positions[rows, start]
    vel = np.where(span[:, None] > 0, disp / (np.maximum(span, 1)[:, None] * dt), 0.0)
    speed = np.linalg.norm(vel, axis=1, keepdims=True)
    return vel * np.minimum(1.0, max_speed / np.maximum(speed, 1e-12))


def walk_in_out(
    tl: SceneTimeline,
    m: Map | None,
    *,
    human_radius: float = WorldConfig.human_radius,
    config: ReplayEntryConfig = ReplayEntryConfig(),
    dt: float = DT,
) -> SceneTimeline:
    """The timeline with each walker walking into and out of the recording instead of appearing
    and vanishing where its annotation starts and stops.

    Before a track's first recorded position p0 the walker is placed at p0 - v_in (k0 - k) dt,
    v_in its mean velocity over the first ``config.velocity_window`` of the track (clipped to
    ``config.max_speed``; a standing walker stands there), for at most ``config.lead`` seconds and
    only while that place is clear of m (``human_radius`` from every obstacle, at most
    ``config.outside`` m beyond its bounds): the walker comes in from outside the map, where a
    robot near the edge already sees it, or from behind an obstacle. After its last recorded
    position the same at the exit velocity. Nothing before the
    recording's first step or after its last is added (the clock, and so every window, is
    unchanged), and recorded steps are untouched. Needs one contiguous run per pedestrian
    (true of every ETH/UCY recording; CrowdError otherwise).

    Returns the timeline with ``present`` extended and ``recorded`` holding the original presence.
    """
    present = tl.recorded_present
    n_rows, n_steps = present.shape
    runs = (present[:, 1:] & ~present[:, :-1]).sum(axis=1) + present[:, 0]
    if np.any(runs > 1):
        bad = int(tl.ped_ids[np.argmax(runs > 1)])
        raise CrowdError(f"{tl.scene} ped {bad}: walk_in_out needs one contiguous recorded run per pedestrian")
    live = runs == 1
    first = np.argmax(present, axis=1)
    last = n_steps - 1 - np.argmax(present[:, ::-1], axis=1)
    window = max(1, int(round(config.velocity_window / dt)))
    lead = int(round(config.lead / dt))
    v_in = _mean_velocity(tl.positions, first, np.minimum(first + window, last), config.max_speed, dt)
    v_out = _mean_velocity(tl.positions, np.maximum(last - window, first), last, config.max_speed, dt)
    j = np.arange(1, lead + 1)  # steps before the first (after the last) recorded one
    rows = np.arange(n_rows)
    before = tl.positions[rows, first][:, None, :] - v_in[:, None, :] * (j[None, :, None] * dt)  # (P, L, 2)
    after = tl.positions[rows, last][:, None, :] + v_out[:, None, :] * (j[None, :, None] * dt)
    clear = _clear_of_map(np.stack([before, after]), m, human_radius, config.outside)  # (2, P, L)
    # a walker is extended up to the first place that is not clear (the map's edge, an obstacle)
    reach = np.cumprod(clear, axis=2).sum(axis=2)  # (2, P) steps
    reach[0] = np.minimum(reach[0], first)
    reach[1] = np.minimum(reach[1], n_steps - 1 - last)
    reach[:, ~live] = 0
    positions = tl.positions.copy()
    extended = present.copy()
    for p in np.flatnonzero(reach.sum(axis=0) > 0):
        nb, na = int(reach[0, p]), int(reach[1, p])
        steps_before = first[p] - np.arange(1, nb + 1)
        steps_after = last[p] + np.arange(1, na + 1)
        positions[p, steps_before] = before[p, :nb]
        positions[p, steps_after] = after[p, :na]
        extended[p, steps_before] = True
        extended[p, steps_after] = True
    positions = _hold_nearest(positions, extended)
    return dataclasses.replace(tl, positions=positions, present=extended, recorded=present.copy())


def _unsafe_steps(tl: SceneTimeline, m: Map | None, human_radius: float) -> np.ndarray:
    """(P, K) bool: recorded steps where a human is within human_radius of an obstacle of
    map m or of its bounds (all False when m is None). The steps `walk_in_out` added are clear of
    the obstacles by construction and may lie beyond the bounds on purpose, so they are not judged."""
    present = tl.recorded_present
    if m is None:
        return np.zeros_like(present)
    dist = np.full(present.shape, np.inf)
    dist[present] = np.asarray(_jit_sdf(m, jnp.asarray(tl.positions[present], jnp.float32)))
    xmin, ymin, xmax, ymax = (float(v) for v in np.asarray(m.bounds))
    x, y = tl.positions[..., 0], tl.positions[..., 1]
    outside = (x < xmin + human_radius) | (x > xmax - human_radius) | (y < ymin + human_radius) | (y > ymax - human_radius)
    return present & ((dist < human_radius) | outside)


@dataclasses.dataclass(frozen=True)
class WindowInfo:
    """One candidate replay window (numpy, edge code)."""

    scene: str  # recording name
    start_step: int  # absolute step index (t / dt) of the window's first step
    humans: np.ndarray  # (n,) int, rows of the timeline kept, in slot order
    n_initial: int  # humans present at the window's first step (after the obstacle filter)
    truncated: int  # humans dropped because they did not fit in `capacity`


def _scan_windows(
    tl: SceneTimeline,
    unsafe: np.ndarray,
    steps: int,
    stride: int,
    capacity: int | None,
    min_humans: int,
    max_humans: int,
) -> list[WindowInfo]:
    n_steps = tl.present.shape[1]
    windows = []
    for k in range(0, n_steps - steps + 1, stride):
        seg_present = tl.present[:, k : k + steps]
        in_window = seg_present.any(axis=1)
        kept = in_window & ~unsafe[:, k : k + steps].any(axis=1)
        # counted on the recording's own presence, so a walk-in replay picks the windows a recorded one does
        n_initial = int((kept & tl.recorded_present[:, k]).sum())
        if not min_humans <= n_initial <= max_humans:
            continue
        rows = np.flatnonzero(kept)
        entry = np.argmax(seg_present[rows], axis=1)  # first present step in the window
        order = np.lexsort((tl.ped_ids[rows], entry))  # by entry step, then id
        rows = rows[order]
        windows.append(
            WindowInfo(
                scene=tl.scene,
                start_step=tl.first_step + k,
                humans=rows if capacity is None else rows[:capacity],
                n_initial=n_initial,
                truncated=0 if capacity is None else max(0, rows.size - capacity),
            )
        )
    return windows


def _window_crowd(tl: SceneTimeline, win: WindowInfo, steps: int, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    k = win.start_step - tl.first_step
    pos = np.zeros((capacity, steps, 2), np.float32)
    present = np.zeros((capacity, steps), bool)
    n = win.humans.size
    seg_pos = tl.positions[win.humans, k : k + steps]
    seg_present = tl.present[win.humans, k : k + steps]
    pos[:n] = _hold_nearest(seg_pos, seg_present)
    present[:n] = seg_present
    return pos, present


def _load_timelines(data_root, scenes: Sequence[str], dt: float) -> list[SceneTimeline]:
    try:
        root = find_data_root(data_root)
    except DataError as exc:
        raise CrowdError(f"UCY replay: {exc}") from exc
    if root is None:
        where = f"'{data_root}'" if data_root is not None else "the default locations (../shared/data/eth_ucy, $MRRD_DATA)"
        raise CrowdError(f"UCY replay: no ETH/UCY data folder found at {where}")
    timelines = []
    for name in scenes:
        try:
            tracks = resample_tracks(load_scene(root, name), dt=dt)
        except DataError as exc:
            raise CrowdError(f"UCY replay: cannot load scene '{name}' from {root}: {exc}") from exc
        if not tracks:
            raise CrowdError(f"UCY replay: scene '{name}' in {root} has no track of 2 or more points")
        timelines.extend(build_timelines(tracks, dt))
    return timelines


CAPACITY_BUCKET = 16  # human slots: a replay's capacity is rounded up to a multiple of this (few shapes to compile)


def capacity_bucket(count: int) -> int:
    """The smallest multiple of CAPACITY_BUCKET that holds ``count`` humans (at least one bucket)."""
    return max(1, -(-int(count) // CAPACITY_BUCKET)) * CAPACITY_BUCKET


def ucy_windows(
    data_root: str | Path | None,
    *,
    steps: int = 208,
    stride: int = 10,
    capacity: int | None = None,
    min_humans: int = 10,
    max_humans: int = 20,
    scenes: Sequence[str] = EVAL_SCENES,
    m: Map | None = None,
    human_radius: float = WorldConfig.human_radius,
    entry: str = "recorded",
    entry_config: ReplayEntryConfig = ReplayEntryConfig(),
) -> tuple[list[SceneTimeline], list[WindowInfo]]:
    """All candidate replay windows, in a deterministic order (scene, recording, start).

    See `ucy_catalogue` for the selection rules. Returns the timelines and the windows.
    """
    _check_window_args(steps, stride, capacity, min_humans, max_humans, entry)
    timelines = _load_timelines(data_root, scenes, DT)
    if entry == "walk":
        timelines = [walk_in_out(tl, m, human_radius=human_radius, config=entry_config) for tl in timelines]
    windows = []
    for tl in timelines:
        unsafe = _unsafe_steps(tl, m, human_radius)
        windows.extend(_scan_windows(tl, unsafe, steps, stride, capacity, min_humans, max_humans))
    return timelines, windows


def _check_window_args(steps, stride, capacity, min_humans, max_humans, entry="recorded") -> None:
    if entry not in REPLAY_ENTRIES:
        raise CrowdError(f"UCY replay: entry={entry!r}; choose one of {', '.join(REPLAY_ENTRIES)}")
    named = (("steps", steps), ("stride", stride)) + ((("capacity", capacity),) if capacity is not None else ())
    for name, value in named:
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise CrowdError(f"UCY replay: {name} must be a positive int, got {value!r}")
    if not 0 <= min_humans <= max_humans:
        raise CrowdError(f"UCY replay: need 0 <= min_humans <= max_humans, got {min_humans}, {max_humans}")
    if capacity is not None and max_humans > capacity:
        raise CrowdError(f"UCY replay: max_humans={max_humans} exceeds capacity={capacity}")


def ucy_catalogue(
    data_root: str | Path | None,
    n_windows: int,
    *,
    steps: int = 208,
    capacity: int | None = None,
    min_humans: int = 10,
    max_humans: int = 20,
    scenes: Sequence[str] = EVAL_SCENES,
    m: Map | None = None,
    human_radius: float = WorldConfig.human_radius,
    seed: int = 0,
    stride: int = 10,
    allow_repeats: bool = False,
    entry: str = "recorded",
    entry_config: ReplayEntryConfig = ReplayEntryConfig(),
) -> Crowd:
    """`n_windows` replay windows of real UCY crowds, reproducible under `seed`.

    Each scene's tracks are resampled to 0.1 s and laid on the recording's clock, and the
    recording is shifted so the bounding box of its occupied area is centred at the origin
    (the UCY scenes are about 15.2 x 13.8 m; the maps are 20 x 20 m). Candidate windows of
    `steps` steps start every `stride` steps. In each window, a human whose path comes
    within `human_radius` of an obstacle or of the bounds of map `m` at any present step is
    dropped (no filter when m is None); the window is a candidate when the number of the
    remaining humans present at its first step lies in [min_humans, max_humans]. Humans
    may enter and leave during the window. Slots are ordered by entry step, then by id, so
    everyone present at the first step comes first. Every human who walks through a window is
    kept: with ``capacity=None`` (default) the slot count is the largest number of walkers of the
    picked windows, rounded up to a multiple of CAPACITY_BUCKET (16); an explicit ``capacity``
    that some picked window does not fit raises CrowdError (nobody is dropped silently; the
    former fixed 24 slots dropped about 30 walkers per univ window).

    `entry` (REPLAY_ENTRIES): "recorded" (default) keeps each walker present exactly while the
    recording tracked it, so walkers appear and vanish where their annotation starts and stops,
    mostly at the recorded area's edge 2-3 m inside the map, sometimes next to a robot; "walk"
    extends every track at its entry and exit velocity (`walk_in_out`, `entry_config`) so they
    walk in from the map's edge or from behind an obstacle. The candidate windows are the same
    for both (the humans at a window's first step are counted on the recording's presence), so
    the two replays of a seed pick the same windows.

    `n_windows` windows are taken, in order, from a permutation of all candidates drawn
    with numpy's default_rng(seed). When there are fewer candidates, raise CrowdError
    unless allow_repeats, in which case the permutation is cycled.

    Args:
      data_root: folder of the ETH/UCY data, or None to search the defaults.
      n_windows: W, number of windows returned.
      steps: T, window length (default 11 horizons x 16 + 32 = 208).

    Returns:
      Crowd with positions (W, M, steps, 2) m and present (W, M, steps), M the capacity.

    Raises:
      CrowdError: missing or malformed data folder, bad arguments, too few candidates.
    """
    if not isinstance(n_windows, (int, np.integer)) or n_windows < 1:
        raise CrowdError(f"UCY replay: n_windows must be a positive int, got {n_windows!r}")
    _check_window_args(steps, stride, capacity, min_humans, max_humans, entry)
    timelines, windows = ucy_windows(
        data_root,
        steps=steps,
        stride=stride,
        capacity=None,  # every walker; the capacity is checked against the picked windows below
        min_humans=min_humans,
        max_humans=max_humans,
        scenes=scenes,
        m=m,
        human_radius=human_radius,
        entry=entry,
        entry_config=entry_config,
    )
    if not windows:
        raise CrowdError(
            f"UCY replay: no window of {steps} steps in scenes {list(scenes)} starts with "
            f"{min_humans}-{max_humans} humans clear of the map's obstacles"
        )
    if n_windows > len(windows) and not allow_repeats:
        raise CrowdError(
            f"UCY replay: asked for {n_windows} windows but scenes {list(scenes)} give only "
            f"{len(windows)} candidates (pass allow_repeats=True to reuse them)"
        )
    order = np.random.default_rng(seed).permutation(len(windows))
    picks = [windows[order[i % len(windows)]] for i in range(n_windows)]
    needed = max(win.humans.size for win in picks)
    if capacity is None:
        capacity = capacity_bucket(needed)
    elif needed > capacity:
        worst = max(picks, key=lambda win: win.humans.size)
        raise CrowdError(
            f"UCY replay: capacity={capacity} human slots, but {needed} people walk through the window of "
            f"{worst.scene} starting at step {worst.start_step}; pass capacity=None (sized from the windows) "
            f"or at least {needed}")
    by_scene = {tl.scene: tl for tl in timelines}
    pos = np.zeros((n_windows, capacity, steps, 2), np.float32)
    present = np.zeros((n_windows, capacity, steps), bool)
    for w, win in enumerate(picks):
        pos[w], present[w] = _window_crowd(by_scene[win.scene], win, steps, capacity)
    return Crowd(positions=jnp.asarray(pos), present=jnp.asarray(present))
