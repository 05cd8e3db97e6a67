"""Rolling-horizon execution (paper Algorithm 1): predict humans, plan a segment, execute K steps.

The planner is injected: ``plan_fn(key, state: SegmentState) -> SegmentPlan`` must be pure and
jittable (e.g. the ``lax.while_loop`` search of :func:`mrrd_jax.segment.make_compiled_planner`).
:func:`make_rollout` returns ``rollout(key, scenario) -> Rollout`` built on ``lax.scan`` over
at most ``WorldConfig.max_iterations`` horizons; :func:`make_rollout_batch` vmaps it over
trials and can shard the trial axis over every local device.

Timing: a compiled rollout cannot time its own horizons. :func:`rollout_host` runs the same
per-horizon functions from a Python loop, calling a Python planner (``plan_segment``), and
records the wall time of every planning call (compile excluded: the first call of each
compiled function is warmed up first). Evaluation uses it for T_P and the histogram; the
vmapped rollout is for throughput.
"""

from __future__ import annotations

import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mrrd_jax.collisions import pairwise_min_distance, robot_human_collision
from mrrd_jax.config import WorldConfig
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.predictors import get_predictor
from mrrd_jax.world.scenarios import Scenario


@struct.dataclass
class Carry:
    """Robot state between horizons."""

    position: jax.Array  # (N, 2) m
    velocity: jax.Array  # (N, 2) m/s, over the last executed step
    arrived: jax.Array  # (N,) bool, within goal tolerance (robot stopped)
    arrival_step: jax.Array  # (N,) int32, first step index within tolerance; -1 if not yet
    key: jax.Array  # PRNG key for the next horizon


@struct.dataclass
class HorizonRecord:
    """What one horizon produced (stacked over horizons by the scan: leading axis I)."""

    executed: jax.Array  # (K, N, 2) m, positions at the K executed steps
    planned: jax.Array  # (N, H, 2) m, the planned segment
    status: jax.Array  # (N,) int32, SegmentPlan status per robot
    expansions: jax.Array  # () int32, search expansions
    solved: jax.Array  # () bool, collision-free among robots
    planned_flag: jax.Array  # () bool, the planner ran (False once every robot had arrived)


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


PlanFn = Callable[[jax.Array, object], object]


def initial_carry(scenario: Scenario, key: jax.Array, world: WorldConfig) -> Carry:
    at_goal = (jnp.linalg.norm(scenario.goals - scenario.starts, axis=-1) < world.goal_tolerance) & scenario.robot_mask
    return Carry(
        position=scenario.starts,
        velocity=jnp.zeros_like(scenario.starts),
        arrived=at_goal | ~scenario.robot_mask,
        arrival_step=jnp.where(at_goal, 0, -1).astype(jnp.int32),
        key=key,
    )


def segment_inputs(carry: Carry, scenario: Scenario, iteration, world: WorldConfig, predictor: str):
    """SegmentState for horizon ``iteration`` (humans predicted from step iteration * K)."""
    from mrrd_jax.segment import SegmentState

    t0 = iteration * world.execute
    humans, present = get_predictor(predictor)(scenario.crowd, t0, world.horizon)
    return SegmentState(
        positions=carry.position,
        velocities=carry.velocity,
        goals=scenario.goals,
        robot_mask=scenario.robot_mask,
        humans=humans,
        human_mask=present,
        world_map=scenario.map,
    )


