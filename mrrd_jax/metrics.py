"""Metrics of executed MRRD trials (the paper's "Crowds in Empty Map" metrics).

Everything is computed from the EXECUTED robot trajectories (``Rollout.positions``), never from
the plans. One trial has N robot slots and T = L + 1 positions per robot (index 0 = start,
dt = 0.1 s between positions, L = I * K = 176 by default) and M human slots over the same T
steps.

Layers:

* :func:`trial_metrics_arrays` -- pure jnp core for ONE trial returning :class:`TrialArrays`
  (a flat NamedTuple of scalar arrays). Jit it with ``static_argnames=("world",
  "personal_space")`` and vmap it over trials (:func:`batch_rollout_metrics` does both).
* :func:`trial_metrics` -- validating Python wrapper returning a dict of Python floats/bools,
  plus the host-side planning-time metrics (:func:`planning_metrics`) and ``halted``.
* :func:`rollout_metrics` / :func:`batch_rollout_metrics` -- the same from a ``Rollout`` and its
  ``Scenario``.
* :func:`summarize` -- aggregate over ALL trials (failed ones included);
  :func:`markdown_table` -- one row of the paper's Table I-IV metrics.
* :func:`json_safe` -- a record as strict JSON data for the result files.

Metrics without a value: in Python a metric with no value is NaN (e.g. ``arrival_speed`` when
no robot arrived) or +inf (``min_obstacle_sdf`` on a map without obstacles). JSON has neither,
so the result files (``trials.jsonl``, ``summary.json``, the demo's ``metrics.json``) write such a
value as ``null`` and say why in a top-level ``"nulls"`` map, ``{dotted key: reason}`` (e.g.
``{"min_obstacle_sdf": "no obstacle on the map", "metrics.tp": "no planning call was timed"}``;
a list holding nulls, such as ``planning_times``, is named once). The reasons are
:data:`NULL_REASONS` (per trial) and :data:`SUMMARY_NULL_REASONS` (means over trials). A null
that is not in ``"nulls"`` was None to begin with: not applicable (e.g. ``safety`` of a baseline).

Collision semantics (from ``WorldConfig``), checked at every step and at ``world.substeps`` linear
sub-steps per step (:func:`mrrd_jax.collisions.densify`), over the whole trial (also after a
robot has arrived: it is still physically there):

* robot-robot: centre distance < 2 * robot_radius = 0.30 m between two real robots;
* robot-human: centre distance < robot_radius + human_radius = 0.45 m to a PRESENT human
  (a sub-step between two steps counts only if the human is present at both);
* robot-obstacle: SDF(robot centre) < robot_radius = 0.15 m.

Masked robot slots (robot_mask False) and absent humans never count in any metric.
"""

from __future__ import annotations

import functools
import math
from typing import Mapping, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mrrd_jax.collisions import densify, densify_mask, pairwise_min_distance, robot_obstacle_min_clearance
from mrrd_jax.config import WorldConfig
from mrrd_jax.status import STATUS_HOLDING
from mrrd_jax.validation import InputError, as_array, check_finite
from mrrd_jax.world.maps import NO_OBSTACLE_DISTANCE, Map

__all__ = [
    "acceleration_norms",
    "NULL_REASONS",
    "PERSONAL_SPACE",
    "SUMMARY_NULL_REASONS",
    "TrialArrays",
    "batch_rollout_metrics",
    "collision_semantics",
    "halted_from_status",
    "json_safe",
    "markdown_table",
    "planning_metrics",
    "rollout_metrics",
    "summarize",
    "trial_metrics",
    "trial_metrics_arrays",
]

PERSONAL_SPACE = 1.2  # m, outer edge of the personal-space band [collision distance, this)
SEEN_STEPS = 2  # steps (0.2 s): a collision that begins within this long of the human's first appearance is "sudden"


