"""The robot sampler: guided sampling over robots x urgencies, feasibility checks, selection.

One call plans every robot of a query at once: each robot gets B samples, one per urgency of
its spread (:func:`urgency_spread`), drawn by the generic guided denoiser
(:mod:`mrrd_jax.denoiser`) with the start and velocity pinned and the guidance cost of
:mod:`mrrd_jax.costs` (sphere constraints, predicted humans, obstacles). Every smoothed sample
is then checked (:func:`check_samples`: humans, obstacles, workspace, speed limit) and one is
selected per robot (:func:`choose_samples`: the fastest feasible, else the largest clearance),
with the holding rules of :func:`held_paths`. Rows are independent: robot i's samples depend
only on its key ``fold_in(key, robot_id[i])`` and its own inputs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct

from mrrd_jax.collisions import robot_human_collision, robot_human_min_distance, robot_obstacle_collision
from mrrd_jax.config import ConfigError, ModelConfig, SamplerConfig, TrainedModelConfig, WorldConfig
from mrrd_jax.costs import (CostParams, GuidanceWeights, batched_total_cost, constraint_cost, constraint_windows,
                            goal_relieved_radius, prepare_scene)
from mrrd_jax.denoiser import (GuidanceSettings, guided_sample, make_guidance, movable_mask, pinned_smoother,
                               prior_smoother, warm_start_weights)
from mrrd_jax.diffusion import VELOCITY_IN_CONTEXT, make_schedule
from mrrd_jax.status import at_goal as within_goal
from mrrd_jax.validation import InputError, as_array, check_finite, check_in_bounds, robot_arrays
from mrrd_jax.world.maps import Map, outside_distance, sdf

@struct.dataclass
class RobotQuery:
    """What the sampler needs per robot; N robots, C constraint slots each."""

    start: jax.Array  # (N, 2) m, current position (waypoint 0)
    velocity: jax.Array  # (N, 2) m/s, current velocity (pins waypoint 1 = start + v dt)
    goal: jax.Array  # (N, 2) m
    active: jax.Array  # (N,) bool, robot is planned (False: padding slot, holds position)
    robot_id: jax.Array  # (N,) int32, stable id: the robot's noise is drawn from fold_in(key, id)
    c_centres: jax.Array  # (N, C, 2) m, sphere-constraint centres
    c_times: jax.Array  # (N, C) int32, waypoint index of each constraint
    c_mask: jax.Array  # (N, C) bool, slot in use
    prior_path: jax.Array | None = None  # (N, H, 2) m, the warm start: the previous plan's unexecuted remainder
    #                                      shifted to start at ``start`` (None: no prior for any robot)
    prior_mask: jax.Array | None = None  # (N,) bool, robot has a prior (with prior_path)


@struct.dataclass
class SceneInputs:
    """The world the segment is planned in."""

    humans: jax.Array  # (M, H, 2) m, predicted human positions over the horizon
    human_mask: jax.Array  # (M, H) bool, human present at that step
    world_map: Map  # static obstacles and workspace bounds


@struct.dataclass
class SampleChecks:
    """Feasibility of R sample paths (the checks of :func:`check_samples`)."""

    human_collision: jax.Array  # (R,) bool, robot-human centre distance below the collision distance
    #                             (plus the growing prediction margin), steps + sub-steps
    obstacle_collision: jax.Array  # (R,) bool, robot centre SDF below the robot radius
    out_of_bounds: jax.Array  # (R,) bool, a waypoint outside the workspace or a step above the speed limit
    constraint_violation: jax.Array  # (R,) float, remaining sphere-constraint cost (0: all honoured)
    clearance: jax.Array  # (R,) m, smallest robot-human centre distance (no margin); -1 where the
    #                       sample hits an obstacle or is out of bounds

    @property
    def feasible(self) -> jax.Array:
        """(R,) bool: no human or obstacle collision, inside the workspace, within the speed limit."""
        return ~self.human_collision & ~self.obstacle_collision & ~self.out_of_bounds


@struct.dataclass
class SampleBatch:
    """All B samples per robot and the selection among them."""

    paths: jax.Array  # (N, B, H, 2) m, every sample
    urgency: jax.Array  # (N, B) int32 waypoints, the urgency each sample was conditioned on
    human_collision: jax.Array  # (N, B) bool, robot-human collision (steps + sub-steps)
    obstacle_collision: jax.Array  # (N, B) bool, robot-obstacle collision
    out_of_bounds: jax.Array  # (N, B) bool, some waypoint leaves the workspace or some free step exceeds
    #                          SamplerConfig.plan_speed_limit (None: speed_limit)
    constraint_violation: jax.Array  # (N, B) float, remaining constraint cost (0: all spheres honoured)
    feasible: jax.Array  # (N, B) bool, no human or obstacle collision, inside the workspace, within the speed limit
    choice: jax.Array  # (N,) int32, selected sample: feasible -> smallest u; none -> largest human clearance
    path: jax.Array  # (N, H, 2) m, selected path; the held position for inactive robots, robots at
    #                 their goal (unless a human would walk into them) and robots with no feasible
    #                 sample when holding is safe
    chosen_urgency: jax.Array  # (N,) int32
    any_feasible: jax.Array  # (N,) bool, some sample of this robot was feasible
    at_goal: jax.Array  # (N,) bool, robot was already within the goal tolerance: holds position
    #                     (or, if holding would collide with a predicted human, takes a feasible sample)


def urgency_spread(start: jax.Array, goal: jax.Array, cfg: SamplerConfig, mc: ModelConfig, dt: float) -> jax.Array:
    """(N, 2), (N, 2) m -> (N, B) int32 urgencies linear in [u_min, mc.u_max), clamped to the trained range.

    u_min = lambda * min(|s - g|, delta_close) (paper "Model Inference"), raised to
    |s - g| / (max_speed * dt) so the fastest sample stays at walking speed (see
    SamplerConfig.max_speed). u_min can fall below H near the goal, and the model only knows
    [mc.u_min, mc.u_max): the clamp is explicit. dt: s, WorldConfig.dt.
    """
    u_max = mc.u_max
    d = jnp.linalg.norm(goal - start, axis=-1)
    u_lo = cfg.urgency_lambda * jnp.minimum(d, cfg.delta_close)
    u_lo = jnp.minimum(jnp.maximum(u_lo, d / (cfg.max_speed * dt)), u_max - 1)
    frac = jnp.arange(cfg.samples, dtype=jnp.float32) / cfg.samples
    u = jnp.floor(u_lo[:, None] + (u_max - u_lo[:, None]) * frac[None, :]).astype(jnp.int32)
    return jnp.clip(u, mc.u_min, mc.u_max - 1)


def pin_modes(urgency: jax.Array, max_pins: int, velocity_context: bool, context_urgency: float) -> jax.Array:
    """(R,) int32 n_pins of each sample row from its urgency (R,) int32: ``max_pins`` (1: the start;
    2: the start and the velocity), or for a model with ``ModelConfig.velocity_context`` 3
    (``diffusion.VELOCITY_IN_CONTEXT``: the velocity also in the context) where the urgency is above
    ``context_urgency`` waypoints. A sample that should reach the goal within the segment is drawn
    without it: such a model, like the walkers it learned from, keeps the speed it is given past a
    goal (``SamplerConfig.context_urgency``)."""
    n_pins = jnp.full(urgency.shape, max_pins, jnp.int32)
    if velocity_context and max_pins >= 2:
        n_pins = jnp.where(urgency > context_urgency, VELOCITY_IN_CONTEXT, n_pins).astype(jnp.int32)
    return n_pins


def sampling_steps(cfg: SamplerConfig, pcfg: TrainedModelConfig) -> int:
    """The denoising steps of the sampler; ConfigError when more are asked than the model was trained with."""
    if cfg.steps > pcfg.diffusion.steps:
        raise ConfigError(f"sampler.steps = {cfg.steps} exceeds the model's {pcfg.diffusion.steps} training "
                          "diffusion steps (a respaced schedule can only drop steps)")
    return cfg.steps


def human_collisions(paths: jax.Array, scene: SceneInputs, cfg: SamplerConfig, world: WorldConfig) -> jax.Array:
    """(R,) bool: each path (R, H, 2) m comes closer to a predicted human than the robot-human
    collision distance plus the growing prediction margin (``cfg.prediction_margin_rate`` m/s of
    look-ahead), at steps and sub-steps. With ``cfg.human_hypotheses`` = K > 1 and a
    ``cfg.human_collision_share`` above 0, a human counts only when more than that share of its K
    hypothesis rows are that close."""
    growth = cfg.prediction_margin_rate * world.dt  # m per waypoint step
    k = cfg.human_hypotheses
    if k == 1 or cfg.human_collision_share == 0.0:  # any row: one prediction per human, or the union of hypotheses
        return jax.vmap(lambda p: robot_human_collision(
            p, scene.humans, scene.human_mask, world.robot_human_distance, world.substeps, growth))(paths)
    rows = scene.humans.shape[0]
    if rows % k:
        raise ValueError(f"sampler.human_hypotheses = {k} does not divide the {rows} predicted human rows")

    def collides(p):  # a human counts when more than the share of its hypotheses are hit
        d = jax.vmap(lambda h, m: robot_human_min_distance(p, h[None], m[None], world.substeps, growth))(
            scene.humans, scene.human_mask)  # (K*M,) m
        hit = (d < world.robot_human_distance).reshape(k, rows // k)
        return jnp.any(jnp.mean(hit.astype(jnp.float32), axis=0) > cfg.human_collision_share)

    return jax.vmap(collides)(paths)


def check_samples(flat: jax.Array, scene: SceneInputs, centres: jax.Array, times: jax.Array, cmask: jax.Array,
                  cfg: SamplerConfig, world: WorldConfig, pinned: int) -> SampleChecks:
    """Feasibility checks of R sample paths (R, H, 2) m against the scene.

    centres (R, C, 2) m, times (R, C) int32, cmask (R, C) bool: each row's sphere constraints;
    pinned: leading waypoints fixed to the robot's state (the first ``pinned - 1`` steps are its
    current velocity, not the sample's choice, and are exempt from the speed limit). A sample
    collides with a human at a centre distance below ``world.robot_human_distance`` plus the
    growing prediction margin (``cfg.prediction_margin_rate`` m/s times the look-ahead).
    """
    hum = human_collisions(flat, scene, cfg, world)
    obs = jax.vmap(lambda p: robot_obstacle_collision(p, scene.world_map, world.robot_radius, world.substeps))(flat)
    viol = jax.vmap(lambda p, c, t, m: constraint_cost(p, c, t, m, cfg.constraint_radius, cfg.constraint_half_window))(
        flat, centres, times, cmask)
    # a waypoint further outside the workspace than the start (0 for a start inside it: any waypoint outside);
    # a robot the safety layer pushed out of the workspace may so plan its way back in
    outside = outside_distance(scene.world_map, flat)  # (R, H) m
    oob = jnp.any(outside > outside[:, :1], axis=-1)
    step_speed = jnp.linalg.norm(jnp.diff(flat, axis=1), axis=-1) / world.dt  # (R, H-1) m/s
    limit = cfg.speed_limit if cfg.plan_speed_limit is None else cfg.plan_speed_limit
    too_fast = jnp.any(step_speed[:, pinned - 1 :] > limit, axis=-1)
    oob = oob | too_fast
    clearance = jax.vmap(lambda p: robot_human_min_distance(p, scene.humans, scene.human_mask, world.substeps))(flat)
    clearance = jnp.where(obs | oob, -1.0, clearance)
    return SampleChecks(human_collision=hum, obstacle_collision=obs, out_of_bounds=oob, constraint_violation=viol,
                        clearance=clearance)


def join_acceleration(paths: jax.Array, dt: float) -> jax.Array:
    """(..., H, 2) m -> (...,) m/s^2: the mean |second difference| / dt^2 centred at waypoints 1, 2 and 3,
    where a sample's own motion takes over from the pinned start and velocity (the join)."""
    second = paths[..., 2:5, :] - 2.0 * paths[..., 1:4, :] + paths[..., 0:3, :]
    return jnp.mean(jnp.linalg.norm(second, axis=-1), axis=-1) / (dt * dt)


