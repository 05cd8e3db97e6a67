"""Collision checks between robots, humans and static obstacles (thresholds from ``WorldConfig``).

Every check runs at every waypoint AND at linear sub-steps between consecutive waypoints:
`densify(path, substeps)` inserts points at fractions 0, 1/S, ..., (S-1)/S of every step plus
the final waypoint, so a path of H waypoints becomes K = (H-1)*S + 1 points, and dense index k
lies at time k/S steps. `substeps` is a static Python int (pass it via `static_argnames` when
jitting). Distances are between CENTRES, in metres; collision means distance < threshold
(strict). All functions are pure jnp and jit / vmap friendly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mrrd_jax.config import WorldConfig
from mrrd_jax.world.maps import Map, safe_norm, sdf

__all__ = [
    "Conflicts",
    "densify",
    "densify_mask",
    "pairwise_min_distance",
    "robot_human_collision",
    "robot_human_min_distance",
    "robot_obstacle_collision",
    "robot_obstacle_min_clearance",
    "robot_robot_conflicts",
]


def _check_substeps(substeps) -> int:
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be a static int >= 1, got {substeps!r}")
    return substeps


def densify(path: jax.Array, substeps: int = WorldConfig.substeps) -> jax.Array:
    """Linearly interpolated path: (..., H, 2) -> (..., (H-1)*substeps + 1, 2), in m.

    Point k = u*S + s (0 <= s < S) is path[u] + (s/S) (path[u+1] - path[u]); the last point is
    path[H-1]. With substeps = 1 the path is returned unchanged.
    """
    substeps = _check_substeps(substeps)
    path = jnp.asarray(path)
    if path.ndim < 2 or path.shape[-2] < 1 or path.shape[-1] != 2:
        raise ValueError(f"path: expected shape (..., H, 2) with H >= 1, got {path.shape}")
    start, end = path[..., :-1, :], path[..., 1:, :]  # (..., H-1, 2)
    frac = jnp.arange(substeps, dtype=path.dtype) / substeps  # (S,)
    inner = start[..., :, None, :] + frac[:, None] * (end - start)[..., :, None, :]  # (..., H-1, S, 2)
    inner = inner.reshape(*path.shape[:-2], (path.shape[-2] - 1) * substeps, path.shape[-1])
    return jnp.concatenate([inner, path[..., -1:, :]], axis=-2)


def densify_mask(mask: jax.Array, substeps: int = WorldConfig.substeps) -> jax.Array:
    """Presence mask matching `densify`: (..., H) bool -> (..., (H-1)*substeps + 1) bool.

    A point exactly at waypoint u (fraction 0, and the final waypoint) is present iff mask[u];
    a point strictly between u and u+1 is present iff both mask[u] and mask[u+1].
    """
    substeps = _check_substeps(substeps)
    mask = jnp.asarray(mask, bool)
    here, nxt = mask[..., :-1], mask[..., 1:]  # (..., H-1)
    at_waypoint = here[..., :, None]  # fraction 0
    between = jnp.broadcast_to((here & nxt)[..., :, None], here.shape + (substeps - 1,))
    inner = jnp.concatenate([at_waypoint, between], axis=-1)
    inner = inner.reshape(*mask.shape[:-1], (mask.shape[-1] - 1) * substeps)
    return jnp.concatenate([inner, mask[..., -1:]], axis=-1)


# ----------------------------------------------------------------------------------------------
# Robot - human
# ----------------------------------------------------------------------------------------------


def robot_human_min_distance(
    path: jax.Array, humans: jax.Array, human_mask: jax.Array, substeps: int = WorldConfig.substeps, growth: float = 0.0
) -> jax.Array:
    """() float: smallest robot-human centre distance (m) over all humans and dense points.

    Args:
      path: (H, 2) m robot waypoints.
      humans: (M, H, 2) m human positions at the same steps, interpolated the same way.
      human_mask: (M, H) bool presence (see `densify_mask` for sub-steps).
      growth: m per waypoint step subtracted from the distance at step t (t * growth): a margin
        that grows with the prediction's look-ahead, for predictions less certain further out.
    Returns +inf when no human is ever present.
    """
    robot = densify(path, substeps)  # (K, 2)
    people = densify(humans, substeps)  # (M, K, 2)
    present = densify_mask(human_mask, substeps)  # (M, K)
    ahead = growth * jnp.arange(robot.shape[0], dtype=robot.dtype) / substeps  # (K,) m
    dist = jnp.where(present, safe_norm(people - robot[None]) - ahead[None], jnp.inf)
    return jnp.min(dist, initial=jnp.inf)


def robot_human_collision(
    path: jax.Array,
    humans: jax.Array,
    human_mask: jax.Array,
    threshold: float = WorldConfig().robot_human_distance,
    substeps: int = WorldConfig.substeps,
    growth: float = 0.0,
) -> jax.Array:
    """() bool: the robot comes closer than `threshold` m (+ `growth` m per step ahead) to a present human."""
    return robot_human_min_distance(path, humans, human_mask, substeps, growth) < threshold


# ----------------------------------------------------------------------------------------------
# Robot - obstacle
# ----------------------------------------------------------------------------------------------


def robot_obstacle_min_clearance(path: jax.Array, m: Map, substeps: int = WorldConfig.substeps) -> jax.Array:
    """() float: smallest SDF (m) of the robot CENTRE over all dense points of path (H, 2).

    This is the centre's distance to the nearest obstacle surface (negative inside); the robot
    collides where it is below its radius. 1e3 m (NO_OBSTACLE_DISTANCE) on a map with no obstacle.
    """
    return jnp.min(sdf(m, densify(path, substeps)))


def robot_obstacle_collision(
    path: jax.Array, m: Map, robot_radius: float = WorldConfig.robot_radius, substeps: int = WorldConfig.substeps
) -> jax.Array:
    """() bool: SDF(robot centre) < robot_radius at some dense point of path (H, 2)."""
    return robot_obstacle_min_clearance(path, m, substeps) < robot_radius


# ----------------------------------------------------------------------------------------------
# Robot - robot
# ----------------------------------------------------------------------------------------------


class Conflicts(NamedTuple):
    """Robot-robot conflicts of one set of paths (N robots, H waypoints)."""

    count: jax.Array  # () int32, number of colliding robot PAIRS (i < j)
    pair_colliding: jax.Array  # (N, N) bool, symmetric, False on the diagonal and for masked robots
    first_i: jax.Array  # () int32, lower robot index of the earliest conflict; -1 if none
    first_j: jax.Array  # () int32, higher robot index (first_i < first_j); -1 if none
    first_step: jax.Array  # () int32, waypoint index in [0, H-1] (sub-step time rounded down); -1 if none
    pos_i: jax.Array  # (2,) m, robot first_i's waypoint at first_step; zeros if none
    pos_j: jax.Array  # (2,) m, robot first_j's waypoint at first_step; zeros if none
    any: jax.Array  # () bool, at least one conflict


def _pair_dense_distances(paths: jax.Array, substeps: int) -> jax.Array:
    """(N, N, K) centre distances (m) between every pair of densified robot paths."""
    dense = densify(paths, substeps)  # (N, K, 2)
    return safe_norm(dense[:, None, :, :] - dense[None, :, :, :])


def _valid_pairs(robot_mask: jax.Array, upper_only: bool) -> jax.Array:
    """(N, N) bool: both robots active, i != j (and i < j when upper_only)."""
    num = robot_mask.shape[0]
    idx = jnp.arange(num)
    distinct = idx[:, None] < idx[None, :] if upper_only else idx[:, None] != idx[None, :]
    return distinct & robot_mask[:, None] & robot_mask[None, :]


def pairwise_min_distance(paths: jax.Array, robot_mask: jax.Array, substeps: int = WorldConfig.substeps) -> jax.Array:
    """(N, N) float: min centre distance (m) over time for every robot pair of paths (N, H, 2).

    Symmetric; +inf on the diagonal and wherever either robot is masked out.
    """
    robot_mask = jnp.asarray(robot_mask, bool)
    closest = jnp.min(_pair_dense_distances(paths, substeps), axis=-1)
    return jnp.where(_valid_pairs(robot_mask, upper_only=False), closest, jnp.inf)


def robot_robot_conflicts(
    paths: jax.Array, robot_mask: jax.Array, threshold: float = WorldConfig().robot_robot_distance, substeps: int = WorldConfig.substeps
) -> Conflicts:
    """All robot-robot conflicts of paths (N, H, 2) and the earliest one.

    A pair (i, j) conflicts when its centre distance is < threshold m at some dense point.
    The earliest conflict is the pair whose first colliding dense point comes first in time;
    ties go to the lowest (i, j) in lexicographic order (deterministic). Its `first_step` is the
    waypoint index at or just before that dense point (floor(k / substeps)), and pos_i / pos_j
    are the two robots' waypoints at that step. Masked robots (robot_mask (N,) bool False) never
    conflict.
    """
    substeps = _check_substeps(substeps)
    paths = jnp.asarray(paths)
    robot_mask = jnp.asarray(robot_mask, bool)
    num, horizon = paths.shape[0], paths.shape[1]
    if num == 0:
        none = jnp.asarray(-1, jnp.int32)
        zeros = jnp.zeros((2,), paths.dtype)
        return Conflicts(jnp.asarray(0, jnp.int32), jnp.zeros((0, 0), bool), none, none, none, zeros, zeros,
                         jnp.asarray(False))
    dense_len = (horizon - 1) * substeps + 1
    upper = _valid_pairs(robot_mask, upper_only=True)  # (N, N)
    hits = (_pair_dense_distances(paths, substeps) < threshold) & upper[:, :, None]  # (N, N, K)
    colliding = jnp.any(hits, axis=-1)  # (N, N), upper triangle only
    first_k = jnp.where(colliding, jnp.argmax(hits, axis=-1), dense_len)  # (N, N)
    flat = jnp.argmin(first_k.reshape(-1))  # first minimum in row-major order = lowest (i, j)
    found = jnp.any(colliding)
    i = (flat // num).astype(jnp.int32)
    j = (flat % num).astype(jnp.int32)
    step = jnp.minimum(first_k.reshape(-1)[flat] // substeps, horizon - 1).astype(jnp.int32)
    pos_i = jnp.where(found, paths[i, step], 0.0)
    pos_j = jnp.where(found, paths[j, step], 0.0)
    minus_one = jnp.asarray(-1, jnp.int32)
    return Conflicts(
        count=jnp.sum(colliding, dtype=jnp.int32),
        pair_colliding=colliding | colliding.T,
        first_i=jnp.where(found, i, minus_one),
        first_j=jnp.where(found, j, minus_one),
        first_step=jnp.where(found, step, minus_one),
        pos_i=pos_i,
        pos_j=pos_j,
        any=found,
    )