class TrialArrays(NamedTuple):
    """Trajectory metrics of one trial; every field is a () array (leading T axis when vmapped)."""

    rr: jax.Array  # bool, some robot-robot centre distance < 2 r_robot (any step / sub-step)
    rh: jax.Array  # bool, some robot-human centre distance < r_robot + r_human
    ro: jax.Array  # bool, some robot centre has SDF < r_robot
    gr: jax.Array  # m, mean over real robots of the final distance to the goal
    tt: jax.Array  # s, arrival time of the last robot; L * dt if some robot never arrives
    acc: jax.Array  # m/s^2, mean over robots of the mean |second difference| up to arrival (NaN: no sample)
    jerk: jax.Array  # m/s^3, mean over robots of the mean |third difference| up to arrival (NaN: no sample)
    acc_step: jax.Array  # m/s, acc in the paper's code convention: mean |v_{t+1} - v_t| per step, no division
    #                      by dt (acc * dt; compare with the paper's 0.046)
    acc_p99: jax.Array  # m/s^2, 99th percentile of |a_t| over every real robot's samples up to arrival (NaN: none)
    path_length: jax.Array  # m, mean over real robots of the executed path length
    arrival: jax.Array  # bool, every real robot arrived (within goal_tolerance)
    arrival_rate: jax.Array  # fraction of real robots that arrived
    num_robots: jax.Array  # int32, number of real robots
    min_human_distance: jax.Array  # m, smallest robot-human centre distance (dense); +inf without humans
    min_robot_distance: jax.Array  # m, smallest robot-robot centre distance (dense); +inf with < 2 robots
    min_obstacle_sdf: jax.Array  # m, smallest SDF of a robot centre (dense); 1e3 here on an empty map
    #                              (NO_OBSTACLE_DISTANCE: the trial dicts turn it into +inf, the files into null)
    personal_space_s: jax.Array  # s, mean over robots of time with nearest human in [r_rh, personal_space)
    max_speed: jax.Array  # m/s, largest step speed |x_{t+1} - x_t| / dt of any real robot
    arrival_speed: jax.Array  # m/s, mean speed over the last step before arrival (arrived robots; NaN if none)
    rh_full: jax.Array  # bool, rh over the FULL recorded timeline (humans counted after the last arrival too)
    min_human_distance_full: jax.Array  # m, min_human_distance over the full timeline; +inf without humans
    walkers: jax.Array  # int32, human slots present at some step of the timeline (people who walked through)
    rh_seen: jax.Array  # bool, rh counting only collisions that began more than SEEN_STEPS steps after the
    #                     human first appeared (a replayed walker can appear right next to a robot; no
    #                     reactive robot could avoid that one)


# ----------------------------------------------------------------------------------------------
# Pure core
# ----------------------------------------------------------------------------------------------


def _norm(x: jax.Array) -> jax.Array:
    """Plain Euclidean norm over the last axis (forward only, exact at 0)."""
    return jnp.sqrt(jnp.sum(jnp.square(x), axis=-1))


