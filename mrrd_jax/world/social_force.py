"""A Helbing-style social-force crowd simulator in JAX (jittable, vmappable).

Each present human i accelerates towards its goal at its desired speed and is pushed
away from other humans, obstacles, the map bounds and (optionally) robots:

  a_i = (v0_i e_i - v_i) / tau
        + sum_j A exp((2 r - d_ij) / B) w(phi_ij) n_ij              (humans)
        + A_o exp((r - sdf(x_i)) / B_o) grad sdf(x_i)              (obstacles)
        + sum_walls A_o exp((r - d_wall) / B_o) n_wall              (map bounds)
        + sum_k A_r exp((r + r_robot - d_ik) / B_r) w(phi_ik) n_ik  (robots; A_r = 0 ignores them)

with w(phi) = lambda + (1 - lambda) (1 + cos phi) / 2 (people react less to what is behind
them). Integration is semi-implicit Euler with `substeps` sub-steps per dt and the speed
clipped to `max_speed`; positions are clipped to the map bounds shrunk by the human radius.
A human within `goal_radius` of its goal draws a new goal uniformly inside the bounds and
clear of obstacles. Absent (padding) slots never move and exert no force.

References: D. Helbing, P. Molnar, "Social force model for pedestrian dynamics", Phys. Rev.
E 51 (1995); D. Helbing, I. Farkas, T. Vicsek, "Simulating dynamical features of escape
panic", Nature 407 (2000).
"""

from __future__ import annotations

import functools

import flax
import jax
import jax.numpy as jnp

from mrrd_jax.config import WorldConfig
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.maps import Map, sdf


@flax.struct.dataclass
class SocialForceParams:
    """Model constants (accelerations per unit mass)."""

    desired_speed: float = 1.3  # m/s, mean preferred walking speed v0
    speed_std: float = 0.15  # m/s, spread of v0 between humans (clipped to [0.5, max_speed])
    relaxation_time: float = 0.5  # s, tau
    human_strength: float = 8.0  # m/s^2, A, human-human repulsion at contact
    human_range: float = 0.25  # m, B, human-human repulsion decay length
    anisotropy: float = 0.5  # lambda in [0, 1], weight of interactions from behind
    human_radius: float = WorldConfig.human_radius  # m, r
    obstacle_strength: float = 20.0  # m/s^2, A_o, obstacle and wall repulsion at contact
    obstacle_range: float = 0.1  # m, B_o
    robot_strength: float = 0.0  # m/s^2, A_r; 0 = humans ignore robots
    robot_range: float = 0.3  # m, B_r
    robot_radius: float = WorldConfig.robot_radius  # m
    max_speed: float = 2.0  # m/s
    dt: float = WorldConfig.dt  # s, one simulator step (= the crowd grid)
    goal_radius: float = 0.5  # m, a goal this close is reached and replaced
    goal_margin: float = 1.0  # m, new goals lie at least this far inside the bounds
    goal_clearance: float = 0.5  # m, extra obstacle clearance of new goals beyond r
    substeps: int = flax.struct.field(pytree_node=False, default=4)  # integration sub-steps per dt
    candidates: int = flax.struct.field(pytree_node=False, default=32)  # random draws per placement


@flax.struct.dataclass
class SocialForceState:
    """Simulator state for M human slots."""

    pos: jax.Array  # (M, 2) m
    vel: jax.Array  # (M, 2) m/s
    goal: jax.Array  # (M, 2) m
    desired_speed: jax.Array  # (M,) m/s
    present: jax.Array  # (M,) bool, slot holds a human
    key: jax.Array  # PRNG key for goal re-draws


def _safe_norm(v: jax.Array, eps: float = 1e-12) -> jax.Array:
    """|v| over the last axis with a finite gradient at v = 0."""
    return jnp.sqrt(jnp.sum(v * v, axis=-1) + eps)