def choose_samples(feasible: jax.Array, violation: jax.Array, urgency: jax.Array,
                   clearance: jax.Array, join: jax.Array | None = None,
                   join_weight: float = 0.0) -> tuple[jax.Array, jax.Array]:
    """The selection rule over (N, B) samples -> (choice (N,) int32, any_feasible (N,) bool).

    With a feasible sample: the feasible one that honours its sphere constraints (violation
    <= 1e-6) with the smallest urgency (fastest); a feasible one that violates them ranks after
    every feasible one that does not, ties by the lowest index. With ``join`` (N, B) m/s^2 (the
    samples' :func:`join_acceleration`) and ``join_weight`` > 0, the ranking inside each of those
    groups is by urgency + join_weight * join instead: a sample that kinks at the join by 1 m/s^2
    more counts as ``join_weight`` waypoints slower. With none: the largest human clearance (the
    least bad; ``clearance`` is -1 where the sample hits an obstacle or leaves the workspace).
    """
    any_ok = jnp.any(feasible, axis=1)
    rank = jnp.where(feasible, 0, 2) + jnp.where(violation > 1e-6, 1, 0)
    if join is None or join_weight <= 0.0:
        fastest = jnp.argmin(rank * 100000 + urgency, axis=1).astype(jnp.int32)
    else:  # within the best group of each row (the rank stays first)
        best = rank == jnp.min(rank, axis=1, keepdims=True)
        score = urgency.astype(jnp.float32) + join_weight * join
        fastest = jnp.argmin(jnp.where(best, score, jnp.inf), axis=1).astype(jnp.int32)
    safest = jnp.argmax(clearance, axis=1).astype(jnp.int32)
    return jnp.where(any_ok, fastest, safest), any_ok


