"""Jittable sampling of training windows (path, goal, urgency) from a bank of tracks.

A window starts at waypoint `s` of a track of length L (L - s > H): its path is waypoints
s .. s+H-1 and its goal is waypoint s+u with urgency u uniform in [H, min(u_max, L - s)),
both expressed relative to waypoint s and rotated by a random angle (augmentation). For
fixed-time models (``goal_at_end=True``) the goal is the window's own last waypoint s+H-1 and
the urgency is H-1 for every window. All
indices are in range by construction (the bank only lists starts with L - s > horizon), so
nothing relies on JAX's silent clamping of out-of-range gathers.
"""

from __future__ import annotations

from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from mrrd_jax.data.eth_ucy import DataError


@flax.struct.dataclass
class TrackBank:
    """Fixed-capacity track storage plus the list of valid window starts."""

    tracks: jax.Array  # (n, Lmax, 2) float32 m; track i is valid for [:lengths[i]], padded by its last point
    lengths: jax.Array  # (n,) int32 waypoints; every length > horizon
    pair_track: jax.Array  # (P,) int32 track index of each window start
    pair_start: jax.Array  # (P,) int32 start waypoint; lengths[pair_track] - pair_start > horizon
    reach: jax.Array  # (Lmax + 1,) int32 number of starts with remaining > u; pairs are sorted by
    #                   remaining, descending, so those starts are exactly pairs[:reach[u]]
    horizon: int = flax.struct.field(pytree_node=False, default=32)  # H the bank was built for (static)

    @property
    def num_pairs(self) -> int:
        return int(self.pair_track.shape[0])


class Windows(NamedTuple):
    """A batch of training windows; positions relative to each window's start, rotated."""

    paths: jax.Array  # (B, H, 2) float32 m; paths[:, 0] == 0
    goals: jax.Array  # (B, 2) float32 m; waypoint `urgency` of the track, same frame as paths
    urgency: jax.Array  # (B,) int32 waypoints from start to goal, in [H, min(u_max, remaining));
    #                     H - 1 for every window when sampled with goal_at_end


