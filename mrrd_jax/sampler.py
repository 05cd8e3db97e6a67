"""Reverse diffusion over a batch of independent rows (robots x urgencies).

:func:`denoise` runs the ancestral sampler with ``lax.scan`` over the kept steps of a
(possibly respaced) schedule. Each row draws its noise from its own key, so a row's sample
depends only on its key and its own inputs, never on which other rows share the batch.
An optional ``guide(x, k)`` returns a shift of the posterior mean (guidance, issue 3).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from mrrd_jax.diffusion import EpsFn, Schedule, apply_pins, reverse_step

# guide(x (B,H,2) normalised, k () int32 sampling-step index) -> mean shift (B,H,2)
GuideFn = Callable[[jax.Array, jax.Array], jax.Array]


def row_noise(keys: jax.Array, num_steps: int, horizon: int) -> tuple[jax.Array, jax.Array]:
    """Per-row initial noise (B, H, 2) and per-step noise (K, B, H, 2) from keys (B,)."""

    def one(key):
        k_init, k_steps = jax.random.split(key)
        return (
            jax.random.normal(k_init, (horizon, 2)),
            jax.random.normal(k_steps, (num_steps, horizon, 2)),
        )

    x_init, steps = jax.vmap(one)(keys)
    return x_init, jnp.swapaxes(steps, 0, 1)


def denoise(
    eps_fn: EpsFn,
    sched: Schedule,
    keys: jax.Array,
    pins: jax.Array,
    n_pins: jax.Array,
    goal: jax.Array,
    urgency: jax.Array,
    horizon: int,
    guide: GuideFn | None = None,
    clip: float = 0.0,
) -> jax.Array:
    """Sample normalised paths.

    keys: (B,) PRNG keys, one per row; pins: (B, P, 2) normalised pinned waypoints;
    n_pins: (B,) int32 pins used per row; goal: (B, 2) normalised; urgency: (B,) int32.
    Returns (B, H, 2) normalised paths (row b starts at pins[b, 0]).
    """
    b = keys.shape[0]
    x_init, noises = row_noise(keys, sched.num_steps, horizon)
    x = apply_pins(x_init, pins, n_pins)

    def body(x, inputs):
        k, noise = inputs
        t = jnp.full((b,), sched.timesteps[k], jnp.int32)
        eps = eps_fn(x, t, goal, urgency, n_pins)
        shift = guide(x, k) if guide is not None else 0.0
        return reverse_step(x, eps, sched, k, noise, pins, n_pins, shift, clip), None

    ks = jnp.arange(sched.num_steps - 1, -1, -1, dtype=jnp.int32)
    x, _ = jax.lax.scan(body, x, (ks, noises[::-1]))
    return x


# ----------------------------------------------------------------------------------------
# Guided sampling over robots x urgencies
# ----------------------------------------------------------------------------------------

import functools  # noqa: E402

import numpy as np  # noqa: E402
from flax import nnx, struct  # noqa: E402

from mrrd_jax.collisions import robot_human_collision, robot_human_min_distance, robot_obstacle_collision  # noqa: E402
from mrrd_jax.config import ModelConfig, PlannerConfig, SamplerConfig, WorldConfig  # noqa: E402
from mrrd_jax.costs import CostParams, GuidanceWeights, constraint_cost, total_cost  # noqa: E402
from mrrd_jax.diffusion import make_schedule  # noqa: E402
from mrrd_jax.validation import InputError, as_array, check_finite, check_in_bounds, robot_arrays  # noqa: E402
from mrrd_jax.world.maps import Map, inside_bounds  # noqa: E402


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


@struct.dataclass
class SceneInputs:
    """The world the segment is planned in."""

    humans: jax.Array  # (M, H, 2) m, predicted human positions over the horizon
    human_mask: jax.Array  # (M, H) bool, human present at that step
    world_map: Map  # static obstacles and workspace bounds


@struct.dataclass
class SampleBatch:
    """All B samples per robot and the selection among them."""

    paths: jax.Array  # (N, B, H, 2) m, every sample
    urgency: jax.Array  # (N, B) int32 waypoints, the urgency each sample was conditioned on
    human_collision: jax.Array  # (N, B) bool, robot-human collision (steps + sub-steps)
    obstacle_collision: jax.Array  # (N, B) bool, robot-obstacle collision
    out_of_bounds: jax.Array  # (N, B) bool, some waypoint leaves the workspace or some step exceeds
    #                          SamplerConfig.speed_limit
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


def urgency_spread(start: jax.Array, goal: jax.Array, cfg: SamplerConfig, mc: ModelConfig, dt: float = 0.1) -> jax.Array:
    """(N, 2), (N, 2) -> (N, B) int32 urgencies linear in [u_min, u_max), clamped to training range.

    u_min = lambda * min(|s - g|, delta_close) (paper "Model Inference"), raised to
    |s - g| / (max_speed * dt) so the fastest sample stays at walking speed (see
    SamplerConfig.max_speed). u_min can fall below H near the goal, and the model only knows
    [mc.u_min, mc.u_max): the clamp is explicit.
    """
    d = jnp.linalg.norm(goal - start, axis=-1)
    u_lo = cfg.urgency_lambda * jnp.minimum(d, cfg.delta_close)
    u_lo = jnp.minimum(jnp.maximum(u_lo, d / (cfg.max_speed * dt)), cfg.u_max - 1)
    frac = jnp.arange(cfg.samples, dtype=jnp.float32) / cfg.samples
    u = jnp.floor(u_lo[:, None] + (cfg.u_max - u_lo[:, None]) * frac[None, :]).astype(jnp.int32)
    return jnp.clip(u, mc.u_min, mc.u_max - 1)


def second_differences(horizon: int) -> np.ndarray:
    """(H - 2, H) float64 matrix D2 with (D2 x)_i = x_i - 2 x_{i+1} + x_{i+2}."""
    d2 = np.zeros((horizon - 2, horizon))
    for i in range(horizon - 2):
        d2[i, i : i + 3] = (1.0, -2.0, 1.0)
    return d2


def smoothing_matrices(horizon: int, pinned: int, lam: float, start_boost: float = 0.0,
                       start_decay: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Whittaker smoother with the first ``pinned`` waypoints fixed.

    Minimises |x_F - y_F|^2 + lam sum_i w_i (D2 x)_i^2 over the free waypoints F (D2: second
    differences over the whole path, pinned values included), so x_F = A y_F + B x_P, with
    w_i = 1 + start_boost * exp(-i / start_decay): the rows next to the pinned start weigh
    more, so the path leaves the pins with the robot's velocity instead of kinking where the
    first free waypoint of a new segment does not quite continue it (measured: that kink was
    most of the executed acceleration, see SamplerConfig.smoothing_start_boost). Constants and
    straight lines pass unchanged (D2 annihilates them), so it commutes with the
    start-offset/scale map. Returns A (F, F) and B (F, P) as float32.
    """
    d2 = second_differences(horizon)
    w = 1.0 + start_boost * np.exp(-np.arange(horizon - 2) / max(start_decay, 1e-6))
    dp, df = d2[:, :pinned], d2[:, pinned:]
    a = np.linalg.inv(np.eye(horizon - pinned) + lam * df.T @ (w[:, None] * df))
    b = -lam * a @ df.T @ (w[:, None] * dp)
    return a.astype(np.float32), b.astype(np.float32)