def guidance_gradient(scene: SceneInputs, start: jax.Array, centres: jax.Array, times: jax.Array, cmask: jax.Array,
                      scale: float, cfg: SamplerConfig, world: WorldConfig, goal: jax.Array | None = None):
    """grad_fn(x (R, H, 2) normalised) -> dJ/dx of the guidance cost of R rows (the denoiser's GradFn).

    start (R, 2) m, centres (R, C, 2) m, times (R, C) int32, cmask (R, C) bool: each row's start
    and sphere constraints; scale: m per normalised unit; goal (R, 2) m, each row's target, required
    when ``cfg.goal_relief`` is set (unused otherwise). What no sample changes (the prepared scene, the
    constraint windows, the relieved radii) is computed here, once per sampler call, not in every
    evaluation of the guidance loop. Rows are independent, so the gradient of the rows' summed
    cost is each row's own gradient.
    """
    weights, cparams = GuidanceWeights.from_config(cfg), CostParams.from_config(cfg, world)
    prepared = prepare_scene(scene.humans, scene.human_mask, scene.world_map)
    window = constraint_windows(times, cmask, scene.human_mask.shape[1], cparams)
    r_out = None
    if cfg.goal_relief is not None:
        if goal is None:
            raise ValueError("guidance_gradient: cfg.goal_relief is set; pass goal=, (R, 2) m, each row's target")
        r_out = goal_relieved_radius(prepared, goal, cfg.human_r_out, world.robot_human_distance + cfg.goal_relief)

    def summed_cost(x):
        paths = start[:, None, :] + scale * x
        return jnp.sum(batched_total_cost(paths, centres, window, prepared, weights, cparams, r_out))

    return jax.grad(summed_cost)


