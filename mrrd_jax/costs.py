"""Guidance costs for one robot path, as pure jnp functions.

Every cost takes ONE path (H, 2) in metres and returns a scalar; callers vmap over robots and
samples. All are differentiable with finite (NaN-free) gradients everywhere, including at zero
distance, thanks to `safe_norm` (whose gradient is 0 at the origin).

`total_cost` is the reference definition, one path at a time. The sampler's guidance
evaluates the same cost many times per call (every inner step of every guided denoising step),
on R = robots x samples paths at once, so it uses the batched form instead:

    w, p = GuidanceWeights.from_config(sampler), CostParams.from_config(sampler, world)
    scene = prepare_scene(humans, human_mask, world_map)           # once per call
    window = constraint_windows(times, constraint_mask, H, p)      # once per call
    grad = jax.grad(lambda x: batched_total_cost(x, centres, window, scene, w, p).sum())(paths)

`prepare_scene` does the sample-independent work once (absent humans and empty obstacle slots
moved far away instead of masked, humans and obstacles stored by coordinate), and
`batched_total_cost` lays every distance out as (R, M, H) with H minor, which XLA's CPU code
vectorises (the per-path form reduces over a minor axis of 2 coordinates). Row r's value equals
`total_cost` of path r to float32 rounding, and so do the gradients (tests/test_costs.py).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mrrd_jax.world.maps import NO_OBSTACLE_DISTANCE, SAFE_NORM_EPS, Map, safe_norm, sdf

__all__ = [
    "CostParams",
    "CostTerms",
    "GuidanceWeights",
    "PreparedScene",
    "batched_cost_terms",
    "batched_total_cost",
    "constraint_cost",
    "constraint_windows",
    "cost_terms",
    "goal_relieved_radius",
    "human_cost",
    "obstacle_cost",
    "prepare_scene",
    "safe_norm",
    "total_cost",
]


def constraint_cost(
    path: jax.Array,
    centres: jax.Array,
    times: jax.Array,
    mask: jax.Array,
    radius,
    half_window,
) -> jax.Array:
    """Sphere-constraint penetration cost of one path -> () float.

    sum over active constraints c and steps u in [t_c - t0, t_c + t0] ∩ [0, H-1] of
    max(r - |path[u] - p_c|, 0).

    Args:
      path: (H, 2) m, robot waypoints.
      centres: (C, 2) m, constraint centres p_c.
      times: (C,) int, waypoint index t_c of each constraint (may lie outside [0, H-1]; the
        window is clipped to the horizon).
      mask: (C,) bool, which constraint slots are active.
      radius: m, sphere radius r; scalar or (C,).
      half_window: steps, t0; scalar or (C,).
    """
    num = centres.shape[0]
    horizon = path.shape[0]
    steps = jnp.arange(horizon)
    radius = jnp.broadcast_to(jnp.asarray(radius, path.dtype), (num,))[:, None]
    half_window = jnp.broadcast_to(jnp.asarray(half_window), (num,))[:, None]
    times = jnp.asarray(times)[:, None]
    window = (jnp.abs(steps[None, :] - times) <= half_window) & mask[:, None]  # (C, H)
    dist = safe_norm(path[None, :, :] - centres[:, None, :])  # (C, H)
    penetration = jnp.maximum(radius - dist, 0.0)
    return jnp.sum(jnp.where(window, penetration, 0.0))


def human_penalty(dist: jax.Array, r_in: float, r_out: float) -> jax.Array:
    """P(D) = max(0, r_out - D) + max(0, r_in - D)^2 for centre distances D (m), elementwise."""
    return jnp.maximum(r_out - dist, 0.0) + jnp.square(jnp.maximum(r_in - dist, 0.0))


def human_cost(
    path: jax.Array,
    humans: jax.Array,
    human_mask: jax.Array,
    r_in: float,
    r_out: float,
    top_m: int,
) -> jax.Array:
    """Rank-weighted proximity cost to predicted humans -> () float.

    D is the robot-human CENTRE distance (the paper's definition; radii are not subtracted, so
    r_out = 0.7 m starts penalising 0.25 m before the 0.45 m collision distance). For each step
    the top_m largest penalties P_(1) >= ... >= P_(m) are weighted m, m-1, ..., 1 and summed;
    the result is summed over the H steps. Absent humans (mask False) contribute 0; fewer than
    top_m humans are padded with zero penalties.

    Args:
      path: (H, 2) m.
      humans: (M, H, 2) m, predicted human positions per step.
      human_mask: (M, H) bool, human present at that step.
      r_in, r_out: m, core (squared) and close (linear) radii.
      top_m: static int >= 1, humans counted per step.
    """
    if top_m < 1:
        raise ValueError(f"top_m must be >= 1, got {top_m}")
    dist = safe_norm(path[None, :, :] - humans)  # (M, H)
    penalty = jnp.where(human_mask, human_penalty(dist, r_in, r_out), 0.0)
    per_step = penalty.T  # (H, M)
    missing = top_m - per_step.shape[1]
    if missing > 0:
        per_step = jnp.pad(per_step, ((0, 0), (0, missing)))
    largest, _ = jax.lax.top_k(per_step, top_m)  # (H, top_m), descending
    weights = jnp.arange(top_m, 0, -1, dtype=largest.dtype)  # m, m-1, ..., 1
    return jnp.sum(largest * weights)


def obstacle_cost(
    path: jax.Array,
    m: Map,
    robot_radius: float,
    margin: float,
    kappa: float = 1.0,
) -> jax.Array:
    """Obstacle penetration cost -> () float: kappa * sum_t max(0, margin + robot_radius - SDF(path[t])).

    The paper prints e(t) = max(M_coll, SDF), which would reward distance; this is the intended
    penetration-with-margin form (a documented erratum of the paper). kappa = 1 / sigma_coll^2.

    Args:
      path: (H, 2) m.
      m: the obstacle map.
      robot_radius, margin: m.
      kappa: 1/m^2 precision weight.
    """
    return kappa * jnp.sum(jnp.maximum(margin + robot_radius - sdf(m, path), 0.0))


@struct.dataclass
class GuidanceWeights:
    """Weights lambda_o of the three guidance costs (dimensionless, pytree leaves: vmappable)."""

    constraint: float  # lambda for the CBS sphere-constraint cost
    human: float  # lambda for the human proximity cost
    obstacle: float  # lambda for the obstacle penetration cost

    @classmethod
    def from_config(cls, sampler) -> "GuidanceWeights":
        """The weights of a :class:`mrrd_jax.config.SamplerConfig` (the one place they are set)."""
        return cls(constraint=sampler.weight_constraint, human=sampler.weight_human, obstacle=sampler.weight_obstacle)


@struct.dataclass
class CostParams:
    """Shape parameters of the guidance costs, derived from the configs by :meth:`from_config`."""

    constraint_radius: float  # m, r of each sphere constraint
    constraint_half_window: int  # steps, t0
    r_in: float  # m, human core radius (squared penalty)
    r_out: float  # m, human close radius (linear penalty)
    robot_radius: float  # m
    obstacle_margin: float  # m, M_coll
    kappa: float  # 1/m^2, 1 / sigma_coll^2
    top_m: int = struct.field(pytree_node=False)  # humans per step (static)

    @classmethod
    def from_config(cls, sampler, world) -> "CostParams":
        """The cost shape of a SamplerConfig and the robot radius of a WorldConfig."""
        return cls(
            constraint_radius=sampler.constraint_radius, constraint_half_window=sampler.constraint_half_window,
            r_in=sampler.human_r_in, r_out=sampler.human_r_out, robot_radius=world.robot_radius,
            obstacle_margin=sampler.obstacle_margin, kappa=sampler.obstacle_kappa, top_m=sampler.human_top_m,
        )


class CostTerms(NamedTuple):
    """The three unweighted guidance costs of one path, each () float."""

    constraint: jax.Array
    human: jax.Array
    obstacle: jax.Array


def cost_terms(
    path: jax.Array,
    *,
    centres: jax.Array,
    times: jax.Array,
    constraint_mask: jax.Array,
    humans: jax.Array,
    human_mask: jax.Array,
    world_map: Map,
    params: CostParams,
) -> CostTerms:
    """Unweighted constraint, human and obstacle costs of one path (see `total_cost`)."""
    return CostTerms(
        constraint=constraint_cost(
            path, centres, times, constraint_mask, params.constraint_radius, params.constraint_half_window
        ),
        human=human_cost(path, humans, human_mask, params.r_in, params.r_out, params.top_m),
        obstacle=obstacle_cost(path, world_map, params.robot_radius, params.obstacle_margin, params.kappa),
    )


def total_cost(
    path: jax.Array,
    *,
    centres: jax.Array,
    times: jax.Array,
    constraint_mask: jax.Array,
    humans: jax.Array,
    human_mask: jax.Array,
    world_map: Map,
    weights: GuidanceWeights,
    params: CostParams,
) -> jax.Array:
    """J = lambda_c J_constraint + lambda_h J_human + lambda_o J_obstacle for one path -> () float.

    Args:
      path: (H, 2) m, the path to score (the argument `jax.grad` differentiates).
      centres: (C, 2) m, times: (C,) int, constraint_mask: (C,) bool - this robot's CBS sphere
        constraints (C may be 0; all-False mask disables the term).
      humans: (M, H, 2) m, human_mask: (M, H) bool - predicted humans over the horizon.
      world_map: static obstacles.
      weights: lambda_o per cost.
      params: radii, window, margins and top_m.
    """
    terms = cost_terms(
        path,
        centres=centres,
        times=times,
        constraint_mask=constraint_mask,
        humans=humans,
        human_mask=human_mask,
        world_map=world_map,
        params=params,
    )
    return weights.constraint * terms.constraint + weights.human * terms.human + weights.obstacle * terms.obstacle


# ----------------------------------------------------------------------------------------------
# The batched form used by the guidance loop
# ----------------------------------------------------------------------------------------------

FAR = 1.0e4  # m, where prepare_scene puts absent humans and empty obstacle slots (no cost reaches it)


@struct.dataclass
class PreparedScene:
    """The sample-independent part of the guidance cost (see :func:`prepare_scene`)."""

    human_x: jax.Array  # (M, H) m, predicted human x per step; FAR where the human is absent
    human_y: jax.Array  # (M, H) m, the same for y
    circle_x: jax.Array  # (Q,) m, circle centres; FAR in empty slots
    circle_y: jax.Array  # (Q,) m
    circle_r: jax.Array  # (Q,) m, radii; 0 in empty slots
    box_x: jax.Array  # (P,) m, box centres; FAR in empty slots
    box_y: jax.Array  # (P,) m
    box_half_w: jax.Array  # (P,) m, half sizes; 0 in empty slots
    box_half_h: jax.Array  # (P,) m


def prepare_scene(humans: jax.Array, human_mask: jax.Array, world_map: Map) -> PreparedScene:
    """Once per call: humans (M, H, 2) m with presence (M, H), and the map, laid out for the batched cost.

    An absent human or an empty obstacle slot is moved FAR away, where its penalty is exactly 0,
    as the mask made it; no mask is then needed inside the guidance loop.
    """
    hx = jnp.where(human_mask, humans[..., 0], FAR)
    hy = jnp.where(human_mask, humans[..., 1], FAR)
    c, cm = world_map.circles, world_map.circle_mask
    b, bm = world_map.boxes, world_map.box_mask
    return PreparedScene(
        human_x=hx, human_y=hy,
        circle_x=jnp.where(cm, c[:, 0], FAR), circle_y=jnp.where(cm, c[:, 1], FAR), circle_r=jnp.where(cm, c[:, 2], 0.0),
        box_x=jnp.where(bm, b[:, 0], FAR), box_y=jnp.where(bm, b[:, 1], FAR),
        box_half_w=jnp.where(bm, b[:, 2], 0.0), box_half_h=jnp.where(bm, b[:, 3], 0.0),
    )


def constraint_windows(times: jax.Array, mask: jax.Array, horizon: int, params: CostParams) -> jax.Array:
    """(R, C, H) float 0/1: steps inside each active constraint's window |u - t_c| <= t0 (once per call).

    times (R, C) int waypoint index of each constraint, mask (R, C) bool slot in use.
    """
    steps = jnp.arange(horizon)
    inside = jnp.abs(steps[None, None, :] - jnp.asarray(times)[..., None]) <= params.constraint_half_window
    return (inside & mask[..., None]).astype(jnp.float32)


def _coordinate_norm(dx: jax.Array, dy: jax.Array) -> jax.Array:
    """:func:`safe_norm` of the vector (dx, dy) given by coordinates (no minor axis of 2 to reduce)."""
    return jnp.sqrt(jnp.maximum(dx * dx + dy * dy, SAFE_NORM_EPS))


def _rank_weighted_top(penalty: jax.Array, top_m: int) -> jax.Array:
    """(R, M, H) penalties >= 0 -> (R,) sum over H of the top_m largest over M weighted top_m .. 1.

    Repeated max-and-remove (top_m is small), which XLA's CPU code runs far faster than
    ``lax.top_k`` and its gradient; ties give the same value, removed entries become -1 and
    fewer than top_m humans count as zero penalties, as in :func:`human_cost`.
    """
    total = jnp.zeros(penalty.shape[0], penalty.dtype)
    if penalty.shape[1] == 0:
        return total
    slot = jnp.arange(penalty.shape[1])[None, :, None]
    for weight in range(top_m, 0, -1):
        largest = jnp.max(penalty, axis=1)  # (R, H)
        total = total + weight * jnp.sum(jnp.maximum(largest, 0.0), axis=-1)
        if weight > 1:
            first = jnp.argmax(penalty, axis=1)  # (R, H)
            penalty = jnp.where(slot == first[:, None, :], -1.0, penalty)
    return total


def goal_relieved_radius(scene: PreparedScene, goals: jax.Array, r_out: float, floor: float) -> jax.Array:
    """(R, M, H) m: each row's close radius per human and step, shrunk where the human is near its goal.

    r = clip(|human - goal|, floor, r_out): no human at least ``floor`` m (centre distance) from a
    row's goal penalises the goal itself, however many stand around it; a nearer one still pushes
    the path out to ``floor``. Humans at least r_out from the goal, and absent ones (FAR), keep
    r_out. Computed once per call, outside the guidance loop.

    goals: (R, 2) m, each row's goal (the sampler's target).
    """
    d = _coordinate_norm(goals[:, 0, None, None] - scene.human_x[None], goals[:, 1, None, None] - scene.human_y[None])
    return jnp.clip(d, floor, r_out)


def batched_cost_terms(paths: jax.Array, centres: jax.Array, window: jax.Array, scene: PreparedScene,
                       params: CostParams, r_out: jax.Array | None = None) -> CostTerms:
    """The three unweighted costs of R paths at once, each (R,): equal to :func:`cost_terms` row by row.

    Args:
      paths: (R, H, 2) m.
      centres: (R, C, 2) m, each row's sphere-constraint centres.
      window: (R, C, H) from :func:`constraint_windows` (its mask included).
      scene: from :func:`prepare_scene`.
      params: radii, margins and top_m.
      r_out: optional (R, M, H) m close radius per row, human and step (:func:`goal_relieved_radius`);
        None: ``params.r_out`` everywhere.
    """
    px, py = paths[..., 0], paths[..., 1]  # (R, H)
    d_c = _coordinate_norm(px[:, None, :] - centres[..., 0:1], py[:, None, :] - centres[..., 1:2])  # (R, C, H)
    constraint = jnp.sum(window * jnp.maximum(params.constraint_radius - d_c, 0.0), axis=(1, 2))
    d_h = _coordinate_norm(px[:, None, :] - scene.human_x[None], py[:, None, :] - scene.human_y[None])  # (R, M, H)
    human = _rank_weighted_top(human_penalty(d_h, params.r_in, params.r_out if r_out is None else r_out), params.top_m)
    d_circ = _coordinate_norm(px[:, None, :] - scene.circle_x[None, :, None],
                              py[:, None, :] - scene.circle_y[None, :, None]) - scene.circle_r[None, :, None]
    qx = jnp.abs(px[:, None, :] - scene.box_x[None, :, None]) - scene.box_half_w[None, :, None]  # (R, P, H)
    qy = jnp.abs(py[:, None, :] - scene.box_y[None, :, None]) - scene.box_half_h[None, :, None]
    d_box = _coordinate_norm(jnp.maximum(qx, 0.0), jnp.maximum(qy, 0.0)) + jnp.minimum(jnp.maximum(qx, qy), 0.0)
    big = jnp.asarray(NO_OBSTACLE_DISTANCE, paths.dtype)
    nearest = jnp.minimum(jnp.min(d_circ, axis=1, initial=big), jnp.min(d_box, axis=1, initial=big))  # (R, H)
    obstacle = params.kappa * jnp.sum(jnp.maximum(params.obstacle_margin + params.robot_radius - nearest, 0.0), axis=-1)
    return CostTerms(constraint=constraint, human=human, obstacle=obstacle)


def batched_total_cost(paths: jax.Array, centres: jax.Array, window: jax.Array, scene: PreparedScene,
                       weights: GuidanceWeights, params: CostParams, r_out: jax.Array | None = None) -> jax.Array:
    """(R,) J of R paths (R, H, 2) m: :func:`total_cost` row by row, in the batched layout (r_out: as
    :func:`batched_cost_terms`)."""
    terms = batched_cost_terms(paths, centres, window, scene, params, r_out)
    return weights.constraint * terms.constraint + weights.human * terms.human + weights.obstacle * terms.obstacle
