"""Plan one rolling-horizon segment for N robots among humans: ``plan_segment(state)``.

This is the paper's PlanSegment (Alg. 2): one batched diffusion call for every robot (root),
then conflict-based search over sphere constraints (:mod:`mrrd_jax.cbs`) until a node with no
robot-robot collision is found or a bound is hit, then a safety fallback.

Two drivers run the same jitted pieces and return identical plans for the same key:

* :func:`plan_segment` -- Python loop over the jitted ``cbs_step``; honours
  ``CBSConfig.time_budget_s`` (checked between expansions, so one expansion may overrun it).
* :func:`plan_segment_compiled` -- pure: root + ``lax.while_loop`` over the same step; jit /
  vmap it (no time budget: a compiled loop cannot read a clock). :func:`make_compiled_planner`
  wraps it as ``plan_fn(key, state)`` for :mod:`mrrd_jax.rollout`.

Fallback when the search ends unsolved (bounds hit or no open node left): the best node found
(fewest collisions, then fewest infeasible robots, open or closed) is taken, and every robot
still in a conflict there holds its start position for the whole segment (STATUS_HOLDING); the
rule is repeated until no moving robot conflicts with a held one. Nothing raises and nothing
loops forever. Holding is a stop in place: it ignores the robot's current velocity.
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

from mrrd_jax.cbs import CBSTree, best_node, cbs_step, find_conflicts, hold_conflicting, make_root, rescue_infeasible, root_from_batch
from mrrd_jax.config import CBSConfig, ConfigError, SamplerConfig, WorldConfig
from mrrd_jax.sampler import RobotQuery, SceneInputs, build_generate, generate_sequential
from mrrd_jax.validation import InputError, as_array, check_finite, robot_arrays
from mrrd_jax.world.maps import CIRCLE_CAPACITY, Map, MapError, get_map, make_map, sdf

STATUS_OK = 0  # planned, feasible, conflict-free
STATUS_AT_GOAL = 1  # within the goal tolerance at the start: holds position (the sampler holds it)
STATUS_NO_FEASIBLE = 2  # no sample avoided humans / obstacles: the least-bad one is returned
STATUS_HOLDING = 3  # safety fallback: still in conflict after the search, holds position
STATUS_INACTIVE = 4  # padding slot (robot_mask False): holds position, ignored by every check
STATUS_NAMES = {STATUS_OK: "ok", STATUS_AT_GOAL: "at_goal", STATUS_NO_FEASIBLE: "no_feasible",
                STATUS_HOLDING: "holding", STATUS_INACTIVE: "inactive"}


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
        horizon: int = 32,
        *,
        robot_mask=None,
        allow_start_collisions: bool = False,
        world: WorldConfig | None = None,
    ) -> "SegmentState":
        """Validated state from plain arrays / lists.

        positions, goals: (N, 2) m, N >= 1; velocities: (N, 2) m/s (None: at rest);
        humans: (M, H, 2) m predicted positions (None: no humans); human_mask: (M, H) bool
        (None: always present); obstacles: (Q, 3) circles [x, y, r] m added to the map's
        circles; map: a built-in name, a JSON map path or a Map (None: "empty");
        robot_mask: (N,) bool (None: all real); horizon: H when humans is None.

        Raises InputError naming the field for NaN / inf, wrong shapes, N = 0, starts or goals
        outside the map bounds or closer than the robot radius to an obstacle (SDF < r), and
        starts of two robots closer than the robot-robot collision distance (0.30 m), unless
        ``allow_start_collisions=True`` (the search can then not separate them: both end up
        holding and the plan reports remaining_conflicts > 0). Padding robots
        (robot_mask False) are only checked for shape and finiteness.
        """
        world = world or WorldConfig()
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
        wmap = _build_map(map, obstacles)

        _check_in_map("positions", pos, mask, wmap)
        _check_in_map("goals", goal, mask, wmap)
        _check_clear_of_obstacles("positions", pos, mask, wmap, world.robot_radius)
        _check_clear_of_obstacles("goals", goal, mask, wmap, world.robot_radius)
        if not allow_start_collisions:
            _check_start_separation(pos, mask, world.robot_robot_distance)
        return cls(
            positions=jnp.asarray(pos), velocities=jnp.asarray(vel), goals=jnp.asarray(goal),
            robot_mask=jnp.asarray(mask), humans=jnp.asarray(hum), human_mask=jnp.asarray(hmask),
            world_map=wmap,
        )


def _build_map(map_spec, obstacles) -> Map:
    try:
        base = get_map("empty" if map_spec is None else map_spec)
    except MapError as exc:
        raise InputError(f"map: {exc}") from exc
    if obstacles is None:
        return base
    extra = as_array("obstacles", obstacles, (None, 3))
    check_finite("obstacles", extra)
    bad = np.flatnonzero(extra[:, 2] <= 0)
    if bad.size:
        raise InputError(f"obstacles[{int(bad[0])}]: radius must be > 0, got {float(extra[bad[0], 2]):g}")
    circles = np.concatenate([np.asarray(base.circles)[np.asarray(base.circle_mask)], extra], axis=0)
    boxes = np.asarray(base.boxes)[np.asarray(base.box_mask)]
    capacity = max(CIRCLE_CAPACITY, len(circles))  # more circles than slots: a larger (recompiling) map
    try:
        return make_map(circles=circles, boxes=boxes, bounds=np.asarray(base.bounds),
                        circle_capacity=capacity, box_capacity=base.boxes.shape[0])
    except MapError as exc:
        raise InputError(f"obstacles: {exc}") from exc


def _check_in_map(name: str, pts: np.ndarray, mask: np.ndarray, wmap: Map) -> None:
    """Active rows of pts (N, 2) inside the map's bounds; the error names the row index."""
    b = np.asarray(wmap.bounds, np.float64)
    out = mask & ((pts[:, 0] < b[0]) | (pts[:, 1] < b[1]) | (pts[:, 0] > b[2]) | (pts[:, 1] > b[3]))
    if out.any():
        i = int(np.argmax(out))
        raise InputError(f"{name}[{i}] = {pts[i].tolist()} is outside the workspace {b.tolist()}")


