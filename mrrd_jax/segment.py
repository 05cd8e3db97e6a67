"""Plan one rolling-horizon segment for N robots among humans: ``plan_segment(state)``.

This is the paper's PlanSegment (Alg. 2): one batched diffusion call for every robot (the
root), then a search (by default conflict-based search over sphere constraints,
:mod:`mrrd_jax.cbs`) until a node with no robot-robot collision is found or a bound is hit,
then a safety fallback. The search is pluggable through the protocol of :mod:`mrrd_jax.search`.

Two drivers run the same jitted pieces and return identical plans for the same key:

* :func:`plan_segment` -- Python loop over the jitted search step; honours
  ``CBSConfig.time_budget_s`` (checked between expansions, so one expansion may overrun it).
* :func:`make_compiled_planner` -- pure ``plan_fn(key, state)``: root + ``lax.while_loop`` over
  the same step (:func:`mrrd_jax.search.run_compiled`); jit / vmap it (no time budget: a
  compiled loop cannot read a clock). :mod:`mrrd_jax.rolling` runs it over horizons.

Shapes and compiles: :func:`plan_segment` and :func:`warm_up` pad the state to capacity buckets
(:func:`pad_state`: robots to 4, 8, 16, 32, ... slots, humans to multiples of 16) before calling
the compiled pieces and crop the plan back to the caller's robots, so a robot whose crowd
changes from horizon to horizon compiles a handful of shapes per session, not one per count.
Padding slots are masked, and every robot's noise depends on its id only, so padding changes
no real robot's samples. The compiled planner sees whatever shape it is given: pad the state
yourself (``pad_state``) when counts vary.

Fallback of the default search when it ends unsolved (bounds hit or no open node left): the
best node found (fewest collisions, then fewest infeasible robots, open or closed) is taken,
and every robot still in a conflict there holds its start position for the whole segment
(STATUS_HOLDING); the rule is repeated until no moving robot conflicts with a held one.
Nothing raises and nothing loops forever. Holding is a stop in place: it ignores the robot's
current velocity. Input checks live in :mod:`mrrd_jax.validation`, status codes in
:mod:`mrrd_jax.status`.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mrrd_jax.cbs import make_cbs_search, rescue_infeasible, root_from_batch
from mrrd_jax.config import ConfigError, PlanConfig, SamplerConfig, WorldConfig
from mrrd_jax.sampler import RobotQuery, SceneInputs, build_generate, generate_sequential
from mrrd_jax.search import Search, SearchFactory, SegmentPlan, run_compiled
from mrrd_jax.status import (STATUS_AT_GOAL, STATUS_HOLDING, STATUS_INACTIVE, STATUS_NAMES, STATUS_NO_FEASIBLE,
                             STATUS_OK)
from mrrd_jax.validation import (InputError, as_array, build_map, check_clear_of_obstacles, check_finite, check_in_map,
                                 check_segment_state, check_speeds, check_start_separation, robot_arrays)
from mrrd_jax.world.crowds import capacity_bucket as human_capacity  # 16, 32, 48, ... slots, as the crowds
from mrrd_jax.world.maps import Map, capacity_for

ROBOT_BUCKET_SMALLEST = 4  # robot slots of the smallest bucket; larger buckets double (8, 16, 32, ...)


@struct.dataclass
class SegmentState:
    """Inputs of one segment: N robot slots, M humans, H waypoints. Build with :meth:`create`."""

    positions: jax.Array  # (N, 2) m, current robot positions (waypoint 0 of the plan)
    velocities: jax.Array  # (N, 2) m/s, current robot velocities (zeros: at rest)
    goals: jax.Array  # (N, 2) m
    robot_mask: jax.Array  # (N,) bool, slot holds a real robot
    humans: jax.Array  # (M, H, 2) m, predicted human positions over the horizon (M may be 0)
    human_mask: jax.Array  # (M, H) bool, human present at that step
    world_map: Map  # static obstacles and workspace bounds
    prior_path: jax.Array | None = None  # (N, H, 2) m, warm start: the previous plan's unexecuted remainder,
    #                                      shifted to start at ``positions`` (see :func:`continuation`); None: none
    prior_mask: jax.Array | None = None  # (N,) bool, robot has a prior (given with prior_path)

    @property
    def horizon(self) -> int:
        return self.humans.shape[-2]

    @classmethod
    def create(
        cls,
        positions,
        goals,
        humans=None,
        velocities=None,
        obstacles=None,
        map=None,  # noqa: A002 - the documented keyword
        human_mask=None,
        horizon: int | None = None,
        *,
        robot_mask=None,
        allow_start_collisions: bool = False,
        world: WorldConfig | None = None,
        speed_limit: float | None = None,
        prior_path=None,
        prior_mask=None,
    ) -> "SegmentState":
        """Validated state from plain arrays / lists.

        positions, goals: (N, 2) m, N >= 1; velocities: (N, 2) m/s (None: at rest);
        humans: (M, H, 2) m predicted positions (None: no humans); human_mask: (M, H) bool
        (None: always present); obstacles: (Q, 3) circles [x, y, r] m added to the map's
        circles; map: a built-in name, a JSON map path or a Map (None: "empty");
        robot_mask: (N,) bool (None: all real); horizon: H when humans is None (None:
        ``world.horizon``); world: the conventions (None: WorldConfig()); speed_limit: m/s, the
        fastest current velocity accepted (None: ``SamplerConfig.speed_limit``, 2.5 m/s: a
        faster robot can follow no sample, so it would only hold).

        prior_path: (N, H, 2) m, the warm start of each robot (the unexecuted rest of its previous
        plan, from :func:`continuation`), with prior_mask (N,) bool (None: every robot given a
        prior_path has one); used when ``SamplerConfig.warm_start_weight`` > 0.

        The state keeps the caller's shapes; :func:`plan_segment` pads it to capacity buckets
        itself (:func:`pad_state`).

        Raises InputError naming the field for NaN / inf, wrong shapes, N = 0, a speed above
        ``speed_limit``, starts or goals outside the map bounds or closer than the robot radius
        to an obstacle (SDF < r), and starts of two robots closer than the robot-robot collision
        distance (``world``), unless ``allow_start_collisions=True`` (the search can then not
        separate them: both end up holding and the plan reports remaining_conflicts > 0).
        Padding robots (robot_mask False) are only checked for shape and finiteness.
        """
        world = world or WorldConfig()
        horizon = world.horizon if horizon is None else horizon
        pos, goal, vel = robot_arrays(positions, goals, velocities)
        n = pos.shape[0]
        mask = np.ones(n, bool) if robot_mask is None else as_array("robot_mask", robot_mask, (n,), bool)
        if not mask.any():
            raise InputError("robot_mask: no active robot")
        if humans is None:
            if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 2:
                raise InputError(f"horizon: expected an int >= 2, got {horizon!r}")
            hum = np.zeros((0, int(horizon), 2), np.float32)
        else:
            hum = as_array("humans", humans, (None, None, 2))
            check_finite("humans", hum)
        hmask = np.ones(hum.shape[:2], bool) if human_mask is None else as_array("human_mask", human_mask, hum.shape[:2], bool)
        wmap = build_map(map, obstacles)

        check_speeds("velocities", vel, mask, SamplerConfig.speed_limit if speed_limit is None else speed_limit)
        check_in_map("positions", pos, mask, wmap)
        check_in_map("goals", goal, mask, wmap)
        check_clear_of_obstacles("positions", pos, mask, wmap, world.robot_radius)
        check_clear_of_obstacles("goals", goal, mask, wmap, world.robot_radius)
        if not allow_start_collisions:
            check_start_separation(pos, mask, world.robot_robot_distance)
        prior = pmask = None
        if prior_path is not None:
            prior = as_array("prior_path", prior_path, (n, hum.shape[1], 2))
            check_finite("prior_path", prior)
            pmask = np.ones(n, bool) if prior_mask is None else as_array("prior_mask", prior_mask, (n,), bool)
            prior, pmask = jnp.asarray(prior), jnp.asarray(pmask)
        elif prior_mask is not None:
            raise InputError("prior_mask: given without prior_path")
        return cls(
            positions=jnp.asarray(pos), velocities=jnp.asarray(vel), goals=jnp.asarray(goal),
            robot_mask=jnp.asarray(mask), humans=jnp.asarray(hum), human_mask=jnp.asarray(hmask),
            world_map=wmap, prior_path=prior, prior_mask=pmask,
        )



def robot_capacity(count: int) -> int:
    """Robot slots of the bucket that holds ``count`` robots: 4, 8, 16, 32, ... (as the maps' obstacle slots)."""
    return capacity_for(count, ROBOT_BUCKET_SMALLEST)


def _pad_rows(a: jax.Array, rows: int, fill=0) -> jax.Array:
    """``a`` with its leading axis padded to ``rows`` entries of ``fill``."""
    extra = rows - a.shape[0]
    return a if extra == 0 else jnp.concatenate([a, jnp.full((extra,) + a.shape[1:], fill, a.dtype)], axis=0)


def pad_state(state: SegmentState, robots: int | None = None, humans: int | None = None,
              hypotheses: int = 1) -> SegmentState:
    """``state`` padded to ``robots`` robot and ``humans`` human slots (None: the bucket of its count).

    Padding robots sit at the origin with robot_mask False; padding humans are absent at every
    step (human_mask False). The real robots keep their slots 0..N-1 and their ids, so their
    samples are unchanged. InputError when a capacity is smaller than what the state holds.
    hypotheses: K > 1 when the human rows are K hypotheses per human, sample-major
    (``SamplerConfig.human_hypotheses``): each of the K blocks is padded on its own, so row
    s * M' + i stays hypothesis s of human i (``humans`` is then the total, K x M').
    """
    n, m = state.positions.shape[0], state.humans.shape[0]
    k = int(hypotheses)
    if k < 1 or m % k:
        raise InputError(f"humans: {m} rows are not {k} hypotheses per human (sampler.human_hypotheses)")
    if humans is not None and int(humans) % k:
        raise InputError(f"humans: capacity {humans} is not a multiple of the {k} hypotheses per human")
    robots = robot_capacity(n) if robots is None else int(robots)
    per_block = human_capacity(m // k) if humans is None else int(humans) // k
    if robots < n:
        raise InputError(f"robots: capacity {robots} is smaller than the state's {n} robot slots")
    if per_block * k < m:
        raise InputError(f"humans: capacity {per_block * k} is smaller than the state's {m} human slots")
    prior = {} if state.prior_path is None else {"prior_path": _pad_rows(state.prior_path, robots),
                                                   "prior_mask": _pad_rows(state.prior_mask, robots, False)}

    def blocks(a, fill=0):  # (K*M, ...) -> (K*M', ...), each hypothesis block padded
        parts = jnp.split(a, k, axis=0) if k > 1 else [a]
        return jnp.concatenate([_pad_rows(b, per_block, fill) for b in parts], axis=0)

    return state.replace(
        positions=_pad_rows(state.positions, robots), velocities=_pad_rows(state.velocities, robots),
        goals=_pad_rows(state.goals, robots), robot_mask=_pad_rows(state.robot_mask, robots, False),
        humans=blocks(state.humans), human_mask=blocks(state.human_mask, False), **prior,
    )


def crop_plan(plan: SegmentPlan, robots: int) -> SegmentPlan:
    """The plan of the first ``robots`` slots (the caller's robots of a padded state)."""
    return plan.replace(paths=plan.paths[:robots], urgency=plan.urgency[:robots], status=plan.status[:robots])


def continuation(paths: jax.Array, status: jax.Array, positions: jax.Array, executed: int) -> tuple[jax.Array, jax.Array]:
    """The warm start of the next segment from this one's plan: ``(prior_path (N, H, 2) m, prior_mask (N,) bool)``.

    paths (N, H, 2) m: the plan; status (N,) int32: its statuses; positions (N, 2) m: where the
    robots are after executing ``executed`` = K steps of it. The prior is the unexecuted rest,
    waypoints K .. H-1, moved so that it starts at the robot's actual position (a safety layer
    or a stop may have put it elsewhere) and padded to H by repeating its last waypoint (the
    warm start gives those padded waypoints no weight). Only robots that followed a planned,
    feasible, conflict-free sample (STATUS_OK) get one: a held or least-bad plan is no prior.
    """
    rest = paths[:, executed:]
    pad = jnp.repeat(rest[:, -1:], executed, axis=1)
    prior = jnp.concatenate([rest, pad], axis=1) - rest[:, :1] + positions[:, None, :]
    return prior, status == STATUS_OK


def state_inputs(state: SegmentState, slots: int) -> tuple[RobotQuery, SceneInputs]:
    """The sampler's query (no constraints, C = slots) and scene for a state (pure)."""
    n = state.positions.shape[0]
    dtype = state.positions.dtype
    query = RobotQuery(
        start=state.positions, velocity=state.velocities, goal=state.goals, active=state.robot_mask,
        robot_id=jnp.arange(n, dtype=jnp.int32), c_centres=jnp.zeros((n, slots, 2), dtype),
        c_times=jnp.zeros((n, slots), jnp.int32), c_mask=jnp.zeros((n, slots), bool),
        prior_path=state.prior_path, prior_mask=state.prior_mask,
    )
    return query, SceneInputs(humans=state.humans, human_mask=state.human_mask, world_map=state.world_map)


def _search_config(config: PlanConfig) -> PlanConfig:
    """The part of the config the compiled search depends on: the time budget is host-only and the
    number of horizons belongs to the rollout, so neither makes a new program."""
    return dataclasses.replace(config, cbs=dataclasses.replace(config.cbs, time_budget_s=None),
                               world=dataclasses.replace(config.world, max_iterations=WorldConfig.max_iterations))


def _build_search(graphdef, planner_config, config: PlanConfig, search: SearchFactory | None):
    generate = build_generate(graphdef, planner_config, config.sampler, config.world)
    return generate, (make_cbs_search if search is None else search)(generate, config)


class _Programs(NamedTuple):
    init: object  # jitted (params, key, state) -> tree
    step: object  # jitted (params, key, state, tree) -> tree
    done: object  # jitted tree -> () bool
    finish: object  # jitted (tree, state) -> SegmentPlan
    generate: object  # jitted sampler (params, key, query, scene) -> SampleBatch (sequential root)
    inputs: object  # jitted state -> (RobotQuery, SceneInputs)
    root_from_batch: object  # jitted (batch, state) -> CBSTree (sequential root)
    rescue: object  # jitted (params, key, state, batch) -> SampleBatch (sequential root's rescue rounds)
    warmed: set  # shape keys (:func:`_shape_key`) whose every program, the search step included, is compiled


@functools.lru_cache(maxsize=32)
def _programs(graphdef, planner_config, config: PlanConfig, search: SearchFactory | None) -> _Programs:
    """The jitted pieces for one (model, config, search): built once, reused for every call."""
    generate, s = _build_search(graphdef, planner_config, config, search)
    slots, world = config.sampler.constraint_slots, config.world

    def init(params, key, state):
        return s.init(params, key, *state_inputs(state, slots))

    def step(params, key, state, tree):
        return s.step(tree, params, key, *state_inputs(state, slots))

    def end(tree, state):
        return s.finish(tree, state_inputs(state, slots)[0])

    def from_batch(batch, state):
        return root_from_batch(batch, state_inputs(state, slots)[0], config.cbs.node_capacity, world)

    def rescue(params, key, state, batch):
        query, scene = state_inputs(state, slots)
        free = query.replace(c_mask=jnp.zeros_like(query.c_mask))
        return rescue_infeasible(generate, params, jax.random.fold_in(key, 0), free, scene, batch,
                                 config.cbs.rescue_rounds, world, config.cbs.rescue_capacity)

    return _Programs(jax.jit(init), jax.jit(step), jax.jit(s.done), jax.jit(end), jax.jit(generate),
                     jax.jit(lambda state: state_inputs(state, slots)), jax.jit(from_batch), jax.jit(rescue), set())


@functools.lru_cache(maxsize=1)
def default_planner():
    """The bundled planner, loaded once per process."""
    from mrrd_jax.planner import load_planner

    return load_planner()


def check_plan_config(config) -> PlanConfig:
    """``config`` itself, PlanConfig() for None, ConfigError for anything else."""
    if config is None:
        return PlanConfig()
    if not isinstance(config, PlanConfig):
        raise ConfigError(f"config: expected a PlanConfig (sampler, cbs, world), got {type(config).__name__}")
    return config


# ----------------------------------------------------------------------------------------------
# Drivers
# ----------------------------------------------------------------------------------------------


def _sequential_root(progs: _Programs, params, key, state: SegmentState):
    """The paper's "no parallelization" ablation: the root generated robot by robot.

    Each robot is one call of the compiled 1-robot sampler (same key folding, so the samples
    equal the batched root's up to float rounding); the tree is then built as usual.
    """
    query, scene = progs.inputs(state)
    free = query.replace(c_mask=jnp.zeros_like(query.c_mask))
    batch = generate_sequential(progs.generate, params, jax.random.fold_in(key, 0), free, scene)
    batch = progs.rescue(params, key, state, batch)  # rescue rounds use the batched call, as in the parallel root
    return progs.root_from_batch(batch, state)


def _prepare(state: SegmentState, planner, config, search: SearchFactory | None, sequential_root: bool, pad: bool):
    """(config, planner, programs, state to run) of a host-driven call, after the boundary checks."""
    config = check_plan_config(config)
    planner = default_planner() if planner is None else planner
    check_segment_state(state, planner.config.model.horizon)
    if sequential_root and search is not None:
        raise ConfigError("sequential_root=True is the conflict-based search's ablation; it takes no search=")
    progs = _programs(planner.graphdef, planner.config, _search_config(config), search)
    k = config.sampler.human_hypotheses if config.sampler.human_collision_share > 0 else 1
    return config, planner, progs, (pad_state(state, hypotheses=k) if pad else state)


def _shape_key(state: SegmentState, sequential_root: bool) -> tuple:
    """What the compiled programs are specialised to: every array shape of the state, and the driver."""
    return (sequential_root,) + tuple(tuple(a.shape) for a in jax.tree.leaves(state))


def _compile_the_step_once(progs: _Programs, params, key, state: SegmentState, root, expanded: bool,
                           sequential_root: bool) -> None:
    """The first time a shape is planned without an expansion, run the search step once on its
    ``root`` (result discarded), so a later plan of that shape that needs one compiles nothing: a
    new crowd size costs one compile, on its first call, never a second one in mid-operation."""
    shape = _shape_key(state, sequential_root)
    if shape not in progs.warmed:
        if not expanded:
            jax.block_until_ready(progs.step(params, key, state, root))
        progs.warmed.add(shape)


def _root(progs: _Programs, params, key, state: SegmentState, sequential_root: bool):
    """The search's root: one batched call, or robot by robot for the ablation."""
    return _sequential_root(progs, params, key, state) if sequential_root else progs.init(params, key, state)


def plan_segment(state: SegmentState, planner=None, *, key: jax.Array | None = None, config: PlanConfig | None = None,
                 search: SearchFactory | None = None, return_tree: bool = False, sequential_root: bool = False,
                 pad: bool = True):
    """Plan one segment with the Python-driven search.

    state: a :class:`SegmentState` (from :meth:`SegmentState.create`); planner: a
    :class:`mrrd_jax.planner.Planner` (None: the bundled model, loaded once); key: PRNG key,
    keyword-only (None: ``jax.random.PRNGKey(0)``, so ``plan_segment(state)`` is deterministic;
    pass a fresh key per segment for independent draws); config: :class:`PlanConfig` (None:
    defaults); search: a search factory (:mod:`mrrd_jax.search`; None: conflict-based search).
    Returns a :class:`SegmentPlan` (and the final search tree with ``return_tree=True``).
    Stops when the search is done (for CBS: the first conflict-free node, no open node, or
    ``config.cbs.max_expansions`` expansions) or once ``config.cbs.time_budget_s`` has passed.
    ``sequential_root=True`` generates the root robot by robot (the paper's ablation
    "Ours (No Parallelization)", conflict-based search only); everything else is identical.
    ``pad=True`` (default) plans on the state padded to its capacity buckets (:func:`pad_state`)
    and returns the plan of the caller's N robots; the tree of ``return_tree`` keeps the padded
    slots. ``pad=False`` compiles for the state's own shapes (the rollouts, whose shapes are
    fixed per trial, use it). The first call of a shape that needed no expansion also runs the
    search step once (result discarded) to compile it, so that shape never compiles again.
    """
    config, planner, progs, padded = _prepare(state, planner, config, search, sequential_root, pad)
    key = jax.random.PRNGKey(0) if key is None else key
    budget = config.cbs.time_budget_s
    t0 = time.perf_counter()
    tree = root = _root(progs, planner.params, key, padded, sequential_root)
    while not bool(progs.done(tree)):
        if budget is not None and time.perf_counter() - t0 >= budget:
            break
        tree = progs.step(planner.params, key, padded, tree)
    plan = crop_plan(progs.finish(tree, padded), state.positions.shape[0])
    _compile_the_step_once(progs, planner.params, key, padded, root, tree is not root, sequential_root)
    return (plan, tree) if return_tree else plan


def warm_up(state: SegmentState, planner=None, *, config: PlanConfig | None = None, search: SearchFactory | None = None,
            sequential_root: bool = False, pad: bool = True) -> float:
    """Compile every program :func:`plan_segment` runs for this state's shapes; returns the seconds spent.

    A plan that needs no expansion never compiles the search step, so the first segment that
    does would otherwise pay that compile inside its (timed) planning call. This runs init,
    done, one step (on the root, whatever its state; the result is discarded) and finish once.
    Call it before timing; later calls of the same shapes (after padding: ``pad`` as in
    :func:`plan_segment`) and config compile nothing.
    """
    _, planner, progs, padded = _prepare(state, planner, config, search, sequential_root, pad)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    tree = _root(progs, planner.params, key, padded, sequential_root)
    progs.done(tree)
    jax.block_until_ready(progs.finish(progs.step(planner.params, key, padded, tree), padded))
    progs.warmed.add(_shape_key(padded, sequential_root))
    return time.perf_counter() - t0


def build_plan_segment(graphdef, planner_config, config: PlanConfig | None = None, search: SearchFactory | None = None):
    """Pure ``plan(params, key, state, return_tree=False)`` (not jitted): :func:`mrrd_jax.search.run_compiled`."""
    config = _search_config(check_plan_config(config))
    _, s = _build_search(graphdef, planner_config, config, search)
    slots = config.sampler.constraint_slots

    def plan(params, key, state: SegmentState, return_tree: bool = False):
        out, tree = run_compiled(s, params, key, *state_inputs(state, slots))
        return (out, tree) if return_tree else out

    return plan


def make_compiled_planner(planner=None, config: PlanConfig | None = None, *, search: SearchFactory | None = None):
    """``plan_fn(key, state) -> SegmentPlan``, pure and jittable (closes over the planner's params).

    For the same key and config it returns the same plan as :func:`plan_segment` without a
    time budget. No input validation (build the state with :meth:`SegmentState.create`).
    """
    planner = default_planner() if planner is None else planner
    plan = build_plan_segment(planner.graphdef, planner.config, config, search)
    params = planner.params

    def plan_fn(key, state):
        return plan(params, key, state)

    return plan_fn


__all__ = [
    "PlanConfig",
    "STATUS_AT_GOAL",
    "STATUS_HOLDING",
    "STATUS_INACTIVE",
    "STATUS_NAMES",
    "STATUS_NO_FEASIBLE",
    "STATUS_OK",
    "Search",
    "SegmentPlan",
    "SegmentState",
    "build_plan_segment",
    "check_plan_config",
    "crop_plan",
    "human_capacity",
    "pad_state",
    "robot_capacity",
    "default_planner",
    "make_compiled_planner",
    "plan_segment",
    "state_inputs",
    "warm_up",
]