def build_generate(graphdef, pcfg: TrainedModelConfig, cfg: SamplerConfig, world: WorldConfig, guided: bool = True):
    """Pure function generate(params, key, query, scene) -> SampleBatch (not yet jitted)."""
    mc = pcfg.model
    horizon = mc.horizon
    scale = mc.position_scale
    sched = make_schedule(pcfg.diffusion, sampling_steps(cfg, pcfg))
    max_pins = min(pcfg.diffusion.pinned, 2)
    settings = GuidanceSettings.of(cfg)
    x0_clip = pcfg.diffusion.clip_denoised if cfg.x0_clip is None else cfg.x0_clip
    movable = movable_mask(horizon, max_pins)
    smoother = (pinned_smoother(horizon, max_pins, cfg.smoothing, cfg.smoothing_start_boost, cfg.smoothing_start_decay)
                if cfg.smoothing > 0 else None)  # the smoothed path is what gets checked, selected and executed
    # the warm start's prior covers the previous plan's remainder: waypoints 0 .. H - K - 1 of the new segment
    warm_weights = warm_start_weights(horizon, max_pins, cfg.warm_start_weight, cfg.warm_start_decay,
                                      horizon - world.execute)
    warm_on = cfg.warm_start_weight > 0 and warm_weights.any()
    prior_smooth = (prior_smoother(horizon, max_pins, cfg.smoothing, cfg.smoothing_start_boost,
                                   cfg.smoothing_start_decay, warm_weights) if warm_on else None)
    ramp_steps = (cfg.max_speed / cfg.start_acceleration / world.dt) if cfg.start_acceleration > 0 else 0.0
    context_urgency = horizon if cfg.context_urgency is None else cfg.context_urgency

    def generate(params, key, query: RobotQuery, scene: SceneInputs) -> SampleBatch:
        model = nnx.merge(graphdef, params)
        n = query.start.shape[0]
        b = cfg.samples
        at_goal = within_goal(query.start, query.goal, world.goal_tolerance)
        hold = jnp.broadcast_to(query.start[:, None, :], (n, horizon, 2))
        hold_hit = human_collisions(hold, scene, cfg, world)  # (N,) holding would be walked into by a predicted human
        escaping = at_goal & hold_hit & query.active & (cfg.escape_distance > 0)
        target = jnp.where(escaping[:, None], escape_points(query.start, scene, cfg.escape_distance,
                                                            scene.world_map), query.goal)  # (N, 2)
        if cfg.parked_yield:
            yielding = yielding_robots(hold, query, at_goal & ~escaping, cfg) & (cfg.escape_distance > 0)
            target = jnp.where(yielding[:, None], yield_points(query, cfg.escape_distance, scene.world_map), target)
            escaping = escaping | yielding
            hold_hit = hold_hit | yielding  # held_paths: it takes a feasible sample instead of holding
        query = query.replace(goal=target)  # the samples of an escaping robot head aside
        urg = urgency_spread(query.start, query.goal, cfg, mc, world.dt)  # (N, B)

        def rows(a):  # (N, ...) -> (N*B, ...)
            return jnp.repeat(a, b, axis=0)

        start_r, goal_r = rows(query.start), rows(query.goal)
        centres_r, times_r, cmask_r = rows(query.c_centres), rows(query.c_times), rows(query.c_mask)
        robot_keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(query.robot_id)
        keys = jax.vmap(lambda k: jax.random.split(k, b))(robot_keys).reshape((n * b,) + robot_keys.shape[1:])
        pin1 = rows(query.velocity) * world.dt / scale
        pins = jnp.stack([jnp.zeros_like(pin1), pin1], axis=1)[:, :max_pins]  # (R, P, 2)
        n_pins = pin_modes(urg.reshape(-1), max_pins, mc.velocity_context, context_urgency)
        goal_n = (goal_r - start_r) / mc.goal_scale

        guidance = (make_guidance(guidance_gradient(scene, start_r, centres_r, times_r, cmask_r, scale, cfg, world, goal_r),
                                  movable, scale, sched, settings) if guided else None)
        smooth = smoother
        if warm_on and query.prior_path is not None:
            use = rows(query.prior_mask & query.active & ~escaping)  # an escaping robot heads aside
            prior_n = (rows(query.prior_path) - start_r[:, None, :]) / scale
            smooth = lambda x: prior_smooth(x, prior_n, use)  # noqa: E731
        if ramp_steps > 0:
            retime = rows(query.active & ~at_goal & ~escaping)  # an escaping robot steps aside at once
            speed_now = rows(jnp.linalg.norm(query.velocity, axis=-1))  # (R,) m/s
            then = smooth

            def smooth(x):
                own = jnp.linalg.norm(x[:, 3] - x[:, 1], axis=-1) * scale / (2 * world.dt)  # the sample's speed
                return retime_start(x, speed_now / jnp.maximum(own, 1e-6), retime, ramp_steps, then)

        x = guided_sample(model, sched, keys, pins=pins, n_pins=n_pins, goal=goal_n, urgency=urg.reshape(-1),
                          horizon=horizon, guidance=guidance, smoother=smooth, clip=x0_clip,
                          solver=cfg.solver, eta=cfg.ddim_eta)
        paths = (start_r[:, None, :] + scale * x).reshape(n, b, horizon, 2)

        flat = paths.reshape(n * b, horizon, 2)
        checks = check_samples(flat, scene, centres_r, times_r, cmask_r, cfg, world, max_pins)
        if cfg.finish_pace > 0:  # the faster reading of a sample that reaches the goal, where it is feasible too
            ends_at_goal = within_goal(flat[:, -1], goal_r, world.goal_tolerance)
            moving = rows(query.active & ~at_goal & ~escaping)
            finishing = (urg.reshape(-1) <= horizon) & ends_at_goal & moving
            route = flat
            if cfg.finish_reach > 0:  # a sample that ends just short of the goal is bent onto it first
                near = cut_at_closest(flat, goal_r) if cfg.finish_pass else flat  # or one that passes it by
                short = ~ends_at_goal & within_goal(near[:, -1], goal_r, cfg.finish_reach) & moving
                route = jnp.where(short[:, None, None], bend_to_goal(near, goal_r), flat)
                finishing = finishing | short
            quick, faster = retime_finish(route, finishing, cfg.finish_pace, cfg.finish_acceleration, world.dt,
                                          cfg.finish_arrival_speed, world.goal_tolerance)
            if smoother is not None and cfg.finish_smoothing:  # a route's wiggles grow with the square of the pace
                again = start_r[:, None, :] + scale * smoother((quick - start_r[:, None, :]) / scale)
                quick = jnp.where(faster[:, None, None], again, quick)
            quick_checks = check_samples(quick, scene, centres_r, times_r, cmask_r, cfg, world, max_pins)
            take = finishing & quick_checks.feasible
            flat = jnp.where(take[:, None, None], quick, flat)
            checks = jax.tree.map(lambda q, c: jnp.where(take, q, c), quick_checks, checks)
            paths = flat.reshape(n, b, horizon, 2)
        checks = jax.tree.map(lambda a: a.reshape(n, b), checks)
        feasible = checks.feasible
        join = join_acceleration(paths, world.dt) if cfg.join_weight > 0 else None  # (N, B) m/s^2
        choice, any_ok = choose_samples(feasible, checks.constraint_violation, urg, checks.clearance,
                                        join, cfg.join_weight)
        chosen = jnp.take_along_axis(paths, choice[:, None, None, None], axis=1)[:, 0]
        path = held_paths(chosen, hold, at_goal=at_goal, hold_hit=hold_hit, any_feasible=any_ok, active=query.active)
        return SampleBatch(
            paths=paths, urgency=urg, human_collision=checks.human_collision,
            obstacle_collision=checks.obstacle_collision, out_of_bounds=checks.out_of_bounds,
            constraint_violation=checks.constraint_violation, feasible=feasible, choice=choice, path=path,
            chosen_urgency=jnp.take_along_axis(urg, choice[:, None], axis=1)[:, 0],
            any_feasible=any_ok, at_goal=at_goal,
        )

    return generate