def _bounds(m: Map) -> tuple[jax.Array, jax.Array]:
    b = jnp.asarray(m.bounds, jnp.float32)
    return b[:2], b[2:]


def _uniform_in_bounds(key: jax.Array, shape: tuple, m: Map, margin: float | jax.Array) -> jax.Array:
    lo, hi = _bounds(m)
    return jax.random.uniform(key, shape + (2,), minval=lo + margin, maxval=hi - margin)


def _first_or_best(score: jax.Array) -> jax.Array:
    """Index of the first candidate with score >= 0, else of the best one (score (K,))."""
    return jnp.argmax(jnp.minimum(score, 0.0))


def _draw_goals(key: jax.Array, n: int, m: Map, params: SocialForceParams) -> jax.Array:
    """(n, 2) goals inside the bounds (goal_margin) with obstacle clearance r + goal_clearance,
    each the first acceptable of `candidates` draws (the clearest one if none is)."""
    cand = _uniform_in_bounds(key, (n, params.candidates), m, params.goal_margin)
    need = params.human_radius + params.goal_clearance
    score = sdf(m, cand) - need  # (n, K)
    pick = jax.vmap(_first_or_best)(score)
    return jnp.take_along_axis(cand, pick[:, None, None], axis=1)[:, 0]


def init_social_force(
    key: jax.Array,
    n_humans: int | jax.Array,
    capacity: int,
    m: Map,
    params: SocialForceParams = SocialForceParams(),
    min_spacing: float = 1.0,
) -> SocialForceState:
    """Random initial crowd: `n_humans` of `capacity` slots present (may be traced).

    Humans are placed one slot after another (a fixed-length scan); each takes the first of
    `params.candidates` uniform draws inside the bounds (margin 0.5 m) that keeps an
    obstacle clearance of human_radius and centre distance >= min_spacing (m) to the
    humans already placed; when no draw qualifies (an over-full map), the draw with the
    largest margin is used. Padding slots are placed too (finite positions) but are absent.
    Initial velocity: desired speed towards the goal.
    """
    if isinstance(n_humans, int) and not 0 <= n_humans <= capacity:
        raise ValueError(f"init_social_force: n_humans={n_humans} must lie in [0, capacity={capacity}]")
    k_pos, k_goal, k_speed, k_state = jax.random.split(key, 4)
    present = jnp.arange(capacity) < n_humans
    cands = _uniform_in_bounds(k_pos, (capacity, params.candidates), m, 0.5)  # (M, K, 2)
    clear = sdf(m, cands) - params.human_radius  # (M, K)

    def place(carry, inputs):
        placed, placed_mask = carry
        cand, clear_i, i = inputs
        gap = _safe_norm(cand[:, None, :] - placed[None, :, :])  # (K, M)
        gap = jnp.where(placed_mask[None, :], gap, jnp.inf)
        score = jnp.minimum(clear_i, jnp.min(gap, axis=1) - min_spacing)
        p = cand[_first_or_best(score)]
        placed = placed.at[i].set(p)
        placed_mask = placed_mask.at[i].set(present[i])
        return (placed, placed_mask), p

    init = (jnp.zeros((capacity, 2), jnp.float32), jnp.zeros((capacity,), bool))
    _, pos = jax.lax.scan(place, init, (cands, clear, jnp.arange(capacity)))
    goal = _draw_goals(k_goal, capacity, m, params)
    v0 = params.desired_speed + params.speed_std * jax.random.normal(k_speed, (capacity,))
    v0 = jnp.clip(v0, 0.5, params.max_speed)
    to_goal = goal - pos
    vel = v0[:, None] * to_goal / _safe_norm(to_goal)[:, None]
    vel = jnp.where(present[:, None], vel, 0.0)
    return SocialForceState(pos=pos, vel=vel, goal=goal, desired_speed=v0, present=present, key=k_state)