def smooth_paths(x: jax.Array, a: np.ndarray, b: np.ndarray) -> jax.Array:
    """x (R, H, 2) -> smoothed copy; the leading P = b.shape[1] waypoints are kept exactly."""
    p = b.shape[1]
    free = jnp.einsum("ij,rjd->rid", a, x[:, p:]) + jnp.einsum("ij,rjd->rid", b, x[:, :p])
    return jnp.concatenate([x[:, :p], free], axis=1)


def clip_per_waypoint(g: jax.Array, max_norm: float = 1.0) -> jax.Array:
    """(..., H, 2) gradient with every waypoint's vector clipped to norm ``max_norm``."""
    n = jnp.sqrt(jnp.sum(g * g, axis=-1, keepdims=True) + 1e-12)
    return g * jnp.minimum(1.0, max_norm / n)


def _cost_params(cfg: SamplerConfig, world: WorldConfig) -> tuple[GuidanceWeights, CostParams]:
    weights = GuidanceWeights(constraint=cfg.weight_constraint, human=cfg.weight_human, obstacle=cfg.weight_obstacle)
    params = CostParams(
        constraint_radius=cfg.constraint_radius,
        constraint_half_window=cfg.constraint_half_window,
        robot_radius=world.robot_radius,
        obstacle_margin=cfg.obstacle_margin,
    )
    return weights, params