def retime_start(x: jax.Array, ratio: jax.Array, use: jax.Array, ramp_steps: float, smooth=None) -> jax.Array:
    """Rows of x (R, H, 2) where ``use`` (R,) retimed to start at ``ratio`` (R,) in [0, 1] of their own
    speed, then ``smooth`` (or None) on all rows.

    Row r is read at the times tau(t) = 1 + q s + s^2 / (2 T) for s = t - 1 <= T (1 - q) and
    1 + s - T (1 - q)^2 / 2 after (q = ratio[r], T = ``ramp_steps`` waypoints; waypoints 0 and 1
    are the pins; linear interpolation, the last waypoint held past the end): the same route, its
    speed growing linearly from q times the sample's to the sample's own, instead of jumping at
    the first free waypoint. With q the robot's speed over the sample's, the speed is continuous
    at the join and a robot at rest (q = 0) speeds up at about max_speed / (T dt); q = 1 leaves
    the row as it is.
    """
    h = x.shape[1]
    s = jnp.arange(h, dtype=x.dtype)[None, :] - 1.0  # (1, H)
    q = jnp.clip(ratio, 0.0, 1.0)[:, None]  # (R, 1)
    knee = ramp_steps * (1.0 - q)
    tau = 1.0 + jnp.where(s <= knee, q * s + s**2 / (2 * ramp_steps), s - ramp_steps * (1.0 - q) ** 2 / 2)
    tau = jnp.clip(jnp.where(s < 0, 0.0, tau), 0.0, h - 1.0)  # (R, H)
    lo = jnp.floor(tau).astype(jnp.int32)
    hi = jnp.minimum(lo + 1, h - 1)
    frac = (tau - lo)[..., None]
    at = lambda i: jnp.take_along_axis(x, i[..., None], axis=1)  # noqa: E731
    retimed = at(lo) * (1 - frac) + at(hi) * frac
    x = jnp.where(use[:, None, None], retimed, x)
    return x if smooth is None else smooth(x)