def _check_clear_of_obstacles(name: str, pts: np.ndarray, mask: np.ndarray, wmap: Map, radius: float) -> None:
    clearance = np.asarray(sdf(wmap, jnp.asarray(pts)))
    bad = np.flatnonzero(mask & (clearance < radius))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{name}[{i}] = {pts[i].tolist()} is inside or too close to an obstacle "
            f"(clearance {clearance[i]:.3f} m < robot radius {radius} m)"
        )


def _check_start_separation(pos: np.ndarray, mask: np.ndarray, min_dist: float) -> None:
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    close = (d < min_dist) & mask[:, None] & mask[None, :] & ~np.eye(len(pos), dtype=bool)
    if close.any():
        i, j = (int(v) for v in np.argwhere(close)[0])
        raise InputError(
            f"positions[{i}] and positions[{j}] are {d[i, j]:.3f} m apart, closer than the collision "
            f"distance {min_dist} m (pass allow_start_collisions=True to plan anyway)"
        )


@struct.dataclass
class SegmentPlan:
    """The planned segment: N robots, H waypoints."""

    paths: jax.Array  # (N, H, 2) m, one path per robot, waypoint 0 = its position
    urgency: jax.Array  # (N,) int32 waypoints, urgency of each robot's chosen sample
    status: jax.Array  # (N,) int32, STATUS_* per robot
    expansions: jax.Array  # () int32, CBS nodes expanded
    solved: jax.Array  # () bool, the search found a plan with no robot-robot collision (no fallback)
    remaining_conflicts: jax.Array  # () int32, colliding robot pairs in the returned paths (after the fallback)
    search_conflicts: jax.Array  # () int32, colliding pairs of the best node before the fallback
    best_node: jax.Array  # () int32, tree slot the paths come from


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Everything plan_segment needs besides the model: sampler, search bounds, world conventions."""

    sampler: SamplerConfig = dataclasses.field(default_factory=SamplerConfig)
    cbs: CBSConfig = dataclasses.field(default_factory=CBSConfig)
    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)

    def __post_init__(self):
        for name, cls in (("sampler", SamplerConfig), ("cbs", CBSConfig), ("world", WorldConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"PlanConfig.{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")


# ----------------------------------------------------------------------------------------------
# Pure pieces shared by both drivers
# ----------------------------------------------------------------------------------------------


def state_inputs(state: SegmentState, slots: int) -> tuple[RobotQuery, SceneInputs]:
    """The sampler's query (no constraints, C = slots) and scene for a state (pure)."""
    n = state.positions.shape[0]
    dtype = state.positions.dtype
    query = RobotQuery(
        start=state.positions, velocity=state.velocities, goal=state.goals, active=state.robot_mask,
        robot_id=jnp.arange(n, dtype=jnp.int32), c_centres=jnp.zeros((n, slots, 2), dtype),
        c_times=jnp.zeros((n, slots), jnp.int32), c_mask=jnp.zeros((n, slots), bool),
    )
    return query, SceneInputs(humans=state.humans, human_mask=state.human_mask, world_map=state.world_map)