def _view_weight(heading: jax.Array, towards_other: jax.Array, anisotropy) -> jax.Array:
    """w(phi) for unit heading (M,1,2) and unit direction to the other agent (M,X,2)."""
    cos_phi = jnp.sum(heading * towards_other, axis=-1)
    return anisotropy + (1.0 - anisotropy) * 0.5 * (1.0 + cos_phi)


def _pair_repulsion(pos, heading, others, mask, contact, strength, decay, anisotropy):
    """Sum over others of strength exp((contact - d) / decay) w(phi) n; (M, 2).

    pos (M,2), heading (M,2) unit, others (X,2), mask (M,X) bool.
    """
    diff = pos[:, None, :] - others[None, :, :]  # (M, X, 2), from other to me
    dist = _safe_norm(diff)
    normal = diff / dist[..., None]
    w = _view_weight(heading[:, None, :], -normal, anisotropy)
    mag = strength * jnp.exp((contact - dist) / decay) * w
    mag = jnp.where(mask, mag, 0.0)
    return jnp.sum(mag[..., None] * normal, axis=1)


def _obstacle_repulsion(pos: jax.Array, m: Map, params: SocialForceParams) -> jax.Array:
    """Push away from obstacles (along grad sdf) and from the four bounds; (M, 2)."""
    dist, grad = jax.vmap(jax.value_and_grad(lambda p: sdf(m, p)))(pos)
    grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
    r, a, b = params.human_radius, params.obstacle_strength, params.obstacle_range
    force = (a * jnp.exp((r - dist) / b))[:, None] * grad
    lo, hi = _bounds(m)
    force = force + a * jnp.exp((r - (pos - lo)) / b) - a * jnp.exp((r - (hi - pos)) / b)
    return force


def _acceleration(pos, vel, state: SocialForceState, params, m, robots, robot_mask):
    to_goal = state.goal - pos
    e_goal = to_goal / _safe_norm(to_goal)[:, None]
    drive = (state.desired_speed[:, None] * e_goal - vel) / params.relaxation_time
    speed = _safe_norm(vel)
    heading = jnp.where((speed > 1e-3)[:, None], vel / speed[:, None], e_goal)
    n = pos.shape[0]
    pair_mask = state.present[:, None] & state.present[None, :] & ~jnp.eye(n, dtype=bool)
    humans = _pair_repulsion(
        pos, heading, pos, pair_mask, 2.0 * params.human_radius, params.human_strength, params.human_range, params.anisotropy
    )
    robot_pair = state.present[:, None] & robot_mask[None, :]
    robots_f = _pair_repulsion(
        pos,
        heading,
        robots,
        robot_pair,
        params.human_radius + params.robot_radius,
        params.robot_strength,
        params.robot_range,
        params.anisotropy,
    )
    acc = drive + humans + robots_f + _obstacle_repulsion(pos, m, params)
    return jnp.where(state.present[:, None], acc, 0.0)


def _clip_speed(vel: jax.Array, max_speed) -> jax.Array:
    speed = _safe_norm(vel)
    return vel * jnp.minimum(1.0, max_speed / speed)[:, None]


def social_force_step(
    state: SocialForceState,
    params: SocialForceParams,
    m: Map,
    robots: jax.Array,
    robot_mask: jax.Array,
) -> SocialForceState:
    """Advance the crowd by params.dt.

    Args:
      state: current crowd.
      params: model constants.
      m: static obstacles and bounds.
      robots: (N, 2) m, robot centres (held fixed during the step).
      robot_mask: (N,) bool, robots that exist (ignored when robot_strength = 0).

    Returns:
      The next state; absent slots are unchanged.
    """
    robots = jnp.asarray(robots, jnp.float32).reshape(-1, 2)
    robot_mask = jnp.asarray(robot_mask, bool).reshape(-1)
    h = params.dt / params.substeps
    lo, hi = _bounds(m)

    def substep(carry, _):
        pos, vel = carry
        acc = _acceleration(pos, vel, state, params, m, robots, robot_mask)
        vel = _clip_speed(vel + h * acc, params.max_speed)
        new_pos = jnp.clip(pos + h * vel, lo + params.human_radius, hi - params.human_radius)
        vel = jnp.where(state.present[:, None], (new_pos - pos) / h, 0.0)
        return (new_pos, vel), None

    (pos, vel), _ = jax.lax.scan(substep, (state.pos, state.vel), None, length=params.substeps)
    pos = jnp.where(state.present[:, None], pos, state.pos)
    key, k_goal = jax.random.split(state.key)
    reached = state.present & (_safe_norm(state.goal - pos) < params.goal_radius)
    fresh = _draw_goals(k_goal, pos.shape[0], m, params)
    goal = jnp.where(reached[:, None], fresh, state.goal)
    return state.replace(pos=pos, vel=vel, goal=goal, key=key)