def cut_at_closest(paths: jax.Array, goals: jax.Array) -> jax.Array:
    """(R, H, 2) m: each path up to its waypoint closest to its goal (R, 2) m (from waypoint 1 on;
    the first of equals), held there to the end. A path that ends closest is unchanged."""
    h = paths.shape[1]
    dist = jnp.linalg.norm(paths[:, 1:] - goals[:, None, :], axis=-1)  # (R, H - 1)
    k = 1 + jnp.argmin(dist, axis=1)  # (R,)
    closest = jnp.take_along_axis(paths, k[:, None, None], axis=1)  # (R, 1, 2)
    after = jnp.arange(h)[None, :, None] > k[:, None, None]
    return jnp.where(after, closest, paths)


def bend_to_goal(paths: jax.Array, goals: jax.Array) -> jax.Array:
    """(R, H, 2) m: each path shifted onto its goal (R, 2) m at its end, by (goal - end) times a weight
    growing linearly from 0 at waypoint 1 (the pins stay) to 1 at the last waypoint."""
    h = paths.shape[1]
    weight = jnp.clip((jnp.arange(h, dtype=paths.dtype) - 1.0) / max(h - 2, 1), 0.0, 1.0)  # (H,)
    return paths + weight[None, :, None] * (goals - paths[:, -1])[:, None, :]


def retime_finish(paths: jax.Array, use: jax.Array, speed: float, acceleration: float, dt: float,
                  arrival_speed: float = 0.0, arrival_distance: float = 0.0) -> tuple[jax.Array, jax.Array]:
    """Rows of paths (R, H, 2) m where ``use`` (R,) driven along their own route to their last
    waypoint with a speed profile of their own, then held there.

    Waypoints 0 and 1 (the pins: the robot's position and velocity) stay. From waypoint 1 on, the
    row's route (its polyline, by arc length) is followed at a speed that starts at the robot's
    (the pinned step's), changes at ``acceleration`` m/s^2 toward ``speed`` m/s, cruises, and
    brakes at the same rate to ``arrival_speed`` m/s at ``arrival_distance`` m (of route) before
    the end, which it then covers at that speed (a trapezoid; a triangle on a short route; a robot
    already faster than ``speed`` cruises at its own speed and brakes, harder if it must). The
    execution stops a robot where it comes within the goal tolerance, so with that tolerance as
    ``arrival_distance`` the stop is from ``arrival_speed``. A row is only changed where the
    profile reaches the end sooner than the row itself (at waypoint H - 1): the same route, only
    sooner.

    Returns (paths (R, H, 2) m, changed (R,) bool: the rows driven faster).
    """
    h = paths.shape[1]
    seg = jnp.linalg.norm(jnp.diff(paths, axis=1), axis=-1)  # (R, H-1) m
    cum = jnp.concatenate([jnp.zeros_like(seg[:, :1]), jnp.cumsum(seg, axis=1)], axis=1)  # (R, H) arc length
    rest = jnp.maximum(cum[:, -1] - cum[:, 1], 0.0)  # m from waypoint 1 to the end
    creep = jnp.minimum(arrival_distance, rest)  # m covered at the arrival speed
    ve = jnp.where(creep > 0, jnp.maximum(arrival_speed, 1e-3), 0.0)
    main = rest - creep  # m of the trapezoid
    v0 = seg[:, 0] / dt  # m/s, the pinned step
    a = acceleration
    top = jnp.maximum(v0, speed)
    peak = jnp.minimum(top, jnp.sqrt(a * main + (v0**2 + ve**2) / 2.0))  # a triangle where the route is short
    peak = jnp.maximum(peak, jnp.maximum(v0, ve))  # too fast to speed up at all: brake only
    up_t = (peak - v0) / a
    up_d = (v0 + peak) / 2.0 * up_t
    down_d = jnp.minimum((peak**2 - ve**2) / (2.0 * a), jnp.maximum(main - up_d, 0.0))  # harder if it must
    decel = (peak**2 - ve**2) / (2.0 * jnp.maximum(down_d, 1e-9))
    cruise_d = jnp.maximum(main - up_d - down_d, 0.0)
    cruise_t = cruise_d / jnp.maximum(peak, 1e-9)
    down_t = jnp.where(down_d > 0, (peak - ve) / jnp.maximum(decel, 1e-9), 0.0)
    main_t = up_t + cruise_t + down_t
    total_t = main_t + jnp.where(creep > 0, creep / jnp.maximum(ve, 1e-9), 0.0)  # s from waypoint 1 to the end
    tau = (jnp.arange(h, dtype=paths.dtype)[None, :] - 1.0) * dt  # (1, H) s after waypoint 1
    c = lambda v: v[:, None]  # noqa: E731
    u = tau - c(up_t + cruise_t)  # s into the braking
    travelled = jnp.where(
        tau <= c(up_t), c(v0) * tau + a * tau**2 / 2.0,
        jnp.where(tau <= c(up_t + cruise_t), c(up_d) + c(peak) * (tau - c(up_t)),
                  jnp.where(tau <= c(main_t), c(up_d + cruise_d) + c(peak) * u - c(decel) * u**2 / 2.0,
                            c(main) + c(ve) * (tau - c(main_t)))))
    travelled = jnp.where(tau >= c(total_t), c(rest), jnp.clip(travelled, 0.0, c(rest)))
    arc = jnp.where(tau < 0, 0.0, c(cum[:, 1]) + travelled)  # (R, H) arc length of each new waypoint

    def along(route_cum, route, targets):  # a point at each target arc length on one route
        i = jnp.clip(jnp.searchsorted(route_cum, targets, side="right") - 1, 0, h - 2)
        span = jnp.maximum(route_cum[i + 1] - route_cum[i], 1e-9)
        frac = jnp.clip((targets - route_cum[i]) / span, 0.0, 1.0)[:, None]
        return route[i] * (1 - frac) + route[i + 1] * frac

    quick = jax.vmap(along)(cum, paths, arc)
    quick = quick.at[:, :2].set(paths[:, :2])  # the pins, exactly
    sooner = total_t < (h - 2) * dt - 1e-6
    changed = use & sooner
    return jnp.where(changed[:, None, None], quick, paths), changed