def _masked_mean(values: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of values where mask, NaN when mask is empty (same shape reductions over all axes)."""
    count = jnp.sum(mask)
    total = jnp.sum(jnp.where(mask, values, 0.0))
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.nan)


def arrival_steps(positions, goals, robot_mask, arrival_step, tolerance):
    """(N,) int32 first position index within tolerance of the goal (-1: never) for real robots."""
    if arrival_step is None:
        close = _norm(positions - goals[:, None, :]) < tolerance  # (N, T)
        arrival_step = jnp.where(jnp.any(close, axis=1), jnp.argmax(close, axis=1), -1)
    arrival_step = jnp.asarray(arrival_step, jnp.int32)
    return jnp.where(robot_mask, arrival_step, -1)


def acceleration_norms(positions, dt: float) -> np.ndarray:
    """(..., T, 2) m -> (..., T - 2) m/s^2, in NumPy: |x_{t+1} - 2 x_t + x_{t-1}| / dt^2 for
    t = 1 .. T - 2 along the second-last axis, the samples behind Acc (the compiled metrics
    compute the same in :func:`_smoothness`). For host-side diagnostics of paths and trials."""
    p = np.asarray(positions)
    return np.linalg.norm(p[..., 2:, :] - 2 * p[..., 1:-1, :] + p[..., :-2, :], axis=-1) / dt**2


def _smoothness(positions, robot_mask, arrived, arrival_step, dt):
    """(acc, jerk) means and the 99th percentile of |a_t| (pooled over the real robots' samples);
    samples are restricted to the motion before each robot's arrival.

    With A = arrival index (T - 1 if the robot never arrives), acceleration samples are the
    centred second differences a_t = (x_{t+1} - 2 x_t + x_{t-1}) / dt^2 for t = 1 .. A - 1 (they
    only use positions 0 .. A), jerk samples j_t = (a_{t+1} - a_t) / dt for t = 1 .. A - 2.
    """
    t_len = positions.shape[1]
    last = jnp.where(arrived, arrival_step, t_len - 1)  # (N,) A
    accel = (positions[:, 2:] - 2.0 * positions[:, 1:-1] + positions[:, :-2]) / dt**2  # (N, T-2, 2), t = 1..T-2
    jerk = (accel[:, 1:] - accel[:, :-1]) / dt  # (N, T-3, 2), t = 1..T-3
    t_acc = jnp.arange(1, t_len - 1)
    t_jerk = jnp.arange(1, t_len - 2)
    acc_mask = robot_mask[:, None] & (t_acc[None, :] <= last[:, None] - 1)
    jerk_mask = robot_mask[:, None] & (t_jerk[None, :] <= last[:, None] - 2)

    def per_robot_then_mean(values, mask):
        count = jnp.sum(mask, axis=1)
        per_robot = jnp.sum(jnp.where(mask, values, 0.0), axis=1) / jnp.maximum(count, 1)
        return _masked_mean(per_robot, count > 0)

    acc_norm = _norm(accel)
    p99 = jnp.nanpercentile(jnp.where(acc_mask, acc_norm, jnp.nan), 99.0)  # NaN when there is no sample
    return per_robot_then_mean(acc_norm, acc_mask), per_robot_then_mean(_norm(jerk), jerk_mask), p99


def smoothness(positions, robot_mask, arrival_step, dt: float):
    """(acc m/s^2, jerk m/s^3, acc_p99 m/s^2) of one trial as ``trial_metrics_arrays`` computes them
    (positions (N, T, 2) m, robot_mask (N,) bool, arrival_step (N,) int, -1: never), e.g. to add the
    percentile to result folders written before it existed."""
    arrival_step = jnp.asarray(arrival_step)
    return _smoothness(jnp.asarray(positions), jnp.asarray(robot_mask), arrival_step >= 0, arrival_step, dt)


def _dense_gaps(positions, human_positions, substeps):
    """(N, M, Kd) robot-human centre distances at every dense sub-step, presence not applied."""
    robots = densify(positions, substeps)  # (N, Kd, 2)
    people = densify(human_positions, substeps)  # (M, Kd, 2)
    return _norm(robots[:, None] - people[None])


def _seen_collision(gaps, human_present, robot_mask, distance, substeps):
    """() bool: some robot-human contact (dense ``gaps`` (N, M, Kd)) that began more than SEEN_STEPS
    steps after that human's first present step."""
    present = densify_mask(human_present, substeps)  # (M, Kd)
    contact = (gaps < distance) & present[None] & robot_mask[:, None, None]
    onset = jnp.argmax(contact, axis=-1)  # (N, M) first dense index of contact
    first_seen = jnp.argmax(present, axis=-1)  # (M,)
    return jnp.any(jnp.any(contact, axis=-1) & (onset - first_seen[None] > SEEN_STEPS * substeps))


def _human_distances(gaps, positions, human_positions, human_present, substeps):
    """(N, Kd) dense distance (from ``gaps`` (N, M, Kd)) to the nearest present human, and (N, T) the
    same at waypoints."""
    present = densify_mask(human_present, substeps)  # (M, Kd)
    dense = jnp.where(present[None], gaps, jnp.inf)  # (N, M, Kd)
    at_steps = jnp.where(human_present[None], _norm(positions[:, None] - human_positions[None]), jnp.inf)
    return jnp.min(dense, axis=1, initial=jnp.inf), jnp.min(at_steps, axis=1, initial=jnp.inf)


def trial_metrics_arrays(
    positions: jax.Array,
    goals: jax.Array,
    robot_mask: jax.Array,
    human_positions: jax.Array,
    human_present: jax.Array,
    world_map: Map,
    arrival_step: jax.Array | None = None,
    *,
    world: WorldConfig = WorldConfig(),
    personal_space: float = PERSONAL_SPACE,
) -> TrialArrays:
    """Trajectory metrics of one executed trial (pure jnp; jit with static world / personal_space).

    Args:
      positions: (N, T, 2) m, executed robot positions every dt (index 0 = start).
      goals: (N, 2) m.
      robot_mask: (N,) bool, real robot slots; masked slots are ignored everywhere.
      human_positions: (M, T, 2) m, human centres at the same steps (M may be 0).
      human_present: (M, T) bool.
      world_map: obstacles (`Map`).
      arrival_step: (N,) int, first position index within ``world.goal_tolerance`` of the goal,
        -1 if never (``Rollout.arrival_step``); None derives it from ``positions`` the same way.
      world: radii, sub-steps, dt, goal tolerance (static).
      personal_space: m, outer radius of the personal-space band (static).

    Definitions (A = a robot's arrival index; T - 1 when it never arrives):
      * the episode ends at max_i A_i when every robot arrived (Alg. 1 stops there), else at
        T - 1; humans count as absent after the episode end (robot-human metrics only; robots
        are parked at goals at least 1 m apart then). ``rh_full`` / ``min_human_distance_full``
        count them over the whole recorded timeline instead (robots stay in the world after
        they arrive, and a human may walk into a parked robot).
      * walkers: human slots present at some step of the timeline.
      * rh_seen: rh counting only the collisions (a robot-human pair's first dense contact in the
        paper's window) that began more than SEEN_STEPS steps after that human first appeared.
      * gr: |x_{T-1} - g| averaged over real robots.
      * tt: max_i A_i * dt if every real robot arrived, else (T - 1) * dt (the cap).
      * acc / jerk: see `_smoothness`: per robot the mean of |a_t| for t = 1 .. A - 1 (second
        differences that only involve positions 0 .. A, so the instantaneous stop at arrival,
        an artefact of the execution rule, is excluded; see ``arrival_speed``), resp. of |j_t|
        for t = 1 .. A - 2; then the mean over real robots having at least one sample.
      * acc_step: acc * dt, m/s: the mean |v_{t+1} - v_t| per step of the paper's public code
        (which does not divide by dt; the paper reports 0.046 on that convention).
      * acc_p99: the 99th percentile of |a_t| over the same samples of every real robot, pooled.
      * path_length: sum_t |x_{t+1} - x_t| (whole trial), averaged over real robots.
      * personal_space_s: per robot dt * #{t in 1 .. T-1 : r_rh <= nearest present human
        centre distance at step t < personal_space}, averaged over real robots (waypoints only).
      * max_speed: max over real robots and steps of |x_{t+1} - x_t| / dt.
      * arrival_speed: |x_A - x_{A-1}| / dt averaged over arrived robots with A >= 1.
    """
    positions = jnp.asarray(positions)
    goals = jnp.asarray(goals, positions.dtype)
    robot_mask = jnp.asarray(robot_mask, bool)
    human_positions = jnp.asarray(human_positions, positions.dtype)
    human_present = jnp.asarray(human_present, bool)
    substeps, dt = world.substeps, world.dt
    t_len = positions.shape[1]
    n_real = jnp.sum(robot_mask, dtype=jnp.int32)

    # The episode ends when the last robot arrives (paper Alg. 1 stops there); humans that walk
    # on afterwards meet robots that are no longer executing, so they are not counted.
    arrival_step = arrival_steps(positions, goals, robot_mask, arrival_step, world.goal_tolerance)
    all_in = jnp.all(~robot_mask | (arrival_step >= 0))
    episode_end = jnp.where(all_in, jnp.max(jnp.where(robot_mask, arrival_step, 0), initial=0), t_len - 1)
    walkers = jnp.sum(jnp.any(human_present, axis=1), dtype=jnp.int32)
    gaps = _dense_gaps(positions, human_positions, substeps)  # shared by every robot-human metric below
    near_full, _ = _human_distances(gaps, positions, human_positions, human_present, substeps)
    min_human_full = jnp.min(jnp.where(robot_mask[:, None], near_full, jnp.inf), initial=jnp.inf)
    human_present = human_present & (jnp.arange(t_len)[None, :] <= episode_end)

    # collisions (dense)
    pair = pairwise_min_distance(positions, robot_mask, substeps)  # (N, N), inf off-mask
    min_robot = jnp.min(pair, initial=jnp.inf)
    near_dense, near_steps = _human_distances(gaps, positions, human_positions, human_present, substeps)
    near_dense = jnp.where(robot_mask[:, None], near_dense, jnp.inf)
    min_human = jnp.min(near_dense, initial=jnp.inf)
    clearance = jax.vmap(lambda p: robot_obstacle_min_clearance(p, world_map, substeps))(positions)  # (N,)
    min_sdf = jnp.min(jnp.where(robot_mask, clearance, jnp.inf), initial=jnp.inf)

    # goal reaching and arrival
    arrived = robot_mask & (arrival_step >= 0)
    n_arrived = jnp.sum(arrived, dtype=jnp.int32)
    all_arrived = n_arrived == n_real
    final_dist = _norm(positions[:, -1] - goals)
    cap = (t_len - 1) * dt
    tt = jnp.where(all_arrived, jnp.max(jnp.where(arrived, arrival_step, 0), initial=0) * dt, cap)

    # kinematics
    step_len = _norm(positions[:, 1:] - positions[:, :-1])  # (N, T-1)
    acc, jerk, acc_p99 = _smoothness(positions, robot_mask, arrived, arrival_step, dt)
    last_step = jnp.take_along_axis(step_len, jnp.clip(arrival_step - 1, 0, t_len - 2)[:, None], axis=1)[:, 0]
    arrival_speed = _masked_mean(last_step / dt, arrived & (arrival_step >= 1))

    # personal space (waypoints 1 .. T-1)
    band = (near_steps[:, 1:] >= world.robot_human_distance) & (near_steps[:, 1:] < personal_space)
    personal = jnp.sum(band, axis=1) * dt  # (N,)

    real = robot_mask
    return TrialArrays(
        rr=min_robot < world.robot_robot_distance,
        rh=min_human < world.robot_human_distance,
        ro=min_sdf < world.robot_radius,
        gr=_masked_mean(final_dist, real),
        tt=jnp.asarray(tt, positions.dtype),
        acc=acc,
        jerk=jerk,
        acc_step=acc * dt,
        acc_p99=acc_p99,
        path_length=_masked_mean(jnp.sum(step_len, axis=1), real),
        arrival=all_arrived,
        arrival_rate=n_arrived / jnp.maximum(n_real, 1),
        num_robots=n_real,
        min_human_distance=min_human,
        min_robot_distance=min_robot,
        min_obstacle_sdf=min_sdf,
        personal_space_s=_masked_mean(personal, real),
        max_speed=jnp.max(jnp.where(real[:, None], step_len, 0.0), initial=0.0) / dt,
        arrival_speed=arrival_speed,
        rh_full=min_human_full < world.robot_human_distance,
        rh_seen=_seen_collision(gaps, human_present, robot_mask, world.robot_human_distance, substeps),
        min_human_distance_full=min_human_full,
        walkers=walkers,
    )


def halted_from_status(status: jax.Array, planned_flag: jax.Array, codes: Sequence[int] = (STATUS_HOLDING,)) -> jax.Array:
    """() bool: in some horizon that actually planned, some robot had a status in ``codes``.

    Args:
      status: (I, N) int32 per-horizon robot status (``Rollout.status``, codes in
        :mod:`mrrd_jax.status`); default counts STATUS_HOLDING (the safety stop).
      planned_flag: (I,) bool, the planner ran in that horizon.
    Pure jnp (works under jit); ``bool(...)`` it on the host.
    """
    status = jnp.asarray(status)
    planned_flag = jnp.asarray(planned_flag, bool)
    if status.ndim != 2 or planned_flag.shape != status.shape[:1]:
        raise InputError(f"status / planned_flag: expected shapes (I, N) / (I,), got {status.shape} / {planned_flag.shape}")
    hit = jnp.zeros(status.shape, bool)
    for code in codes:
        hit = hit | (status == int(code))
    return jnp.any(hit & planned_flag[:, None])


# ----------------------------------------------------------------------------------------------
# Host wrappers
# ----------------------------------------------------------------------------------------------


def collision_semantics(world: WorldConfig = WorldConfig()) -> str:
    """One sentence stating the collision thresholds and checking resolution used."""
    return (
        f"centre distances; robot-robot < {world.robot_robot_distance:.2f} m (2 x robot radius "
        f"{world.robot_radius:.2f} m), robot-human < {world.robot_human_distance:.2f} m (robot "
        f"{world.robot_radius:.2f} + human {world.human_radius:.2f} m, present humans only), "
        f"robot-obstacle SDF(centre) < {world.robot_radius:.2f} m; checked on executed "
        f"trajectories at every step (dt {world.dt:g} s) and {world.substeps} linear sub-steps per step; "
        f"masked robots and absent humans ignored"
    )


def planning_metrics(planning_times, budget: float = 1.6) -> dict:
    """Host metrics of per-horizon planning times (s); NaN marks a horizon that did not plan.

    Returns {"tp": sum of finite times (0.0 if none; NaN if planning_times is None),
    "planning_times": list of floats (NaN kept) or None, "num_planned": int,
    "frac_over_budget": fraction of planned horizons with time > budget (NaN if none)}.
    """
    if planning_times is None:
        return {"tp": math.nan, "planning_times": None, "num_planned": 0, "frac_over_budget": math.nan}
    times = as_array("planning_times", planning_times, (None,), np.float64)
    finite = times[np.isfinite(times)]
    if np.any(np.isinf(times)):
        raise InputError("planning_times: infinite value (use NaN for a horizon that did not plan)")
    if np.any(finite < 0):
        raise InputError(f"planning_times: negative time {float(finite[finite < 0][0])} s")
    return {
        "tp": float(np.sum(finite)),
        "planning_times": [float(t) for t in times],
        "num_planned": int(finite.size),
        "frac_over_budget": float(np.mean(finite > budget)) if finite.size else math.nan,
    }


@functools.lru_cache(maxsize=None)
def _compiled(world: WorldConfig, personal_space: float, batched: bool):
    fn = functools.partial(trial_metrics_arrays, world=world, personal_space=personal_space)
    return jax.jit(jax.vmap(fn) if batched else fn)


def _check_trial_inputs(positions, goals, robot_mask, human_positions, human_present, arrival_step):
    """Validated numpy copies; absent human placeholders are zeroed (they carry no meaning)."""
    pos = as_array("positions", positions, (None, None, 2))
    n, t_len = pos.shape[:2]
    if t_len < 2:
        raise InputError(f"positions: need at least 2 steps per robot, got shape {pos.shape}")
    check_finite("positions", pos)
    gl = as_array("goals", goals, (n, 2))
    check_finite("goals", gl)
    mask = as_array("robot_mask", robot_mask, (n,), bool)
    if not mask.any():
        raise InputError("robot_mask: no real robot in the trial")
    hpos = as_array("human_positions", human_positions, (None, t_len, 2))
    hpres = as_array("human_present", human_present, (hpos.shape[0], t_len), bool)
    check_finite("human_positions (where present)", np.where(hpres[..., None], hpos, 0.0))
    hpos = np.where(hpres[..., None], hpos, 0.0).astype(np.float32)
    if arrival_step is not None:
        arrival_step = as_array("arrival_step", arrival_step, (n,), np.int64)
        if np.any(arrival_step < -1) or np.any(arrival_step >= t_len):
            raise InputError(f"arrival_step: values must be -1 or in [0, {t_len - 1}], got {arrival_step.tolist()}")
        arrival_step = arrival_step.astype(np.int32)
    return pos, gl, mask, hpos, hpres, arrival_step


def _to_python(arrays: TrialArrays) -> dict:
    out = {}
    for name, value in arrays._asdict().items():
        value = np.asarray(value)
        if value.dtype == bool:
            out[name] = bool(value)
        elif np.issubdtype(value.dtype, np.integer):
            out[name] = int(value)
        else:
            out[name] = float(value)
    if out["min_obstacle_sdf"] >= NO_OBSTACLE_DISTANCE:
        out["min_obstacle_sdf"] = math.inf  # no obstacle on the map
    out["collision"] = out["rr"] or out["rh"] or out["ro"]
    out["collision_full"] = out["rr"] or out["rh_full"] or out["ro"]
    return out


def trial_metrics(
    positions,
    goals,
    robot_mask,
    human_positions,
    human_present,
    world_map: Map,
    *,
    arrival_step=None,
    planning_times=None,
    halted=None,
    world: WorldConfig = WorldConfig(),
    personal_space: float = PERSONAL_SPACE,
    budget: float | None = None,
) -> dict:
    """Metrics of ONE executed trial as a dict of Python scalars (see `trial_metrics_arrays`).

    Shapes as in `trial_metrics_arrays` (numpy or jnp). Extra arguments:
      planning_times: (I,) s per horizon, NaN where the planner did not run (``rollout_host``).
      halted: bool passed through (e.g. ``halted_from_status``); None if unknown.
      budget: s, planning budget for ``frac_over_budget``; default K * dt = 1.6 s.
    Keys: every `TrialArrays` field, "collision" (rr or rh or ro), "halted", and the keys of
    `planning_metrics` ("tp", "planning_times", "num_planned", "frac_over_budget").
    Raises InputError naming the field for bad shapes, non-finite values or no real robot.
    """
    pos, gl, mask, hpos, hpres, arr = _check_trial_inputs(
        positions, goals, robot_mask, human_positions, human_present, arrival_step)
    fn = _compiled(world, float(personal_space), False)
    out = _to_python(fn(pos, gl, mask, hpos, hpres, world_map, arr))
    out["halted"] = None if halted is None else bool(halted)
    out.update(planning_metrics(planning_times, world.execute * world.dt if budget is None else budget))
    return out


def rollout_metrics(rollout, scenario, planning_times=None, *, world: WorldConfig = WorldConfig(),
                    personal_space: float = PERSONAL_SPACE) -> dict:
    """`trial_metrics` of one ``Rollout`` and its ``Scenario`` (halted from its statuses)."""
    halted = halted_from_status(rollout.status, rollout.planned_flag)
    return trial_metrics(
        rollout.positions, scenario.goals, scenario.robot_mask, rollout.human_positions, rollout.human_present,
        scenario.map, arrival_step=rollout.arrival_step, planning_times=planning_times, halted=bool(halted),
        world=world, personal_space=personal_space)


def batch_rollout_metrics(rollouts, scenarios, planning_times=None, *, world: WorldConfig = WorldConfig(),
                          personal_space: float = PERSONAL_SPACE) -> list[dict]:
    """Per-trial dicts for a batched ``Rollout`` / ``Scenario`` (leading trial axis), vmapped core.

    planning_times: optional (T, I) s per trial and horizon (NaN: not planned).
    """
    pos = np.asarray(rollouts.positions)
    if pos.ndim != 4:
        raise InputError(f"rollouts.positions: expected a batch (T, N, L+1, 2), got {pos.shape}")
    n_trials = pos.shape[0]
    if np.asarray(scenarios.goals).shape[0] != n_trials:
        raise InputError(f"scenarios: {np.asarray(scenarios.goals).shape[0]} trials for {n_trials} rollouts")
    if planning_times is not None:
        planning_times = as_array("planning_times", planning_times, (n_trials, None), np.float64)
    hpres = np.asarray(rollouts.human_present, bool)
    hpos = np.where(hpres[..., None], np.asarray(rollouts.human_positions), 0.0).astype(np.float32)
    check_finite("rollouts.positions", pos)
    fn = _compiled(world, float(personal_space), True)
    arrays = fn(pos, scenarios.goals, scenarios.robot_mask, hpos, hpres, scenarios.map, rollouts.arrival_step)
    halted = jax.vmap(halted_from_status)(rollouts.status, rollouts.planned_flag)
    budget = world.execute * world.dt
    trials = []
    for k in range(n_trials):
        out = _to_python(jax.tree.map(lambda a: a[k], arrays))
        out["halted"] = bool(halted[k])
        out.update(planning_metrics(None if planning_times is None else planning_times[k], budget))
        trials.append(out)
    return trials


# ----------------------------------------------------------------------------------------------
# Strict JSON (result files)
# ----------------------------------------------------------------------------------------------

# Why a metric of one trial has no value (it is NaN or infinite in Python; null in the files).
NULL_REASONS = {
    "tp": "no planning call was timed",
    "frac_over_budget": "no horizon was planned",
    "planning_times": "null entries: horizons in which the planner did not run",
    "planning_times_s": "null entries: horizons in which the planner did not run",
    "acc": "no robot moved for 2 or more steps before its arrival (no acceleration sample)",
    "jerk": "no robot moved for 3 or more steps before its arrival (no jerk sample)",
    "acc_step": "no robot moved for 2 or more steps before its arrival (no acceleration sample)",
    "acc_p99": "no robot moved for 2 or more steps before its arrival (no acceleration sample)",
    "arrival_speed": "no robot arrived",
    "min_human_distance": "no human was present while the robots were executing",
    "min_human_distance_min": "no human was present while the robots were executing",
    "min_human_distance_full": "no human was present in the trial",
    "min_robot_distance": "fewer than 2 robots",
    "min_obstacle_sdf": "no obstacle on the map",
    "halted": "no trial reports whether the safety stop held a robot",
    "rh_full": "the trials were recorded before this metric existed",
    "sr_full": "the trials were recorded before this metric existed",
    "rh_seen": "the trials were recorded before this metric existed",
}
# The same for a mean over trials (summary.json): no trial has a value.
SUMMARY_NULL_REASONS = {key: f"no trial has a value: {why}" for key, why in NULL_REASONS.items()}


def _null_reason(path: str, value: float, reasons: Mapping[str, str]) -> str:
    key = path.rsplit(".", 1)[-1]
    return reasons.get(key, f"computed as {value}")  # "computed as nan" / "inf" / "-inf"


def _strict(value, path: str, nulls: dict, reasons: Mapping[str, str]):
    """``value`` with non-finite floats -> None (noted in ``nulls`` under ``path``), numpy -> Python."""
    if isinstance(value, dict):
        return {k: _strict(v, f"{path}.{k}" if path else str(k), nulls, reasons) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v, path, nulls, reasons) for v in value]
    if isinstance(value, (np.ndarray, jax.Array)):
        return _strict(np.asarray(value).tolist(), path, nulls, reasons)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        nulls.setdefault(path, _null_reason(path, value, reasons))
        return None
    return value


def json_safe(record: dict, reasons: Mapping[str, str] | None = None) -> dict:
    """``record`` as strict JSON data: every NaN / +-inf float, at any depth (lists too), becomes
    None and its dotted key goes into a top-level ``"nulls"`` map with the reason (``reasons``,
    default :data:`NULL_REASONS`, looked up by the last part of the key; else "computed as nan").
    numpy scalars and arrays become Python values. A ``"nulls"`` map already in ``record`` is kept
    (merged). ``json.dumps(json_safe(r), allow_nan=False)`` never fails on a number.
    """
    if not isinstance(record, dict):
        raise InputError(f"record: expected a dict, got {type(record).__name__}")
    reasons = NULL_REASONS if reasons is None else reasons
    nulls = dict(record.get("nulls") or {})
    out = _strict({k: v for k, v in record.items() if k != "nulls"}, "", nulls, reasons)
    if nulls:
        out["nulls"] = nulls
    return out


# ----------------------------------------------------------------------------------------------
# Aggregation and tables
# ----------------------------------------------------------------------------------------------

_REQUIRED = ("rr", "rh", "ro", "gr", "tt", "acc", "arrival")
_MEAN_EXTRAS = ("jerk", "acc_step", "acc_p99", "path_length", "arrival_rate", "personal_space_s", "max_speed", "arrival_speed", "walkers")


def _finite(value) -> bool:
    return value is not None and math.isfinite(value)


def _nanmean(values) -> float:
    arr = np.asarray([np.nan if v is None else v for v in values], np.float64)
    arr = arr[~np.isnan(arr)]
    return float(np.mean(arr)) if arr.size else math.nan


def summarize(trials: Sequence[dict], world: WorldConfig = WorldConfig(), budget: float | None = None) -> dict:
    """Aggregate trial dicts (from `trial_metrics`) over ALL trials, failed ones included.

    Returns rr / rh / ro (fraction of trials with that collision), sr (fraction with none),
    rh_full / sr_full (the same with robot-human collisions counted over the full recorded
    timeline, not only until the last robot arrives), rh_seen (robot-human collisions with a
    human who had been in the scene for more than SEEN_STEPS steps),
    gr / tt / acc / tp (means; NaN entries such as an untimed tp are skipped), arrival and
    halted (fractions; halted over trials that report it, NaN if none), means of the extras
    (jerk, path_length, arrival_rate, personal_space_s, max_speed, arrival_speed,
    min_human_distance over trials with a human), min_human_distance_min (smallest over
    trials), frac_over_budget pooled over every planned horizon of every trial,
    num_planned_horizons, count, and collision_semantics (a sentence).
    """
    trials = list(trials)
    if not trials:
        raise InputError("trials: need at least one trial to summarize")
    for i, trial in enumerate(trials):
        if not isinstance(trial, dict):
            raise InputError(f"trials[{i}]: expected a dict from trial_metrics, got {type(trial).__name__}")
        missing = [k for k in _REQUIRED if k not in trial]
        if missing:
            raise InputError(f"trials[{i}]: missing key(s) {missing}")
    frac = lambda key: float(np.mean([bool(t[key]) for t in trials]))
    out = {
        "count": len(trials),
        "rr": frac("rr"),
        "rh": frac("rh"),
        "ro": frac("ro"),
        "sr": float(np.mean([not (t["rr"] or t["rh"] or t["ro"]) for t in trials])),
        # over the full recorded timeline (NaN for trial dicts written before it was recorded)
        "rh_full": _nanmean(None if t.get("rh_full") is None else float(t["rh_full"]) for t in trials),
        "sr_full": _nanmean(None if t.get("rh_full") is None else float(not (t["rr"] or t["rh_full"] or t["ro"]))
                            for t in trials),
        "rh_seen": _nanmean(None if t.get("rh_seen") is None else float(t["rh_seen"]) for t in trials),
        "gr": _nanmean(t["gr"] for t in trials),
        "tp": _nanmean(t.get("tp") for t in trials),
        "tt": _nanmean(t["tt"] for t in trials),
        "acc": _nanmean(t["acc"] for t in trials),
        "arrival": frac("arrival"),
    }
    halted = [bool(t["halted"]) for t in trials if t.get("halted") is not None]
    out["halted"] = float(np.mean(halted)) if halted else math.nan
    for key in _MEAN_EXTRAS:
        out[key] = _nanmean(t.get(key) for t in trials)
    human = [t["min_human_distance"] for t in trials if _finite(t.get("min_human_distance"))]  # None: read from a file
    out["min_human_distance"] = float(np.mean(human)) if human else math.inf
    out["min_human_distance_min"] = float(np.min(human)) if human else math.inf
    budget = world.execute * world.dt if budget is None else budget
    times = [x for t in trials for x in (t.get("planning_times") or []) if x is not None and math.isfinite(x)]
    out["num_planned_horizons"] = len(times)
    out["frac_over_budget"] = float(np.mean(np.asarray(times) > budget)) if times else math.nan
    out["collision_semantics"] = collision_semantics(world)
    return out


_COLUMNS = (  # key, header, format
    ("rr", "R-R", "{:.2f}"),
    ("rh", "R-H", "{:.2f}"),
    ("ro", "R-O", "{:.2f}"),
    ("sr", "SR", "{:.2f}"),
    ("gr", "GR (m)", "{:.2f}"),
    ("tp", "T_P (s)", "{:.1f}"),
    ("tt", "T_T (s)", "{:.1f}"),
    ("acc", "Acc (m/s^2)", "{:.3f}"),
    ("acc_step", "Acc/step (m/s)", "{:.3f}"),
    ("acc_p99", "Acc p99 (m/s^2)", "{:.2f}"),
    ("jerk", "jerk (m/s^3)", "{:.1f}"),
    ("max_speed", "v max (m/s)", "{:.2f}"),
    ("arrival", "arrived", "{:.2f}"),
    ("halted", "halted", "{:.2f}"),
    ("rh_full", "R-H full", "{:.2f}"),
    ("sr_full", "SR full", "{:.2f}"),
    ("rh_seen", "R-H seen", "{:.2f}"),
    ("walkers", "walkers", "{:.1f}"),
    ("count", "trials", "{:d}"),
)


def _cell(row: dict, key: str, fmt: str) -> str:
    value = row.get(key)
    if value is None:
        return "-"
    if isinstance(value, float) and math.isnan(value):
        return "n/a"
    try:
        return fmt.format(int(value) if fmt == "{:d}" else float(value))
    except (TypeError, ValueError) as exc:
        raise InputError(f"markdown_table: {key}={value!r} is not a number") from exc


def markdown_table(summary: dict, paper_row: dict | None = None, *, label: str = "ours",
                   paper_label: str = "paper") -> str:
    """Markdown table: one row of our `summarize` numbers, optionally under a paper row.

    ``paper_row`` uses the same keys (rr, rh, ro, sr, gr, tp, tt, acc, ...); missing ones print
    "-", NaN prints "n/a". A "label" key in paper_row overrides ``paper_label``.
    """
    if not isinstance(summary, dict):
        raise InputError(f"summary: expected a dict from summarize, got {type(summary).__name__}")
    header = "| method | " + " | ".join(h for _, h, _ in _COLUMNS) + " |"
    rule = "|---|" + "|".join("---:" for _ in _COLUMNS) + "|"
    rows = [header, rule]
    if paper_row is not None:
        name = str(paper_row.get("label", paper_label))
        rows.append(f"| {name} | " + " | ".join(_cell(paper_row, k, f) for k, _, f in _COLUMNS) + " |")
    rows.append(f"| {label} | " + " | ".join(_cell(summary, k, f) for k, _, f in _COLUMNS) + " |")
    return "\n".join(rows) + "\n"