@functools.partial(jax.jit, static_argnames=("steps", "capacity"))
def simulate_social_force(
    key: jax.Array,
    n_humans: int | jax.Array,
    steps: int,
    m: Map,
    params: SocialForceParams = SocialForceParams(),
    capacity: int = 24,
) -> Crowd:
    """A precomputed, non-reactive crowd timeline (robots absent), so that perfect
    prediction of it is exact.

    Args:
      key: PRNG key.
      n_humans: humans present (the first n_humans slots); may be traced, e.g. under vmap.
      steps: T, number of recorded steps (the first is the initial state).
      m: map.
      params: model constants.
      capacity: M, number of slots.

    Returns:
      Crowd with positions (capacity, steps, 2) and present (capacity, steps), constant in
      time (social-force humans never enter or leave).
    """
    state = init_social_force(key, n_humans, capacity, m, params)
    no_robots = jnp.zeros((1, 2), jnp.float32)
    no_mask = jnp.zeros((1,), bool)

    def step(s, _):
        nxt = social_force_step(s, params, m, no_robots, no_mask)
        return nxt, nxt.pos

    _, later = jax.lax.scan(step, state, None, length=steps - 1)
    positions = jnp.concatenate([state.pos[None], later], axis=0)  # (T, M, 2)
    present = jnp.broadcast_to(state.present[:, None], (capacity, steps))
    return Crowd(positions=jnp.swapaxes(positions, 0, 1), present=present)


# robots push reactive humans as hard as humans push each other
REACTIVE_ROBOT_STRENGTH = SocialForceParams.human_strength  # m/s^2


@flax.struct.dataclass
class ReactiveCrowd:
    """A social-force crowd simulated inside the rollout: the humans react to where the robots
    actually are (``params.robot_strength > 0``), step by step (:mod:`mrrd_jax.rolling`)."""

    state: SocialForceState  # the M slots at the trial's first step
    params: SocialForceParams  # model constants, robot repulsion included


def reactive_params(params: SocialForceParams = SocialForceParams()) -> SocialForceParams:
    """``params`` with the robots' repulsion switched on (REACTIVE_ROBOT_STRENGTH) if it is off."""
    if float(params.robot_strength) > 0.0:
        return params
    return params.replace(robot_strength=REACTIVE_ROBOT_STRENGTH)


def forecast_social_force(state: SocialForceState, params: SocialForceParams, m: Map, robots: jax.Array,
                          robot_mask: jax.Array, horizon: int) -> tuple[jax.Array, jax.Array]:
    """The crowd's next ``horizon`` positions (M, H, 2) m and presence (M, H) (index 0 = now), simulated
    from ``state`` with the robots held at ``robots`` (N, 2): the best prediction of a reactive crowd
    when the robots' own future is what is being planned."""
    def step(s, _):
        nxt = social_force_step(s, params, m, robots, robot_mask)
        return nxt, nxt.pos

    _, later = jax.lax.scan(step, state, None, length=horizon - 1)
    positions = jnp.concatenate([state.pos[None], later], axis=0)
    return jnp.swapaxes(positions, 0, 1), jnp.broadcast_to(state.present[:, None], (state.present.shape[0], horizon))