def _check_track(i: int, track) -> np.ndarray:
    arr = np.asarray(track, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise DataError(f"tracks[{i}]: expected shape (L, 2) in metres, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"tracks[{i}]: contains NaN or infinite positions")
    return arr


def _cut_pieces(track: np.ndarray, max_len: int) -> list[np.ndarray]:
    """Consecutive, non-overlapping pieces of at most max_len waypoints."""
    return [track[i : i + max_len] for i in range(0, track.shape[0], max_len)]


def build_bank(
    tracks: list[np.ndarray],
    horizon: int = 32,
    max_len: int | None = None,
    start_stride: int = 1,
) -> TrackBank:
    """Pad tracks into one array and list every window start with > horizon waypoints left.

    Args:
      tracks: arrays (L_i, 2) m sampled at the planner's dt.
      horizon: H, waypoints per window path.
      max_len: None (default) keeps whole tracks, so a window's reach is only limited by its
        track's end; an int first cuts tracks into consecutive pieces of at most max_len
        waypoints (reach then also stops at piece ends).
      start_stride: keep every start_stride-th start of each track (1: every waypoint).

    Tracks with L <= horizon are dropped. Raises DataError if none remains.
    """
    if int(horizon) != horizon or horizon < 1:
        raise DataError(f"horizon must be a positive integer, got {horizon!r}")
    if int(start_stride) != start_stride or start_stride < 1:
        raise DataError(f"start_stride must be a positive integer, got {start_stride!r}")
    if max_len is not None and (int(max_len) != max_len or max_len <= horizon):
        raise DataError(f"max_len must be None or an integer > horizon ({horizon}), got {max_len!r}")
    horizon, start_stride = int(horizon), int(start_stride)
    checked = [_check_track(i, tr) for i, tr in enumerate(tracks)]
    if max_len is not None:
        checked = [piece for tr in checked for piece in _cut_pieces(tr, int(max_len))]
    kept = [tr for tr in checked if tr.shape[0] > horizon]
    if not kept:
        longest = max((tr.shape[0] for tr in checked), default=0)
        raise DataError(
            f"no track is long enough for windows of horizon {horizon}: {len(checked)} track(s), "
            f"longest has {longest} waypoints (need > {horizon})"
        )
    lengths = np.array([tr.shape[0] for tr in kept], dtype=np.int32)
    lmax = int(lengths.max())
    padded = np.empty((len(kept), lmax, 2), dtype=np.float32)
    for i, tr in enumerate(kept):
        padded[i, : tr.shape[0]] = tr
        padded[i, tr.shape[0] :] = tr[-1]
    starts = [np.arange(0, n - horizon, start_stride, dtype=np.int32) for n in lengths]
    pair_track = np.concatenate([np.full(s.shape, i, dtype=np.int32) for i, s in enumerate(starts)])
    pair_start = np.concatenate(starts)
    remaining = lengths[pair_track] - pair_start
    order = np.argsort(-remaining, kind="stable")
    pair_track, pair_start, remaining = pair_track[order], pair_start[order], remaining[order]
    u = np.arange(lmax + 1)
    reach = (remaining[None, :] > u[:, None]).sum(axis=1).astype(np.int32)
    return TrackBank(
        tracks=jnp.asarray(padded),
        lengths=jnp.asarray(lengths),
        pair_track=jnp.asarray(pair_track),
        pair_start=jnp.asarray(pair_start),
        reach=jnp.asarray(reach),
        horizon=horizon,
    )


def _check_sampling_args(bank: TrackBank, horizon: int, u_max: int, goal_at_end: bool = False) -> None:
    if horizon > bank.horizon:
        raise DataError(
            f"horizon {horizon} exceeds the horizon the bank was built for ({bank.horizon}); "
            "rebuild the bank with build_bank(..., horizon=...)"
        )
    if horizon < 1:
        raise DataError(f"horizon must be positive, got {horizon}")
    if u_max <= horizon and not goal_at_end:
        raise DataError(f"u_max ({u_max}) must exceed horizon ({horizon})")


def rotate(xy: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotate points xy (B, ..., 2) by angle (B,) rad counter-clockwise."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    extra = (1,) * (xy.ndim - 2)
    c = c.reshape(c.shape + extra)
    s = s.reshape(s.shape + extra)
    x, y = xy[..., 0], xy[..., 1]
    return jnp.stack([c * x - s * y, s * x + c * y], axis=-1)


def sample_windows(
    key: jax.Array,
    bank: TrackBank,
    batch: int,
    horizon: int,
    u_max: int = 200,
    max_turn: float = np.pi,
    balance_urgency: bool = False,
    goal_at_end: bool = False,
) -> Windows:
    """Sample `batch` windows uniformly over the bank's window starts.

    With ``balance_urgency`` (static) the urgency is drawn first, uniformly in
    [horizon, min(u_max, longest remaining)), and then a start uniformly among those whose
    remaining length allows it. Real tracks are short (only ~5 % of ETH starts reach u = 199),
    so the plain scheme starves high urgencies of training signal; balancing gives every u
    the same share, at the price of repeating the few long tracks more often.

    Pure and jit-compatible with batch, horizon, u_max static (e.g. ``jax.jit(sample_windows,
    static_argnames=("batch", "horizon", "u_max"))``). max_turn (rad) may be traced.
    Requires horizon <= bank.horizon and u_max > horizon (checked at trace time).

    With ``goal_at_end`` (static; fixed-time models whose last waypoint is pinned to the goal)
    starts are drawn uniformly, the goal is the window's last waypoint exactly and the urgency
    is horizon - 1 for every window; u_max and balance_urgency are then not used.
    """
    _check_sampling_args(bank, horizon, u_max, goal_at_end)
    key_pair, key_urgency, key_turn = jax.random.split(key, 3)
    num_pairs = bank.pair_track.shape[0]
    if goal_at_end:
        pair = jax.random.randint(key_pair, (batch,), 0, num_pairs)
    elif balance_urgency:
        longest = bank.reach.shape[0] - 1  # = Lmax >= max remaining > horizon
        u_hi = jnp.minimum(u_max, jnp.sum(bank.reach > 0))  # max remaining (reach[u] > 0 iff u < it)
        urgency = jax.random.randint(key_urgency, (batch,), horizon, u_hi)
        count = bank.reach[jnp.clip(urgency, 0, longest)]  # >= 1 because urgency < max remaining
        pair = jax.random.randint(key_pair, (batch,), 0, count)
    else:
        pair = jax.random.randint(key_pair, (batch,), 0, num_pairs)
    track = bank.pair_track[pair]  # (B,) in [0, n)
    start = bank.pair_start[pair]  # (B,) with lengths[track] - start > bank.horizon >= horizon
    remaining = bank.lengths[track] - start  # (B,) > horizon
    if goal_at_end:
        urgency = jnp.full((batch,), horizon - 1, jnp.int32)
    elif not balance_urgency:
        urgency = jax.random.randint(key_urgency, (batch,), horizon, jnp.minimum(u_max, remaining))

    def window(t, s):  # s + horizon <= lengths[t] <= Lmax: the slice is in range
        return jax.lax.dynamic_slice(bank.tracks, (t, s, 0), (1, horizon, 2))[0]

    paths = jax.vmap(window)(track, start)  # (B, H, 2)
    if goal_at_end:
        goals = paths[:, -1]  # exactly the pinned last waypoint
    else:
        goals = bank.tracks[track, start + urgency]  # start + urgency <= lengths[track] - 1
    origin = paths[:, 0]
    angle = jax.random.uniform(key_turn, (batch,), minval=-max_turn, maxval=max_turn)
    return Windows(
        paths=rotate(paths - origin[:, None], angle),
        goals=rotate(goals - origin, angle),
        urgency=urgency.astype(jnp.int32),
    )


def window_remaining(bank: TrackBank) -> np.ndarray:
    """(P,) int: waypoints from each window start to its track's end (lengths - start)."""
    return np.asarray(bank.lengths)[np.asarray(bank.pair_track)] - np.asarray(bank.pair_start)


def urgency_reach_counts(bank: TrackBank, horizon: int, u_max: int) -> np.ndarray:
    """(u_max,) int64: for each urgency u, how many window starts can be sampled with it.

    A start with remaining R allows u in [horizon, min(u_max, R)); entries below horizon are 0.
    """
    _check_sampling_args(bank, horizon, u_max)
    remaining = np.sort(window_remaining(bank))
    u = np.arange(u_max)
    counts = remaining.shape[0] - np.searchsorted(remaining, u, side="right")  # #{R > u}
    counts[:horizon] = 0
    return counts.astype(np.int64)