def execute(carry: Carry, paths: jax.Array, goals: jax.Array, iteration, world: WorldConfig,
            humans: jax.Array | None = None, human_mask: jax.Array | None = None,
            robot_mask: jax.Array | None = None) -> tuple[Carry, jax.Array]:
    """Execute the first K steps of ``paths`` (N, H, 2); robots stop once within tolerance.

    With the predicted ``humans`` (M, H, 2) / ``human_mask`` (M, H), a robot only stops early at
    its goal when holding there is predicted collision-free over the whole horizon H (or its
    plan's first K steps are not either): stopping deviates from the checked plan and a human
    may be walking through. Nor does it stop where the stopped trajectory would come within the
    robot-robot distance of another robot (whose plan assumed this one moves on); it follows
    its plan instead.
    """
    k = world.execute
    steps = jnp.swapaxes(paths[:, 1 : k + 1], 0, 1)  # (K, N, 2)
    close = jnp.linalg.norm(steps - goals[None], axis=-1) < world.goal_tolerance  # (K, N)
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
    )
    return new, executed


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
    hpos, hpres = _human_track(scenario.crowd, iters * k + 1)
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
    )


def _plan_unless_done(plan_fn: PlanFn, key: jax.Array, state, done: jax.Array, horizon: int):
    """(paths (N, H, 2), status (N,), expansions (), solved ()) of ``plan_fn``, or a hold when ``done``.

    A hold keeps every robot at its position (status STATUS_AT_GOAL = 1, no expansion). The
    planner runs in a ``lax.while_loop`` of at most one iteration rather than a ``lax.cond``:
    under ``vmap`` a cond with a batched predicate becomes a select whose batching rule
    broadcasts every operand, including the model weights closed over by ``plan_fn``, to the
    trial axis (one copy of the weights per trial, every convolution turned into a grouped
    convolution, which XLA's SPMD partitioner also fails to shard). A while_loop batches only
    its carry and leaves closed-over constants unbatched; unbatched, it still skips the
    planner once every robot has arrived.
    """
    n = state.positions.shape[0]
    held = (jnp.broadcast_to(state.positions[:, None], (n, horizon, 2)), jnp.ones((n,), jnp.int32),
            jnp.zeros((), jnp.int32), jnp.ones((), bool))

    def body(carry):
        p = plan_fn(key, state)
        out = (p.paths.astype(held[0].dtype), p.status.astype(jnp.int32), jnp.asarray(p.expansions, jnp.int32),
               jnp.asarray(p.solved, bool))
        return (jnp.ones((), bool), out)

    _, out = jax.lax.while_loop(lambda carry: ~carry[0], body, (jnp.asarray(done, bool), held))
    return out


def make_rollout(plan_fn: PlanFn, world: WorldConfig = WorldConfig(), predictor: str = "perfect"):
    """rollout(key, scenario) -> Rollout, pure and jittable; ``plan_fn(key, state) -> SegmentPlan``."""
    get_predictor(predictor)  # validate the name now, not inside jit

    def rollout(key: jax.Array, scenario: Scenario) -> Rollout:
        def horizon(carry: Carry, iteration):
            key, sub = jax.random.split(carry.key)
            carry = carry.replace(key=key)
            state = segment_inputs(carry, scenario, iteration, world, predictor)
            all_done = jnp.all(carry.arrived)

            paths, status, expansions, solved = _plan_unless_done(plan_fn, sub, state, all_done, world.horizon)
            new, executed = execute(carry, paths, state.goals, iteration, world, state.humans, state.human_mask,
                                    scenario.robot_mask)
            rec = HorizonRecord(executed=executed, planned=paths, status=status, expansions=expansions,
                                solved=solved, planned_flag=~all_done)
            return new, rec

        carry = initial_carry(scenario, key, world)
        carry, records = jax.lax.scan(horizon, carry, jnp.arange(world.max_iterations))
        return _assemble(scenario, carry, records, world)

    return rollout