def finish(tree: CBSTree, query: RobotQuery, world: WorldConfig) -> SegmentPlan:
    """Best node -> SegmentPlan, with the holding fallback and per-robot statuses (pure)."""
    best = best_node(tree)
    paths, hold = hold_conflicting(tree.paths[best], query, world)
    at_goal = jnp.linalg.norm(query.goal - query.start, axis=-1) < world.goal_tolerance
    status = jnp.where(tree.feasible[best], STATUS_OK, STATUS_NO_FEASIBLE)
    status = jnp.where(hold, STATUS_HOLDING, status)
    status = jnp.where(at_goal, STATUS_AT_GOAL, status)
    status = jnp.where(query.active, status, STATUS_INACTIVE).astype(jnp.int32)
    return SegmentPlan(
        paths=paths,
        urgency=tree.urgency[best],
        status=status,
        expansions=tree.expansions,
        solved=tree.collisions[best] == 0,
        remaining_conflicts=find_conflicts(paths, query, world).count,
        search_conflicts=tree.collisions[best],
        best_node=best,
    )


def _search_config(config: PlanConfig) -> PlanConfig:
    """The part of the config compiled code depends on (the time budget is host-only)."""
    return dataclasses.replace(config, cbs=dataclasses.replace(config.cbs, time_budget_s=None))


class _Programs(NamedTuple):
    root: object  # jitted (params, key, state) -> CBSTree
    step: object  # jitted (params, key, state, tree) -> CBSTree
    finish: object  # jitted (tree, state) -> SegmentPlan
    generate: object  # jitted sampler (params, key, query, scene) -> SampleBatch (sequential root)
    inputs: object  # jitted state -> (RobotQuery, SceneInputs)
    root_from_batch: object  # jitted (batch, state) -> CBSTree
    rescue: object  # jitted (params, key, state, batch) -> SampleBatch (sequential root's rescue rounds)


@functools.lru_cache(maxsize=32)
def _programs(graphdef, planner_config, config: PlanConfig) -> _Programs:
    """Jitted root / step / finish for one (model, config): built once, reused for every call."""
    generate = build_generate(graphdef, planner_config, config.sampler, config.world)
    slots, world, capacity = config.sampler.constraint_slots, config.world, config.cbs.node_capacity

    def root(params, key, state):
        query, scene = state_inputs(state, slots)
        return make_root(generate, params, key, query, scene, capacity, world, config.cbs.rescue_rounds)

    def step(params, key, state, tree):
        query, scene = state_inputs(state, slots)
        return cbs_step(tree, params, key, query, scene, generate=generate, world=world)

    def end(tree, state):
        return finish(tree, state_inputs(state, slots)[0], world)

    def from_batch(batch, state):
        return root_from_batch(batch, state_inputs(state, slots)[0], capacity, world)

    def rescue(params, key, state, batch):
        query, scene = state_inputs(state, slots)
        free = query.replace(c_mask=jnp.zeros_like(query.c_mask))
        return rescue_infeasible(generate, params, jax.random.fold_in(key, 0), free, scene, batch,
                                 config.cbs.rescue_rounds, world)

    return _Programs(jax.jit(root), jax.jit(step), jax.jit(end), jax.jit(generate),
                     jax.jit(lambda state: state_inputs(state, slots)), jax.jit(from_batch), jax.jit(rescue))


@functools.lru_cache(maxsize=1)
def default_planner():
    """The bundled planner, loaded once per process."""
    from mrrd_jax.planner import load_planner

    return load_planner()


def _check_config(config) -> PlanConfig:
    if config is None:
        return PlanConfig()
    if not isinstance(config, PlanConfig):
        raise ConfigError(f"config: expected a PlanConfig (sampler, cbs, world), got {type(config).__name__}")
    return config


def _check_state(state, horizon: int) -> None:
    """Structural checks at the boundary (geometry is checked by SegmentState.create)."""
    if not isinstance(state, SegmentState):
        raise InputError(f"state: expected a SegmentState (use SegmentState.create), got {type(state).__name__}")
    pos = np.asarray(state.positions)
    if pos.ndim != 2 or pos.shape[1] != 2:
        raise InputError(f"state.positions: expected shape (N, 2), got {pos.shape}")
    n = pos.shape[0]
    if n == 0:
        raise InputError("state.positions: no robots (N = 0)")
    check_finite("state.positions", pos)
    for name in ("velocities", "goals"):
        check_finite(f"state.{name}", as_array(f"state.{name}", getattr(state, name), (n, 2)))
    as_array("state.robot_mask", state.robot_mask, (n,), bool)
    hum = as_array("state.humans", state.humans, (None, None, 2))
    if hum.shape[1] != horizon:
        raise InputError(f"state.humans: horizon {hum.shape[1]} differs from the planner's H = {horizon}")
    check_finite("state.humans", hum)
    as_array("state.human_mask", state.human_mask, hum.shape[:2], bool)