def build_generate(graphdef, pcfg: PlannerConfig, cfg: SamplerConfig, world: WorldConfig, guided: bool = True):
    """Pure function generate(params, key, query, scene) -> SampleBatch (not yet jitted)."""
    mc = pcfg.model
    horizon = mc.horizon
    scale = mc.position_scale
    sched = make_schedule(pcfg.diffusion, min(cfg.steps, pcfg.diffusion.steps))
    n_guided = int(np.ceil(sched.num_steps * cfg.guide_fraction))
    weights, cparams = _cost_params(cfg, world)
    max_pins = min(pcfg.diffusion.pinned, 2)

    growth = cfg.prediction_margin_rate * world.dt  # m per waypoint step
    collide_h = jax.vmap(lambda p, scene: robot_human_collision(
        p, scene.humans, scene.human_mask, world.robot_human_distance, world.substeps, growth), in_axes=(0, None))

    def generate(params, key, query: RobotQuery, scene: SceneInputs) -> SampleBatch:
        model = nnx.merge(graphdef, params)
        n = query.start.shape[0]
        b = cfg.samples
        at_goal = jnp.linalg.norm(query.goal - query.start, axis=-1) < world.goal_tolerance
        hold = jnp.broadcast_to(query.start[:, None, :], (n, horizon, 2))
        hold_hit = collide_h(hold, scene)  # (N,) holding would be walked into by a predicted human
        escaping = at_goal & hold_hit & query.active & (cfg.escape_distance > 0)
        target = jnp.where(escaping[:, None], escape_points(query.start, scene, cfg.escape_distance,
                                                            scene.world_map), query.goal)  # (N, 2)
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
        n_pins = jnp.full((n * b,), max_pins, jnp.int32)
        goal_n = (goal_r - start_r) / mc.goal_scale

        def cost_of_normalised(x, start, centres, times, cmask):
            return total_cost(
                start + scale * x, centres=centres, times=times, constraint_mask=cmask,
                humans=scene.humans, human_mask=scene.human_mask, world_map=scene.world_map,
                weights=weights, params=cparams,
            )

        grad_rows = jax.vmap(jax.grad(cost_of_normalised))
        movable = (jnp.arange(horizon) >= max_pins).astype(jnp.float32)[None, :, None]

        def descend(x, step_m):
            """Inner gradient steps; returns the moved x (normalised units)."""

            def one(_, x):
                g_world = grad_rows(x, start_r, centres_r, times_r, cmask_r) / scale
                move_world = -step_m * clip_per_waypoint(g_world)
                return x + movable * move_world / scale

            return jax.lax.fori_loop(0, cfg.guidance_inner_steps, one, x)

        def guide(x, k):
            def shift(x):
                step_m = cfg.guidance_step
                if cfg.scale_by_variance:
                    step_m = step_m * sched.posterior_variance[k] * scale**2
                return descend(x, step_m) - x

            return jax.lax.cond(k < n_guided, shift, jnp.zeros_like, x)

        x = denoise(model, sched, keys, pins, n_pins, goal_n, urg.reshape(-1), horizon,
                    guide=guide if guided else None, clip=pcfg.diffusion.clip_denoised)
        if guided and cfg.final_guidance_steps > 0:
            def final(_, x):
                return descend(x, cfg.guidance_step)
            x = jax.lax.fori_loop(0, cfg.final_guidance_steps, final, x)
        if cfg.smoothing > 0:
            # the smoothed path is what gets checked, selected and executed
            x = smooth_paths(x, *smoothing_matrices(horizon, max_pins, cfg.smoothing,
                                                      cfg.smoothing_start_boost, cfg.smoothing_start_decay))
        paths = (start_r[:, None, :] + scale * x).reshape(n, b, horizon, 2)

        collide_o = jax.vmap(lambda p: robot_obstacle_collision(p, scene.world_map, world.robot_radius, world.substeps))
        violation = jax.vmap(lambda p, c, t, m: constraint_cost(p, c, t, m, cfg.constraint_radius, cfg.constraint_half_window))
        flat = paths.reshape(n * b, horizon, 2)
        hum = collide_h(flat, scene).reshape(n, b)
        obs = collide_o(flat).reshape(n, b)
        viol = violation(flat, centres_r, times_r, cmask_r).reshape(n, b)
        oob = ~jnp.all(inside_bounds(scene.world_map, flat), axis=-1).reshape(n, b)
        step_speed = jnp.linalg.norm(jnp.diff(flat, axis=1), axis=-1) / world.dt  # (R, H-1) m/s
        # the pinned first step is the robot's current velocity, not the sample's choice
        too_fast = jnp.any(step_speed[:, max_pins - 1 :] > cfg.speed_limit, axis=-1).reshape(n, b)
        oob = oob | too_fast
        feasible = ~hum & ~obs & ~oob
        any_ok = jnp.any(feasible, axis=1)
        rank = jnp.where(feasible, 0, 2) + jnp.where(viol > 1e-6, 1, 0)
        fastest = jnp.argmin(rank * 100000 + urg, axis=1).astype(jnp.int32)
        # with no feasible sample, the least bad one: the largest clearance from the humans
        clearance = jax.vmap(lambda p: robot_human_min_distance(p, scene.humans, scene.human_mask, world.substeps))(flat)
        clearance = jnp.where(obs | oob, -1.0, clearance.reshape(n, b))
        safest = jnp.argmax(clearance, axis=1).astype(jnp.int32)
        choice = jnp.where(any_ok, fastest, safest)
        chosen = jnp.take_along_axis(paths, choice[:, None, None, None], axis=1)[:, 0]
        # a robot at its goal holds, unless a (non-reactive) human would walk into it and some
        # sample (drawn toward an escape point, see escape_points) avoids that: then it steps
        # aside and the goal pulls it back next segment.
        # A robot with no feasible sample stops if stopping is safe (the paper halts there).
        evade = at_goal & hold_hit & any_ok
        holding = (at_goal & ~evade) | ~query.active | (~any_ok & ~hold_hit)
        path = jnp.where(holding[:, None, None], hold, chosen)
        return SampleBatch(
            paths=paths, urgency=urg, human_collision=hum, obstacle_collision=obs, out_of_bounds=oob,
            constraint_violation=viol, feasible=feasible, choice=choice, path=path,
            chosen_urgency=jnp.take_along_axis(urg, choice[:, None], axis=1)[:, 0],
            any_feasible=any_ok, at_goal=at_goal,
        )

    return generate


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
        point = s + distance * unit
        lo, hi = world_map.bounds[:2] + 0.5, world_map.bounds[2:] - 0.5
        point = jnp.clip(point, lo, hi)
        return jnp.where(jnp.isfinite(d[j, t]), point, s)

    return jax.vmap(one)(start)


@functools.lru_cache(maxsize=64)
def compiled_generate(graphdef, pcfg: PlannerConfig, cfg: SamplerConfig, world: WorldConfig, guided: bool = True):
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
    slots: int = 8,
    bounds=(-10.0, -10.0, 10.0, 10.0),
) -> RobotQuery:
    """Validated :class:`RobotQuery` from plain arrays (N robots).

    constraints: None or a list (length N) of lists of (x, y, t) sphere constraints per robot.
    Raises InputError naming the field for NaN, wrong shapes, positions outside ``bounds`` or
    more constraints than ``slots``.
    """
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


def make_scene(humans=None, human_mask=None, world_map=None, horizon: int = 32) -> SceneInputs:
    """Validated :class:`SceneInputs`; humans (M, H, 2) m (M may be 0), world_map a Map or a name."""
    from mrrd_jax.world.maps import get_map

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