def held_paths(chosen: jax.Array, hold: jax.Array, *, at_goal, hold_hit, any_feasible, active) -> jax.Array:
    """(N, H, 2) m: the chosen sample, or the held position ``hold`` where a robot holds.

    A robot at its goal holds, unless a (non-reactive) human would walk into it and some sample
    (drawn toward an escape point, see :func:`escape_points`) avoids that: then it steps aside
    and the goal pulls it back next segment. A robot with no feasible sample stops if stopping
    is safe (the paper halts there). Inactive padding slots hold.
    """
    evade = at_goal & hold_hit & any_feasible
    holding = (at_goal & ~evade) | ~active | (~any_feasible & ~hold_hit)
    return jnp.where(holding[:, None, None], hold, chosen)


ASIDE_INSET = 0.5  # m: a point a robot steps aside to stays this far inside the workspace bounds


def inside_workspace(points: jax.Array, world_map: Map) -> jax.Array:
    """(..., 2) m points clipped to ASIDE_INSET m inside the workspace bounds (escape and yield points)."""
    return jnp.clip(points, world_map.bounds[:2] + ASIDE_INSET, world_map.bounds[2:] - ASIDE_INSET)


def yielding_robots(hold: jax.Array, query: RobotQuery, parked: jax.Array, cfg: SamplerConfig) -> jax.Array:
    """(N,) bool: parked robots (``parked`` (N,) bool, at the goal and active) whose held position
    ``hold`` (N, H, 2) m breaks one of their sphere constraints (SamplerConfig.parked_yield: the
    search constrained a parked robot, so another one needs its place)."""
    violation = jax.vmap(lambda p, c, t, m: constraint_cost(p, c, t, m, cfg.constraint_radius,
                                                            cfg.constraint_half_window))(
        hold, query.c_centres, query.c_times, query.c_mask)
    return parked & query.active & (violation > 1e-6)


def yield_points(query: RobotQuery, distance: float, world_map: Map) -> jax.Array:
    """(N, 2) m: for each robot, a point ``distance`` m aside of the robot that needs its place.

    A sphere constraint is centred on the other robot's waypoint where it first came too close, so
    the other robot approaches along (start - centre), taking the mean centre of the robot's
    constraints (+x where the two coincide). The point lies perpendicular to that, on the side with
    more room from the obstacles (the +90 degree side on a tie), kept 0.5 m inside the workspace.
    """
    weight = query.c_mask.astype(query.start.dtype)  # (N, C)
    centre = jnp.sum(query.c_centres * weight[..., None], axis=1) / jnp.maximum(weight.sum(axis=1), 1.0)[:, None]
    approach = query.start - centre
    length = jnp.linalg.norm(approach, axis=-1, keepdims=True)
    unit = jnp.where(length > 1e-3, approach / jnp.maximum(length, 1e-3), jnp.array([1.0, 0.0], approach.dtype))
    normal = jnp.stack([-unit[:, 1], unit[:, 0]], axis=-1)  # (N, 2), +90 degrees
    left = inside_workspace(query.start + distance * normal, world_map)
    right = inside_workspace(query.start - distance * normal, world_map)
    room_left, room_right = sdf(world_map, left), sdf(world_map, right)
    return jnp.where((room_right > room_left)[:, None], right, left)