# ----------------------------------------------------------------------------------------------
# Drivers
# ----------------------------------------------------------------------------------------------


def _sequential_root(progs: _Programs, params, key, state: SegmentState) -> CBSTree:
    """The paper's "no parallelization" ablation: the root generated robot by robot.

    Each robot is one call of the compiled 1-robot sampler (same key folding, so the samples
    equal the batched root's up to float rounding); the tree is then built as usual.
    """
    query, scene = progs.inputs(state)
    free = query.replace(c_mask=jnp.zeros_like(query.c_mask))
    batch = generate_sequential(progs.generate, params, jax.random.fold_in(key, 0), free, scene)
    batch = progs.rescue(params, key, state, batch)  # rescue rounds use the batched call, as in the parallel root
    return progs.root_from_batch(batch, state)


def plan_segment(state: SegmentState, planner=None, key: jax.Array | None = None, config: PlanConfig | None = None,
                 *, return_tree: bool = False, sequential_root: bool = False):
    """Plan one segment with the Python-driven search.

    state: a :class:`SegmentState` (from :meth:`SegmentState.create`); planner: a
    :class:`mrrd_jax.planner.Planner` (None: the bundled model, loaded once); key: PRNG key
    (None: PRNGKey(0)); config: :class:`PlanConfig` (None: defaults).
    Returns a :class:`SegmentPlan` (and the final :class:`CBSTree` with ``return_tree=True``).
    Stops at the first conflict-free node, when no node is open, after
    ``config.cbs.max_expansions`` expansions or once ``config.cbs.time_budget_s`` has passed.
    ``sequential_root=True`` generates the root robot by robot (the paper's ablation
    "Ours (No Parallelization)"); everything else is identical.
    """
    config = _check_config(config)
    planner = default_planner() if planner is None else planner
    _check_state(state, planner.config.model.horizon)
    key = jax.random.PRNGKey(0) if key is None else key
    progs = _programs(planner.graphdef, planner.config, _search_config(config))
    budget = config.cbs.time_budget_s
    t0 = time.perf_counter()
    if sequential_root:
        tree = _sequential_root(progs, planner.params, key, state)
    else:
        tree = progs.root(planner.params, key, state)
    while True:
        done, expansions = jax.device_get((tree.done, tree.expansions))
        if done or expansions >= config.cbs.max_expansions:
            break
        if budget is not None and time.perf_counter() - t0 >= budget:
            break
        tree = progs.step(planner.params, key, state, tree)
    plan = progs.finish(tree, state)
    return (plan, tree) if return_tree else plan


def build_plan_segment(graphdef, planner_config, config: PlanConfig | None = None):
    """Pure ``plan(params, key, state, return_tree=False)`` (not jitted): root + lax.while_loop."""
    config = _search_config(_check_config(config))
    generate = build_generate(graphdef, planner_config, config.sampler, config.world)
    slots, world, cbs = config.sampler.constraint_slots, config.world, config.cbs

    def plan(params, key, state: SegmentState, return_tree: bool = False):
        query, scene = state_inputs(state, slots)
        tree = make_root(generate, params, key, query, scene, cbs.node_capacity, world, cbs.rescue_rounds)

        def cond(tr):
            return ~tr.done & (tr.expansions < cbs.max_expansions)

        def body(tr):
            return cbs_step(tr, params, key, query, scene, generate=generate, world=world)

        tree = jax.lax.while_loop(cond, body, tree)
        out = finish(tree, query, world)
        return (out, tree) if return_tree else out

    return plan


def plan_segment_compiled(params, key: jax.Array, state: SegmentState, *, graphdef, planner_config,
                          config: PlanConfig | None = None, return_tree: bool = False):
    """Pure, jittable and vmappable search: the same root and cbs_step as :func:`plan_segment`.

    params / graphdef / planner_config: ``planner.params``, ``planner.graphdef``,
    ``planner.config`` (bind the keywords with functools.partial before jit / vmap).
    No input validation (build the state with :meth:`SegmentState.create`) and no time budget.
    For the same key and config it returns the same plan as :func:`plan_segment` without a budget.
    """
    return build_plan_segment(graphdef, planner_config, config)(params, key, state, return_tree)


def make_compiled_planner(planner=None, config: PlanConfig | None = None):
    """``plan_fn(key, state) -> SegmentPlan``, pure and jittable (closes over the planner's params)."""
    planner = default_planner() if planner is None else planner
    plan = build_plan_segment(planner.graphdef, planner.config, config)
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
    "SegmentPlan",
    "SegmentState",
    "build_plan_segment",
    "default_planner",
    "finish",
    "make_compiled_planner",
    "plan_segment",
    "plan_segment_compiled",
    "state_inputs",
]
