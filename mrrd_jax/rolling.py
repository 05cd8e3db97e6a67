"""Rolling-horizon execution (paper Algorithm 1): predict humans, plan a segment, execute K steps.

One horizon is two pure functions around the planning call, :func:`begin_horizon` (advance the
key, predict the humans, build the :class:`mrrd_jax.segment.SegmentState`) and
:func:`end_horizon` (execute K steps, record the horizon). Both drivers run exactly these:

* :func:`make_rollout` -- ``rollout(key, scenario) -> Rollout``, pure and jittable:
  ``lax.scan`` over at most ``WorldConfig.max_iterations`` horizons with a pure planner
  ``plan_fn(key, state) -> SegmentPlan`` (e.g. :func:`mrrd_jax.segment.make_compiled_planner`);
  :func:`make_rollout_batch` vmaps it over trials and can shard the trial axis over every
  local device.
* :func:`rollout_host` -- the same horizons from a Python loop (both pieces jitted once), with
  any planner of the same signature ``plan(key, state)`` (e.g. ``plan_segment``), timing every
  planning call: a compiled rollout cannot time its own horizons. Evaluation uses it for T_P
  and the histogram; the vmapped rollout is for throughput.

The public entry points :func:`rollout` and :func:`rollout_batch` (also ``mrrd_jax.rolling``
and ``mrrd_jax.rollout_batch``) wrap both with a planner and a plan configuration.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mrrd_jax.collisions import pairwise_min_distance, robot_human_collision
from mrrd_jax.config import PlanConfig, SafetyConfig, WorldConfig
from mrrd_jax.safety import Observation, observe_crowd, safe_step
from mrrd_jax.segment import (SegmentState, check_plan_config, continuation, default_planner, make_compiled_planner,
                              plan_segment)
from mrrd_jax.status import STATUS_AT_GOAL, STATUS_OK
from mrrd_jax.status import at_goal as within_goal
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.predictors import get_predictor
from mrrd_jax.world.scenarios import Scenario
from mrrd_jax.world.social_force import forecast_social_force, social_force_step


@struct.dataclass
class Carry:
    """Robot state between horizons."""

    position: jax.Array  # (N, 2) m
    velocity: jax.Array  # (N, 2) m/s, over the last executed step
    arrived: jax.Array  # (N,) bool, within goal tolerance (robot stopped)
    arrival_step: jax.Array  # (N,) int32, first step index within tolerance; -1 if not yet
    key: jax.Array  # PRNG key for the next horizon
    crowd_state: object = None  # SocialForceState of a reactive crowd (Scenario.reactive), else None
    crowd_track: object = None  # Crowd (M, S) of a reactive crowd: its positions so far (later steps hold the last)
    prior_path: jax.Array | None = None  # (N, H, 2) m, the warm start of the next segment (segment.continuation)
    prior_mask: jax.Array | None = None  # (N,) bool, robot has one (False before the first plan)


@struct.dataclass
class HorizonRecord:
    """What one horizon produced (stacked over horizons by the scan: leading axis I)."""

    executed: jax.Array  # (K, N, 2) m, positions at the K executed steps
    planned: jax.Array  # (N, H, 2) m, the planned segment
    status: jax.Array  # (N,) int32, SegmentPlan status per robot
    expansions: jax.Array  # () int32, search expansions
    solved: jax.Array  # () bool, collision-free among robots
    planned_flag: jax.Array  # () bool, the planner ran (False once every robot had arrived)
    adjusted: jax.Array  # (K, N) bool, the safety layer changed that step (all False without it)


@struct.dataclass
class Rollout:
    """One executed trial (or a batch with a leading trial axis)."""

    positions: jax.Array  # (N, I*K + 1, 2) m, executed robot positions every dt, index 0 = start
    arrived: jax.Array  # (N,) bool, robot ended within the goal tolerance
    arrival_step: jax.Array  # (N,) int32, first step within tolerance (-1: never)
    planned: jax.Array  # (I, N, H, 2) m, planned segments
    status: jax.Array  # (I, N) int32
    expansions: jax.Array  # (I,) int32
    solved: jax.Array  # (I,) bool
    planned_flag: jax.Array  # (I,) bool
    human_positions: jax.Array  # (M, I*K + 1, 2) m, humans over the executed steps
    human_present: jax.Array  # (M, I*K + 1) bool
    adjusted: jax.Array | None = None  # (N, I*K) bool, the safety layer changed step t -> t+1 (None: not recorded)


PlanFn = Callable[[jax.Array, object], object]


def initial_carry(scenario: Scenario, key: jax.Array, world: WorldConfig) -> Carry:
    at_goal = within_goal(scenario.starts, scenario.goals, world.goal_tolerance) & scenario.robot_mask
    n = scenario.starts.shape[0]
    state = track = None
    if scenario.reactive is not None:
        state = scenario.reactive.state
        m, steps = scenario.crowd.capacity, scenario.crowd.steps
        track = Crowd(positions=jnp.broadcast_to(state.pos[:, None], (m, steps, 2)),
                      present=jnp.broadcast_to(state.present[:, None], (m, steps)))
    return Carry(
        position=scenario.starts,
        velocity=jnp.zeros_like(scenario.starts),
        arrived=at_goal | ~scenario.robot_mask,
        arrival_step=jnp.where(at_goal, 0, -1).astype(jnp.int32),
        key=key,
        crowd_state=state,
        crowd_track=track,
        prior_path=jnp.broadcast_to(scenario.starts[:, None], (n, world.horizon, 2)),
        prior_mask=jnp.zeros((n,), bool),  # the first horizon starts from rest, with no prior
    )


def predict_humans(carry: Carry, scenario: Scenario, t0, world: WorldConfig, predictor: str):
    """The humans' next H positions (M, H, 2) and presence (M, H) from step ``t0``.

    A replayed or precomputed crowd: the predictor on the scenario's timeline. A reactive crowd
    (``Scenario.reactive``): "perfect" simulates it forward from its current state with the robots
    held where they are (:func:`mrrd_jax.world.social_force.forecast_social_force`: the crowd's
    model is known exactly, the robots' future is what is being planned); any other predictor
    runs on the positions recorded so far.
    """
    if scenario.reactive is None:
        return get_predictor(predictor)(scenario.crowd, t0, world.horizon)
    if predictor == "perfect":
        return forecast_social_force(carry.crowd_state, scenario.reactive.params, scenario.map, carry.position,
                                     scenario.robot_mask, world.horizon)
    return get_predictor(predictor)(carry.crowd_track, t0, world.horizon)


def segment_inputs(carry: Carry, scenario: Scenario, iteration, world: WorldConfig, predictor: str):
    """SegmentState for horizon ``iteration`` (humans predicted from step iteration * K)."""
    t0 = iteration * world.execute
    humans, present = predict_humans(carry, scenario, t0, world, predictor)
    return SegmentState(
        positions=carry.position,
        velocities=carry.velocity,
        goals=scenario.goals,
        robot_mask=scenario.robot_mask,
        humans=humans,
        human_mask=present,
        world_map=scenario.map,
        prior_path=carry.prior_path,
        prior_mask=carry.prior_mask,
    )


def execute(carry: Carry, paths: jax.Array, goals: jax.Array, iteration, world: WorldConfig,
            humans: jax.Array | None = None, human_mask: jax.Array | None = None,
            robot_mask: jax.Array | None = None, *, safety: SafetyConfig | None = None,
            scene=None) -> tuple[Carry, jax.Array, jax.Array]:
    """Execute the first K steps of ``paths`` (N, H, 2); robots stop once within tolerance.

    Returns (carry, executed (K, N, 2) m, adjusted (K, N) bool). ``scene`` = (crowd, map, reactive)
    of the trial (``Scenario.crowd``, ``.map``, ``.reactive``). With ``safety`` (a
    :class:`SafetyConfig` with ``max_speed`` resolved, see :func:`resolved_safety`), every step
    goes through :func:`mrrd_jax.safety.safe_step` with the humans observed at that step, and the
    carry holds where the robots actually are, with the velocity they actually had; ``adjusted``
    marks the steps the layer changed. Without it the nominal steps are executed as they are
    (adjusted all False). A reactive crowd (``reactive`` set, ``carry.crowd_state`` its state) is
    advanced one step per executed step, the humans pushed by the robots' positions at that step.

    With the predicted ``humans`` (M, H, 2) / ``human_mask`` (M, H), a robot only stops early at
    its goal when holding there is predicted collision-free over the whole horizon H (or its
    plan's first K steps are not either): stopping deviates from the checked plan and a human
    may be walking through. Nor does it stop where the stopped trajectory would come within the
    robot-robot distance of another robot (whose plan assumed this one moves on); it follows
    its plan instead.
    """
    k = world.execute
    steps = jnp.swapaxes(paths[:, 1 : k + 1], 0, 1)  # (K, N, 2)
    close = within_goal(steps, goals[None], world.goal_tolerance)  # (K, N)
    reached = jnp.cumsum(close, axis=0) > 0  # (K, N) arrived at or before this step
    first = jnp.argmax(close, axis=0)  # (N,) first close step (0 if none)
    stop_pos = steps[first, jnp.arange(steps.shape[1])]  # (N, 2)
    held = jnp.where(reached[..., None], stop_pos[None], steps)
    stops = jnp.any(reached, axis=0)  # (N,) the executed trajectory ends held at stop_pos
    if humans is not None:

        def hits(traj):  # (T, N, 2) -> (N,) bool, with the current position as step 0
            full = jnp.concatenate([carry.position[None], traj], axis=0)
            t = min(full.shape[0], humans.shape[1])
            return jax.vmap(lambda p: robot_human_collision(
                p[:t], humans[:, :t], human_mask[:, :t], world.robot_human_distance, world.substeps))(
                jnp.swapaxes(full, 0, 1))

        # a stopped robot stays put after these K steps too: check the hold over the whole
        # predicted horizon, or a human arriving just after step K walks into it before it can react
        rest = max(humans.shape[1] - 1 - k, 0)
        held_long = jnp.concatenate([held, jnp.repeat(held[-1:], rest, axis=0)], axis=0)
        keep_going = hits(held_long) & ~hits(steps)
        held = jnp.where(keep_going[None, :, None], steps, held)
        stops = stops & ~keep_going
    # the same for the other robots: their plans assumed this robot keeps moving, so a robot only
    # stops early if its stopped trajectory stays clear of every other robot's executed one
    tentative = jnp.where(carry.arrived[None, :, None], steps, held)  # (K, N, 2)
    full = jnp.concatenate([carry.position[None], tentative], axis=0)  # (K+1, N, 2)
    real = jnp.ones(full.shape[1], bool) if robot_mask is None else robot_mask
    pair = pairwise_min_distance(jnp.swapaxes(full, 0, 1), real, world.substeps)
    blocked = jnp.any(pair < world.robot_robot_distance, axis=1)
    stopping = jnp.any(reached, axis=0) & ~carry.arrived
    held = jnp.where((blocked & stopping)[None, :, None], steps, held)
    stops = stops & ~(blocked & stopping)
    # robots that arrived earlier follow their plan as is: it holds them at the goal, or steps
    # them aside from a human who would walk into them (see the sampler's at_goal rule)
    already = carry.arrived[None, :, None]
    executed = jnp.where(already, steps, held)  # (K, N, 2)
    crowd, world_map, reactive = (tuple(scene or ()) + (None, None, None))[:3]
    if safety is not None:
        return _execute_safely(carry, executed, goals, iteration, world, real, safety, crowd, world_map, reactive)
    if reactive is not None:
        carry = _advance_crowd(carry, jnp.concatenate([carry.position[None], executed[:-1]]), iteration, world, real,
                               world_map, reactive)
    newly = ~carry.arrived & reached[-1]
    step_index = iteration * k + 1 + first
    arrival_step = jnp.where(newly, step_index, carry.arrival_step).astype(jnp.int32)
    previous = executed[-2] if k > 1 else carry.position  # position one step before the last
    velocity = (executed[-1] - previous) / world.dt
    new = Carry(
        position=executed[-1],
        velocity=jnp.where((newly & stops)[:, None], 0.0, velocity),  # a robot that kept going keeps its speed
        arrived=carry.arrived | reached[-1],
        arrival_step=arrival_step,
        key=carry.key,
        crowd_state=carry.crowd_state,
        crowd_track=carry.crowd_track,
        prior_path=carry.prior_path,
        prior_mask=carry.prior_mask,
    )
    return new, executed, jnp.zeros(executed.shape[:2], bool)


def _record_crowd(track, positions: jax.Array, iteration, k: int):
    """``track`` (Crowd (M, S)) with positions (K, M, 2) written at steps iteration * K + 1 .. + K;
    every later step holds the last of them (so a predictor reading the track never sees stale
    starting positions)."""
    steps = track.positions.shape[1]
    first = iteration * k + 1
    index = jnp.arange(steps)
    offset = jnp.clip(index - first, 0, k - 1)
    later = index >= first
    values = jnp.swapaxes(positions, 0, 1)[:, offset]  # (M, S, 2)
    return track.replace(positions=jnp.where(later[None, :, None], values, track.positions))


def _advance_crowd(carry: Carry, robots: jax.Array, iteration, world: WorldConfig, robot_mask, world_map, reactive):
    """Step a reactive crowd K times, pushed by the robots at robots (K, N, 2) (their position at the
    start of each step); returns the carry with the new crowd state and track."""
    def step(state, here):
        nxt = social_force_step(state, reactive.params, world_map, here, robot_mask)
        return nxt, nxt.pos

    state, positions = jax.lax.scan(step, carry.crowd_state, robots)
    return carry.replace(crowd_state=state, crowd_track=_record_crowd(carry.crowd_track, positions, iteration,
                                                                       world.execute))


def _execute_safely(carry: Carry, nominal: jax.Array, goals: jax.Array, iteration, world: WorldConfig,
                    robot_mask: jax.Array, safety: SafetyConfig, crowd, world_map, reactive):
    """Run the nominal steps (K, N, 2) through the safety layer, one observed step at a time."""
    k, dt = world.execute, world.dt
    planned_now = jnp.concatenate([carry.position[None], nominal[:-1]], axis=0)  # (K, N, 2) the plan at each step

    def step(state, inputs):
        position, velocity, humans = state
        target, here, t = inputs
        if safety.return_time is not None:  # the plan's step, plus a gentle return from where the layer put it
            off = jnp.any(position != here, axis=-1, keepdims=True)  # on the plan: its next position, exactly
            target = jnp.where(off, position + (target - here) + (dt / safety.return_time) * (here - position),
                               target)
        if reactive is None:
            seen = observe_crowd(crowd.positions, crowd.present, iteration * k + t, dt)
        else:  # what the simulated humans are doing now
            seen = Observation(positions=humans.pos, velocities=humans.vel, present=humans.present)
        nxt, _ = safe_step(position, velocity, target, robot_mask, seen, world_map, safety, world, safety.max_speed)
        if reactive is not None:  # the humans take the same step, pushed by the robots where they are now
            humans = social_force_step(humans, reactive.params, world_map, position, robot_mask)
        walked = None if reactive is None else humans.pos
        return (nxt, (nxt - position) / dt, humans), (nxt, jnp.any(nxt != target, axis=-1), walked)

    (position, velocity, humans), (executed, adjusted, walked) = jax.lax.scan(
        step, (carry.position, carry.velocity, carry.crowd_state), (nominal, planned_now, jnp.arange(k)))
    if reactive is not None:
        carry = carry.replace(crowd_state=humans, crowd_track=_record_crowd(carry.crowd_track, walked, iteration, k))
    close = within_goal(executed, goals[None], world.goal_tolerance)  # (K, N), where the robots really are
    reached = jnp.any(close, axis=0)
    newly = ~carry.arrived & reached
    arrival_step = jnp.where(newly, iteration * k + 1 + jnp.argmax(close, axis=0), carry.arrival_step)
    new = carry.replace(position=position, velocity=velocity, arrived=carry.arrived | reached,
                        arrival_step=arrival_step.astype(jnp.int32))
    return new, executed, adjusted & robot_mask[None]


def resolved_safety(config: PlanConfig) -> SafetyConfig | None:
    """The safety layer an execution under ``config`` runs: None when disabled, else its
    :class:`SafetyConfig` with ``max_speed`` resolved (None: ``config.sampler.speed_limit``)."""
    safety = config.safety
    if not safety.enabled:
        return None
    if safety.max_speed is None:
        safety = dataclasses.replace(safety, max_speed=float(config.sampler.speed_limit))
    return safety


def _human_track(crowd: Crowd, length: int) -> tuple[jax.Array, jax.Array]:
    pos = crowd.positions[:, :length]
    pres = crowd.present[:, :length]
    pad = length - pos.shape[1]
    if pad > 0:  # timeline shorter than the rollout: humans absent past its end
        pos = jnp.concatenate([pos, jnp.repeat(pos[:, -1:], pad, axis=1)], axis=1)
        pres = jnp.concatenate([pres, jnp.zeros((pres.shape[0], pad), bool)], axis=1)
    return pos, pres


def _assemble(scenario: Scenario, carry: Carry, records: HorizonRecord, world: WorldConfig) -> Rollout:
    iters, k = records.executed.shape[0], world.execute
    executed = records.executed.reshape((iters * k,) + records.executed.shape[2:])  # (I*K, N, 2)
    positions = jnp.concatenate([scenario.starts[None], executed], axis=0)
    hpos, hpres = _human_track(scenario.crowd if carry.crowd_track is None else carry.crowd_track, iters * k + 1)
    return Rollout(
        positions=jnp.swapaxes(positions, 0, 1),
        arrived=carry.arrived & scenario.robot_mask,
        arrival_step=carry.arrival_step,
        planned=records.planned,
        status=records.status,
        expansions=records.expansions,
        solved=records.solved,
        planned_flag=records.planned_flag,
        human_positions=hpos,
        human_present=hpres,
        adjusted=jnp.swapaxes(records.adjusted.reshape((iters * k,) + records.adjusted.shape[2:]), 0, 1),
    )


def held_plan(state, horizon: int):
    """What a horizon records when nothing is planned (every robot has arrived).

    (paths (N, H, 2): every robot at its position, status (N,) STATUS_AT_GOAL, expansions () 0,
    solved () True).
    """
    n = state.positions.shape[0]
    return (jnp.broadcast_to(state.positions[:, None], (n, horizon, 2)), jnp.full((n,), STATUS_AT_GOAL, jnp.int32),
            jnp.zeros((), jnp.int32), jnp.ones((), bool))


def returning_plan(state, horizon: int, world: WorldConfig, speed: float):
    """:func:`held_plan` under the safety layer: every robot walks back to its goal at ``speed`` m/s
    (a robot the layer stepped aside for a human comes back; one at its goal stays there)."""
    paths, status, expansions, solved = held_plan(state, horizon)
    offset = state.goals - state.positions  # (N, 2)
    dist = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
    travel = jnp.minimum(speed * world.dt * jnp.arange(horizon, dtype=paths.dtype)[None, :], dist[:, None])  # (N, H)
    unit = offset / jnp.maximum(dist, 1e-9)[:, None]
    return paths + travel[..., None] * unit[:, None, :], status, expansions, solved


def plan_outputs(plan, dtype):
    """(paths, status, expansions, solved) of a SegmentPlan, with the dtypes the records hold."""
    return (plan.paths.astype(dtype), plan.status.astype(jnp.int32), jnp.asarray(plan.expansions, jnp.int32),
            jnp.asarray(plan.solved, bool))


def begin_horizon(carry: Carry, scenario: Scenario, iteration, world: WorldConfig, predictor: str):
    """Start horizon ``iteration``: ``(carry, plan_key, state, all_done)`` (pure).

    The carry's key is split into the next carry key and this horizon's planning key; state is
    the segment's input (humans predicted from step iteration * K); all_done: () bool, every
    robot has arrived (nothing to plan).
    """
    key, sub = jax.random.split(carry.key)
    carry = carry.replace(key=key)
    state = segment_inputs(carry, scenario, iteration, world, predictor)
    return carry, sub, state, jnp.all(carry.arrived)


def end_horizon(carry: Carry, scenario: Scenario, state, iteration, outputs, ran, world: WorldConfig,
                safety: SafetyConfig | None = None):
    """Execute the plan ``outputs`` = (paths, status, expansions, solved): ``(carry, HorizonRecord)`` (pure).

    ran: () bool, the planner ran this horizon (False: ``outputs`` is :func:`held_plan`, or
    :func:`returning_plan` under the safety layer); safety: see :func:`execute`.
    """
    paths, status, expansions, solved = outputs
    nominal = paths
    if world.join_blend > 0:
        moving_on = blended_robots(carry.prior_mask, status, carry.arrived)
        nominal = blend_join(paths, carry.velocity, moving_on, world.join_blend, world.dt)
    new, executed, adjusted = execute(carry, nominal, state.goals, iteration, world, state.humans, state.human_mask,
                                      scenario.robot_mask, safety=safety,
                                      scene=(scenario.crowd, scenario.map, scenario.reactive))
    prior, has_prior = continuation(paths, status, new.position, world.execute)
    new = new.replace(prior_path=prior.astype(new.position.dtype), prior_mask=has_prior & jnp.asarray(ran, bool))
    rec = HorizonRecord(executed=executed, planned=paths, status=status, expansions=expansions, solved=solved,
                        planned_flag=jnp.asarray(ran, bool), adjusted=adjusted)
    return new, rec


def blended_robots(prior_mask: jax.Array, status: jax.Array, arrived: jax.Array) -> jax.Array:
    """(N,) bool: the robots whose join :func:`blend_join` smooths: moving on from a followed plan
    (prior_mask (N,) bool, the last horizon gave a plan to continue) onto a new followed one (status
    (N,) int32 is STATUS_OK), not arrived (arrived (N,) bool). The first segment from rest, a held or
    least-bad plan, a parked robot and a padding slot (STATUS_INACTIVE, arrived) keep their plan."""
    return prior_mask & (status == STATUS_OK) & ~arrived


def blend_join(paths: jax.Array, velocity: jax.Array, mask: jax.Array, steps: int, dt: float) -> jax.Array:
    """The plan a robot executes when the join is smoothed: (N, H, 2) m.

    paths (N, H, 2) m: the new plan, starting where the robot is; velocity (N, 2) m/s: the
    robot's velocity over its last executed step; mask (N,) bool: the robots smoothed (others
    keep ``paths``). Waypoints 1 .. steps - 1 are replaced by the cubic Hermite curve from the
    robot's position and velocity to the plan's waypoint ``steps`` and its velocity there (the
    centred difference), so the robot turns into the new plan over ``steps`` waypoints without
    the velocity jump at its first step; from waypoint ``steps`` on it follows the plan exactly
    (with steps <= K the next segment's warm start, the rest of this plan, is unchanged).

    The curve is not collision-checked: it leaves the plan by up to about 0.15 steps dt |v| where
    the plan turns back (0.23 m at 1 m/s, steps 8) and can be faster than it (PlanConfig runs it
    only with the safety layer, which checks every executed step)."""
    if isinstance(steps, bool) or not isinstance(steps, int) or not 2 <= steps <= paths.shape[1] - 2:
        raise ValueError(f"blend_join: steps must be an int in 2 .. H - 2 = {paths.shape[1] - 2}, got {steps!r}")
    span = steps * dt  # s
    end = paths[:, steps]  # (N, 2)
    end_velocity = (paths[:, steps + 1] - paths[:, steps - 1]) / (2.0 * dt)  # (N, 2)
    s = jnp.arange(paths.shape[1], dtype=paths.dtype) / steps  # (H,)
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    curve = (h00[None, :, None] * paths[:, :1] + h10[None, :, None] * span * velocity[:, None]
             + h01[None, :, None] * end[:, None] + h11[None, :, None] * span * end_velocity[:, None])
    inside = (jnp.arange(paths.shape[1]) < steps)[None, :, None]
    return jnp.where(mask[:, None, None] & inside, curve, paths)


def idle_plan(state, world: WorldConfig, safety: SafetyConfig | None):
    """What a horizon executes when nothing is planned: :func:`held_plan`, or :func:`returning_plan`
    under the safety layer."""
    if safety is None:
        return held_plan(state, world.horizon)
    return returning_plan(state, world.horizon, world, safety.return_speed)


def _plan_unless_done(plan_fn: PlanFn, key: jax.Array, state, done: jax.Array, world: WorldConfig,
                      safety: SafetyConfig | None = None):
    """:func:`plan_outputs` of ``plan_fn``, or :func:`held_plan` when ``done``.

    The planner runs in a ``lax.while_loop`` of at most one iteration rather than a ``lax.cond``:
    under ``vmap`` a cond with a batched predicate becomes a select whose batching rule
    broadcasts every operand, including the model weights closed over by ``plan_fn``, to the
    trial axis (one copy of the weights per trial, every convolution turned into a grouped
    convolution, which XLA's SPMD partitioner also fails to shard). A while_loop batches only
    its carry and leaves closed-over constants unbatched; unbatched, it still skips the
    planner once every robot has arrived.
    """
    held = idle_plan(state, world, safety)

    def body(carry):
        return (jnp.ones((), bool), plan_outputs(plan_fn(key, state), held[0].dtype))

    _, out = jax.lax.while_loop(lambda carry: ~carry[0], body, (jnp.asarray(done, bool), held))
    return out


def make_rollout(plan_fn: PlanFn, world: WorldConfig = WorldConfig(), predictor: str = "perfect",
                 safety: SafetyConfig | None = None):
    """rollout(key, scenario) -> Rollout, pure and jittable; ``plan_fn(key, state) -> SegmentPlan``.

    safety: the reactive layer at every executed step (:func:`resolved_safety`; None: off).
    """
    get_predictor(predictor)  # validate the name now, not inside jit

    def rollout(key: jax.Array, scenario: Scenario) -> Rollout:
        def horizon(carry: Carry, iteration):
            carry, sub, state, all_done = begin_horizon(carry, scenario, iteration, world, predictor)
            outputs = _plan_unless_done(plan_fn, sub, state, all_done, world, safety)
            return end_horizon(carry, scenario, state, iteration, outputs, ~all_done, world, safety)

        carry = initial_carry(scenario, key, world)
        carry, records = jax.lax.scan(horizon, carry, jnp.arange(world.max_iterations))
        return _assemble(scenario, carry, records, world)

    return rollout


def make_rollout_batch(plan_fn: PlanFn, world: WorldConfig = WorldConfig(), predictor: str = "perfect", *,
                       shard: bool = True, safety: SafetyConfig | None = None):
    """rollout_batch(keys (T,), scenarios (leading T)) -> Rollout with leading T, jitted.

    With ``shard`` and more than one local device the trial axis is split over all devices
    (``shard_map`` over a 1-D mesh named "trials": each device runs the vmapped rollout on its
    own trials); T must then be a multiple of the device count (:func:`pad_trials` helps).
    Results equal the unsharded run. On a cluster, call ``jax.distributed.initialize()`` on
    every host first: ``jax.devices()`` then spans all hosts, and building the mesh from
    ``jax.devices()`` instead of ``jax.local_devices()`` shards trials across hosts (each
    host feeds its slice, e.g. with ``jax.make_array_from_process_local_data``).
    """
    batched = jax.vmap(make_rollout(plan_fn, world, predictor, safety))
    devices = jax.local_devices()
    if not shard or len(devices) == 1:
        return jax.jit(batched)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("trials",))
    spec = jax.sharding.PartitionSpec("trials")
    # shard_map, not jit with in_shardings: every device runs the vmapped rollout on its own
    # trials (no communication), so XLA never has to partition the model's convolutions
    # (its SPMD partitioner rejects some batched convolutions, e.g. grouped ones)
    jitted = jax.jit(shard_trials(batched, mesh, spec))

    def run(keys, scenarios):
        t = keys.shape[0]
        if t % len(devices):
            raise ValueError(f"{t} trials do not split over {len(devices)} devices; pad with pad_trials()")
        return jitted(keys, scenarios)

    return run


def shard_trials(fn, mesh, spec):
    """``fn(keys, scenarios)`` run per device on its block of the trial axis (``jax.shard_map`` on current
    JAX; the experimental spelling on older releases, e.g. Colab's)."""
    if hasattr(jax, "shard_map"):
        return jax.shard_map(fn, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_vma=False)
    from jax.experimental.shard_map import shard_map

    return shard_map(fn, mesh=mesh, in_specs=(spec, spec), out_specs=spec, check_rep=False)


def pad_trials(keys: jax.Array, scenarios: Scenario, multiple: int):
    """Repeat the last trial so the trial count is a multiple of ``multiple``; returns (keys, scenarios, T)."""
    t = keys.shape[0]
    pad = (-t) % multiple
    if pad == 0:
        return keys, scenarios, t
    rep = lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)], axis=0)
    return rep(keys), jax.tree.map(rep, scenarios), t


def first_state(scenario: Scenario, key: jax.Array, world: WorldConfig = WorldConfig(), predictor: str = "perfect"):
    """The SegmentState the first horizon of a trial plans (e.g. to warm up a planner for its shapes)."""
    begin, _, _ = _host_fns(world, predictor, None)
    return begin(initial_carry(scenario, key, world), scenario, 0)[2]


def rollout_host(scenario: Scenario, plan: Callable, key: jax.Array, world: WorldConfig = WorldConfig(),
                 predictor: str = "perfect", progress=None, max_iterations: int | None = None,
                 safety: SafetyConfig | None = None):
    """Python-loop rollout with any planner ``plan(key, state) -> SegmentPlan``, timing each call.

    Runs the same :func:`begin_horizon` / :func:`end_horizon` as :func:`make_rollout` (each
    jitted once per (world, predictor)). Returns (Rollout, planning_times_s (I,) with NaN where
    the planner did not run). ``max_iterations`` stops early (e.g. 1 to compile the per-horizon
    programs; :func:`mrrd_jax.segment.warm_up` also compiles the search step);
    ``progress(iteration)`` is called after every horizon.
    """
    get_predictor(predictor)
    begin, end, idle = _host_fns(world, predictor, safety)
    carry = initial_carry(scenario, key, world)
    iters = world.max_iterations if max_iterations is None else min(max_iterations, world.max_iterations)
    times = np.full(iters, np.nan)
    recs = []
    for it in range(iters):
        carry, sub, state, all_done = begin(carry, scenario, it)
        ran = not bool(all_done)
        if ran:
            t0 = time.perf_counter()
            p = plan(sub, state)
            jax.block_until_ready(p.paths)
            times[it] = time.perf_counter() - t0
            outputs = plan_outputs(p, state.positions.dtype)
        else:
            outputs = idle(state)
        carry, rec = end(carry, scenario, state, it, outputs, ran)
        recs.append(rec)
        if progress is not None:
            progress(it)
    records = jax.tree.map(lambda *xs: jnp.stack(xs), *recs)
    return _assemble(scenario, carry, records, world), times


_HOST_CACHE: dict = {}


def _host_fns(world: WorldConfig, predictor: str, safety: SafetyConfig | None):
    """(begin, end, idle) of one horizon, jitted once per (world, predictor, safety); the horizon count
    does not matter."""
    world = dataclasses.replace(world, max_iterations=WorldConfig.max_iterations)
    key = (world, predictor, get_predictor(predictor), safety)  # the function too: a re-registered name rebuilds
    if key not in _HOST_CACHE:
        begin = jax.jit(lambda c, s, i: begin_horizon(c, s, i, world, predictor))
        end = jax.jit(lambda c, s, st, i, out, ran: end_horizon(c, s, st, i, out, ran, world, safety))
        idle = jax.jit(lambda st: idle_plan(st, world, safety))
        _HOST_CACHE[key] = (begin, end, idle)
    return _HOST_CACHE[key]


# ----------------------------------------------------------------------------------------------
# Public entry points: a planner and a plan configuration in, executed trials out
# ----------------------------------------------------------------------------------------------


def rollout(scenario: Scenario, planner=None, *, key: jax.Array, config: PlanConfig | None = None,
            predictor: str = "perfect", timed: bool = False):
    """One executed trial with MRRD: a :class:`Rollout` (and planning times with ``timed=True``).

    scenario: ONE trial (e.g. ``jax.tree.map(lambda a: a[i], make_scenarios(...))``); planner:
    a :class:`mrrd_jax.planner.Planner` (None: the bundled model); key: PRNG key (required,
    keyword-only); config: :class:`mrrd_jax.config.PlanConfig` (None: defaults); predictor:
    "perfect" | "constant_velocity" | a name added with
    :func:`mrrd_jax.world.predictors.register_predictor`. ``timed=False`` runs the compiled rollout
    (one program, compiled once per shape); ``timed=True`` runs :func:`rollout_host` with ``plan_segment``
    and returns ``(Rollout, planning_times_s (I,))``. Both give the same trajectories.
    """
    config = check_plan_config(config)
    planner = default_planner() if planner is None else planner
    if timed:
        return rollout_host(scenario, lambda k, state: plan_segment(state, planner, key=k, config=config, pad=False), key,
                            config.world, predictor, safety=resolved_safety(config))
    return _compiled_rollout(planner, config, predictor, False)(key, scenario)


def rollout_batch(scenarios: Scenario, planner=None, *, keys: jax.Array, config: PlanConfig | None = None,
                  predictor: str = "perfect", shard: bool = True) -> Rollout:
    """T trials vmapped (and sharded over local devices): a :class:`Rollout` with a leading T axis.

    scenarios: a batch from :func:`mrrd_jax.world.scenarios.make_scenarios`; keys: (T,) PRNG keys
    (required, keyword-only); see :func:`rollout` and :func:`make_rollout_batch`. With several
    devices the batch is padded to a multiple of the device count (:func:`pad_trials`) and the
    padding is cut from the result, so any T works.
    """
    config = check_plan_config(config)
    planner = default_planner() if planner is None else planner
    devices = len(jax.local_devices()) if shard else 1
    keys, padded, count = pad_trials(keys, scenarios, devices)
    out = _compiled_rollout(planner, config, predictor, True, shard)(keys, padded)
    return out if keys.shape[0] == count else jax.tree.map(lambda a: a[:count], out)


_ROLLOUT_CACHE: collections.OrderedDict = collections.OrderedDict()
_ROLLOUT_CACHE_SIZE = 8  # compiled rollouts kept (each holds its planner's weights)


def _compiled_rollout(planner, config: PlanConfig, predictor: str, batched: bool, shard: bool = True):
    """The jitted (batched) rollout for one (planner, config, predictor): built once, reused (LRU of 8)."""
    key = (id(planner), config, predictor, get_predictor(predictor), batched, shard)
    if key in _ROLLOUT_CACHE:
        _ROLLOUT_CACHE.move_to_end(key)
    else:
        plan_fn = make_compiled_planner(planner, config)
        safety = resolved_safety(config)
        fn = (make_rollout_batch(plan_fn, config.world, predictor, shard=shard, safety=safety) if batched
              else jax.jit(make_rollout(plan_fn, config.world, predictor, safety)))
        _ROLLOUT_CACHE[key] = (planner, fn)  # the planner is kept so its id stays unique while cached
        while len(_ROLLOUT_CACHE) > _ROLLOUT_CACHE_SIZE:
            _ROLLOUT_CACHE.popitem(last=False)
    return _ROLLOUT_CACHE[key][1]
