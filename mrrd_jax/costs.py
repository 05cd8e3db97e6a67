"""Guidance costs for one robot path, as pure jnp functions.

Every cost takes ONE path (H, 2) in metres and returns a scalar; callers vmap over robots and
samples. All are differentiable with finite (NaN-free) gradients everywhere, including at zero
distance, thanks to `safe_norm` (whose gradient is 0 at the origin).

The sampler differentiates `total_cost` once:

    w, p = GuidanceWeights.from_config(sampler), CostParams.from_config(sampler, world)
    grad = jax.grad(total_cost)(path, centres=..., times=..., constraint_mask=...,
                                humans=..., human_mask=..., world_map=..., weights=w, params=p)
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mrrd_jax.world.maps import Map, safe_norm, sdf

__all__ = [
    "CostParams",
    "CostTerms",
    "GuidanceWeights",
    "constraint_cost",
    "cost_terms",
    "human_cost",
    "obstacle_cost",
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