def escape_points(start: jax.Array, scene: SceneInputs, distance: float, world_map: Map) -> jax.Array:
    """(N, 2) m: for each robot, a point ``distance`` m aside of its most threatening human's line.

    The threat is the predicted human waypoint closest to the robot's (held) position over the
    horizon; the point lies perpendicular to that human's velocity there, on the robot's side of
    the human's line (the side the robot already is on, so it clears the line fastest), and is
    kept inside the workspace. With no present human the robot's own position is returned.
    """
    humans, mask = scene.humans, scene.human_mask  # (M, H, 2), (M, H)
    if humans.shape[0] == 0:
        return start

    def one(s):
        d = jnp.linalg.norm(humans - s, axis=-1)
        d = jnp.where(mask, d, jnp.inf)  # (M, H)
        flat = jnp.argmin(d)
        j, t = flat // d.shape[1], flat % d.shape[1]
        t0, t1 = jnp.maximum(t - 1, 0), jnp.minimum(t + 1, d.shape[1] - 1)
        v = humans[j, t1] - humans[j, t0]
        away = s - humans[j, t]
        speed = jnp.linalg.norm(v)
        normal = jnp.where(speed > 1e-6, jnp.stack([-v[1], v[0]]) / jnp.maximum(speed, 1e-6), away)
        side = jnp.where(jnp.dot(away, normal) < 0, -1.0, 1.0)
        unit = side * normal / jnp.maximum(jnp.linalg.norm(normal), 1e-6)
        point = inside_workspace(s + distance * unit, world_map)
        return jnp.where(jnp.isfinite(d[j, t]), point, s)

    return jax.vmap(one)(start)


@functools.lru_cache(maxsize=64)
def compiled_generate(graphdef, pcfg: TrainedModelConfig, cfg: SamplerConfig, world: WorldConfig, guided: bool = True):
    """The jitted sampler for one (model, sampler config, world config): built once, reused."""
    return jax.jit(build_generate(graphdef, pcfg, cfg, world, guided))


def make_query(
    start,
    goal,
    velocity=None,
    *,
    active=None,
    robot_id=None,
    constraints=None,
    slots: int | None = None,
    bounds=None,
) -> RobotQuery:
    """Validated :class:`RobotQuery` from plain arrays (N robots).

    constraints: None or a list (length N) of lists of (x, y, t) sphere constraints per robot.
    Raises InputError naming the field for NaN, wrong shapes, positions outside ``bounds`` or
    more constraints than ``slots`` (default: SamplerConfig.constraint_slots); bounds default to
    WorldConfig.workspace.
    """
    slots = SamplerConfig().constraint_slots if slots is None else slots
    bounds = WorldConfig().workspace if bounds is None else bounds
    s, g, v = robot_arrays(start, goal, velocity, names=("start", "goal", "velocity"))
    n = s.shape[0]
    check_in_bounds("start", s, bounds)
    check_in_bounds("goal", g, bounds)
    act = np.ones(n, bool) if active is None else as_array("active", active, (n,), bool)
    rid = np.arange(n, dtype=np.int32) if robot_id is None else as_array("robot_id", robot_id, (n,), np.int32)
    centres = np.zeros((n, slots, 2), np.float32)
    times = np.zeros((n, slots), np.int32)
    mask = np.zeros((n, slots), bool)
    if constraints is not None:
        if len(constraints) != n:
            raise InputError(f"constraints: expected one list per robot ({n}), got {len(constraints)}")
        for i, cons in enumerate(constraints):
            if len(cons) > slots:
                raise InputError(f"constraints[{i}]: {len(cons)} constraints exceed the {slots} slots per robot")
            for j, c in enumerate(cons):
                arr = as_array(f"constraints[{i}][{j}]", c, (3,))
                check_finite(f"constraints[{i}][{j}]", arr)
                centres[i, j], times[i, j], mask[i, j] = arr[:2], int(arr[2]), True
    return RobotQuery(
        start=jnp.asarray(s), velocity=jnp.asarray(v), goal=jnp.asarray(g), active=jnp.asarray(act),
        robot_id=jnp.asarray(rid), c_centres=jnp.asarray(centres), c_times=jnp.asarray(times), c_mask=jnp.asarray(mask),
    )


def make_scene(humans=None, human_mask=None, world_map=None, horizon: int | None = None) -> SceneInputs:
    """Validated :class:`SceneInputs`; humans (M, H, 2) m (M may be 0), world_map a Map or a name.

    horizon: H when humans is None (default WorldConfig.horizon).
    """
    from mrrd_jax.world.maps import get_map

    horizon = WorldConfig().horizon if horizon is None else horizon

    m = get_map("empty" if world_map is None else world_map)
    if humans is None:
        hum = np.zeros((0, horizon, 2), np.float32)
    else:
        hum = as_array("humans", humans, (None, horizon, 2))
        check_finite("humans", hum)
    mask = np.ones(hum.shape[:2], bool) if human_mask is None else as_array("human_mask", human_mask, hum.shape[:2], bool)
    return SceneInputs(humans=jnp.asarray(hum), human_mask=jnp.asarray(mask), world_map=m)


def select_rows(query: RobotQuery, idx) -> RobotQuery:
    return jax.tree.map(lambda a: a[np.asarray(idx)], query)


def generate_sequential(fn, params, key, query: RobotQuery, scene: SceneInputs) -> SampleBatch:
    """The paper's "no parallelization" ablation: the same compiled sampler, robot by robot."""
    outs = [fn(params, key, select_rows(query, [i]), scene) for i in range(query.start.shape[0])]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *outs)