def make_rollout_batch(plan_fn: PlanFn, world: WorldConfig = WorldConfig(), predictor: str = "perfect", *, shard: bool = True):
    """rollout_batch(keys (T,), scenarios (leading T)) -> Rollout with leading T, jitted.

    With ``shard`` and more than one local device the trial axis is split over all devices
    (``shard_map`` over a 1-D mesh named "trials": each device runs the vmapped rollout on its
    own trials); T must then be a multiple of the device count (:func:`pad_trials` helps).
    Results equal the unsharded run. On a cluster, call ``jax.distributed.initialize()`` on
    every host first: ``jax.devices()`` then spans all hosts, and building the mesh from
    ``jax.devices()`` instead of ``jax.local_devices()`` shards trials across hosts (each
    host feeds its slice, e.g. with ``jax.make_array_from_process_local_data``).
    """
    batched = jax.vmap(make_rollout(plan_fn, world, predictor))
    devices = jax.local_devices()
    if not shard or len(devices) == 1:
        return jax.jit(batched)
    mesh = jax.sharding.Mesh(np.asarray(devices), ("trials",))
    spec = jax.sharding.PartitionSpec("trials")
    # shard_map, not jit with in_shardings: every device runs the vmapped rollout on its own
    # trials (no communication), so XLA never has to partition the model's convolutions
    # (its SPMD partitioner rejects some batched convolutions, e.g. grouped ones)
    jitted = jax.jit(_shard_map(batched, mesh, spec))

    def run(keys, scenarios):
        t = keys.shape[0]
        if t % len(devices):
            raise ValueError(f"{t} trials do not split over {len(devices)} devices; pad with pad_trials()")
        return jitted(keys, scenarios)

    return run


def _shard_map(fn, mesh, spec):
    """``jax.shard_map`` on current JAX; the experimental spelling on older releases (e.g. Colab's)."""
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


def rollout_host(scenario: Scenario, plan: Callable, key: jax.Array, world: WorldConfig = WorldConfig(),
                 predictor: str = "perfect", progress=None, max_iterations: int | None = None):
    """Python-loop rollout with a Python planner ``plan(state, key) -> SegmentPlan``, timing each call.

    Returns (Rollout, planning_times_s (I,) with NaN where the planner did not run). The
    per-horizon input/execute functions are jitted once (module-level cache).
    ``max_iterations`` stops early (e.g. 1 to warm up every compiled program).
    """
    get_predictor(predictor)
    prepare, advance = _host_fns(world, predictor)
    carry = initial_carry(scenario, key, world)
    iters = world.max_iterations if max_iterations is None else min(max_iterations, world.max_iterations)
    times = np.full(iters, np.nan)
    recs = []
    for it in range(iters):
        key, sub = jax.random.split(carry.key)
        carry = carry.replace(key=key)
        if bool(jnp.all(carry.arrived)):
            n = carry.position.shape[0]
            paths = jnp.broadcast_to(carry.position[:, None], (n, world.horizon, 2))
            status, expansions, solved, ran = jnp.ones((n,), jnp.int32), 0, True, False
            state = prepare(carry, scenario, it)
        else:
            state = prepare(carry, scenario, it)
            t0 = time.perf_counter()
            p = plan(state, sub)
            jax.block_until_ready(p.paths)
            times[it] = time.perf_counter() - t0
            paths, status, expansions, solved, ran = p.paths, p.status, p.expansions, p.solved, True
        carry, executed = advance(carry, paths, scenario.goals, it, state.humans, state.human_mask, scenario.robot_mask)
        recs.append(HorizonRecord(executed=executed, planned=paths, status=jnp.asarray(status, jnp.int32),
                                  expansions=jnp.asarray(expansions, jnp.int32), solved=jnp.asarray(solved, bool),
                                  planned_flag=jnp.asarray(ran)))
        if progress is not None:
            progress(it)
    records = jax.tree.map(lambda *xs: jnp.stack(xs), *recs)
    return _assemble(scenario, carry, records, world), times


_HOST_CACHE: dict = {}


def _host_fns(world: WorldConfig, predictor: str):
    key = (world, predictor)
    if key not in _HOST_CACHE:
        prepare = jax.jit(lambda c, s, i: segment_inputs(c, s, i, world, predictor))
        advance = jax.jit(lambda c, p, g, i, h, hm, rm: execute(c, p, g, i, world, h, hm, rm))
        _HOST_CACHE[key] = (prepare, advance)
    return _HOST_CACHE[key]
