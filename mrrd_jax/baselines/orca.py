"""ORCA baseline: every robot runs optimal reciprocal collision avoidance (RVO2) toward its goal.

A classical multi-robot ORCA set-up as a practitioner would configure it, through the
optional ``pyrvo`` binding of RVO2 (``pip install 'mrrd-jax[baselines]'``):

* one RVO2 simulator per trial with time step ``world.dt``; every real robot is an agent of
  radius ``robot_radius + radius_margin`` whose preferred velocity points at its goal at
  ``preferred_speed``, slowing linearly within ``slow_radius`` of the goal and zero within
  ``stop_distance`` (default ``goal_tolerance / 2``);
* a robot that comes within ``world.goal_tolerance`` of its goal has arrived (the Rollout's
  ``arrival_step``). By default (``freeze_at_goal`` False, plain RVO2 practice) it stays an
  ORCA agent with the same preferred velocity (zero at the goal, back toward it when pushed
  away), so it still steps aside for humans and robots and may briefly leave the tolerance,
  like an arrived MRRD robot that follows its plan around a human. With ``freeze_at_goal``
  it stands still at its arrival position from then on (the others see a standing agent) and
  never leaves the tolerance, but a non-reactive human then walks into it: on the first UCY
  trial of ``make_scenarios(0, 2, 10, "spheres", "ucy")`` freezing gave an R-H collision
  (0.06 m) that the reactive default avoids (0.54 m);
* padding robot slots (robot_mask False) are not simulated and stay at their start;
* circles become regular polygons with ``circle_sides`` sides circumscribing the circle
  (vertices at r / cos(pi / sides), so the polygon contains the circle), boxes 4-vertex
  polygons, all counter-clockwise (RVO2's order for solid obstacles); the workspace bounds
  are not obstacles (as in :func:`mrrd_jax.world.maps.sdf`).

Humans are NON-REACTIVE: RVO2 has no such flag, so every present human is an agent whose
position is overwritten before each step with the true crowd position and whose velocity
(and preferred velocity) with the finite-difference velocity (x_t - x_{t-1}) / dt of the true
positions (zero when the human was absent at t - 1). Robots thus see where humans are and
where they are walking, using no future knowledge; absent humans are parked far away
(``park_distance``, spread ``park_spacing`` apart) with zero velocity. The humans' simulated
state after a step is ignored (the next step overwrites it); human agents consider no
neighbours, so their own velocity computation is cheap and irrelevant.

Limitation: ORCA is reciprocal. Each robot takes only HALF of the avoidance responsibility
towards every neighbour, assuming the neighbour takes the other half, which a non-reactive
human never does, so robots can come closer to humans than the combined ORCA radius.
Human agents have radius ``human_radius + radius_margin + human_radius_extra``; a positive
``human_radius_extra`` is a cheap way to buy back some of that safety margin. Like every
local method, ORCA has no global plan: it can stall in front of obstacles (a flat face
square to the goal direction) or in dense jams.

``predictor`` is ignored (validated only): the humans' velocities come from their true
positions at steps t and t - 1. ``key`` is ignored as well: RVO2 is deterministic, so equal
inputs give equal outputs.

Planning time per horizon block of K = ``world.execute`` steps: the wall time
(``time.perf_counter``) of setting the agents' positions / velocities / preferred velocities
and of ``do_step``, summed over the block's K steps; NaN for a block in which nothing was
planned (only with ``freeze_at_goal``: every real robot had already arrived and was frozen at
the block's start), the convention of :func:`mrrd_jax.rolling.rollout_host`. The default
reactive robots are simulated, and timed, in every block.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from mrrd_jax.baselines import require, rollout_from_positions
from mrrd_jax.config import ConfigError, WorldConfig
from mrrd_jax.world.predictors import get_predictor

__all__ = ["OrcaParams", "run_trial", "circle_polygon", "box_polygon", "preferred_velocity"]


@dataclasses.dataclass(frozen=True)
class OrcaParams:
    """RVO2 agent settings of the ORCA baseline (values of a typical crowd-navigation set-up)."""

    neighbor_dist: float = 5.0  # m, agents farther than this (centre to centre) are not considered
    max_neighbors: int = 20  # most neighbouring agents (robots + humans) a robot considers
    time_horizon: float = 3.0  # s, robots' velocities are collision-free w.r.t. other agents this long
    time_horizon_obst: float = 1.5  # s, the same w.r.t. static obstacles
    preferred_speed: float = 1.2  # m/s, cruise speed toward the goal (human walking speed)
    max_speed: float = 1.5  # m/s, largest speed RVO2 may pick (room to speed up while avoiding)
    radius_margin: float = 0.05  # m, added to every agent radius (robots and humans)
    human_radius_extra: float = 0.0  # m, added to the human agents' radius on top of the margin
    slow_radius: float = 1.0  # m, the preferred speed falls linearly to 0 within this distance of the goal
    stop_distance: float | None = None  # m, zero preferred velocity this close to the goal (None: tolerance / 2)
    circle_sides: int = 16  # sides of the regular polygon replacing each circle obstacle
    freeze_at_goal: bool = False  # True: an arrived robot stands still at its arrival position from then on
    park_distance: float = 1.0e4  # m, absent humans wait at (park_distance + j * park_spacing, park_distance)
    park_spacing: float = 10.0  # m, between parked humans (more than neighbor_dist: they never interact)

    def __post_init__(self):
        positive = ("neighbor_dist", "time_horizon", "time_horizon_obst", "preferred_speed", "max_speed",
                    "slow_radius", "park_distance", "park_spacing")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"OrcaParams.{name} must be a finite number > 0, got {value!r}")
        for name in ("radius_margin", "human_radius_extra"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"OrcaParams.{name} must be a finite number >= 0, got {value!r}")
        stop = self.stop_distance
        if stop is not None and not (isinstance(stop, (int, float)) and math.isfinite(stop) and stop >= 0):
            raise ConfigError(f"OrcaParams.stop_distance must be None or a finite number >= 0, got {stop!r}")
        for name, low in (("max_neighbors", 1), ("circle_sides", 3)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"OrcaParams.{name} must be an int >= {low}, got {value!r}")


# ----------------------------------------------------------------------------------------------
# Geometry and preferred velocities (pure numpy)
# ----------------------------------------------------------------------------------------------


DEFAULT_CONFIG = OrcaParams()  # recorded in every evaluation summary.json


def circle_polygon(x: float, y: float, r: float, sides: int) -> list[tuple[float, float]]:
    """Counter-clockwise vertices (m) of the regular ``sides``-gon circumscribing circle (x, y, r)."""
    outer = r / math.cos(math.pi / sides)
    angles = 2.0 * math.pi * np.arange(sides) / sides
    return [(float(x + outer * math.cos(a)), float(y + outer * math.sin(a))) for a in angles]


def box_polygon(cx: float, cy: float, half_w: float, half_h: float) -> list[tuple[float, float]]:
    """Counter-clockwise corners (m) of the axis-aligned box centred at (cx, cy)."""
    return [(cx - half_w, cy - half_h), (cx + half_w, cy - half_h), (cx + half_w, cy + half_h),
            (cx - half_w, cy + half_h)]


def map_polygons(world_map, sides: int) -> list[list[tuple[float, float]]]:
    """RVO2 obstacles of one (unbatched) Map: one polygon per valid circle and box slot."""
    circles = np.asarray(world_map.circles, np.float64)
    boxes = np.asarray(world_map.boxes, np.float64)
    if circles.ndim != 2 or circles.shape[-1] != 3 or boxes.ndim != 2 or boxes.shape[-1] != 4:
        raise ValueError(f"scenario.map: expected one map with circles (Q, 3) and boxes (P, 4), got "
                         f"{circles.shape} and {boxes.shape} (a batch of scenarios? pass one trial)")
    polygons = [circle_polygon(*row, sides) for row in circles[np.asarray(world_map.circle_mask, bool)]]
    polygons += [box_polygon(*row) for row in boxes[np.asarray(world_map.box_mask, bool)]]
    return polygons


def preferred_velocity(position: np.ndarray, goal: np.ndarray, speed: float, slow_radius: float,
                       stop_distance: float) -> np.ndarray:
    """(..., 2) m/s toward ``goal`` at ``speed``, scaled by min(1, d / slow_radius); 0 for d < stop_distance."""
    offset = np.asarray(goal, np.float64) - np.asarray(position, np.float64)
    dist = np.linalg.norm(offset, axis=-1, keepdims=True)
    scale = speed * np.minimum(1.0, dist / slow_radius) / np.maximum(dist, 1e-12)
    return np.where(dist < stop_distance, 0.0, offset * scale)


def human_states(crowd_pos: np.ndarray, crowd_present: np.ndarray, t: int, dt: float):
    """Positions (M, 2) m, velocities (M, 2) m/s and presence (M,) of the humans at step t.

    Velocity is the backward difference (x_t - x_{t-1}) / dt, zero at t = 0 or when the human
    was absent at t - 1; humans are absent past the end of the crowd's timeline.
    """
    m, steps = crowd_present.shape
    if t >= steps:
        return np.zeros((m, 2)), np.zeros((m, 2)), np.zeros(m, bool)
    present = crowd_present[:, t]
    pos = crowd_pos[:, t]
    if t == 0:
        return pos, np.zeros((m, 2)), present
    both = present & crowd_present[:, t - 1]
    vel = np.where(both[:, None], (pos - crowd_pos[:, t - 1]) / dt, 0.0)
    return pos, vel, present


# ----------------------------------------------------------------------------------------------
# Trial
# ----------------------------------------------------------------------------------------------


def _checked_inputs(scenario):
    starts = np.asarray(scenario.starts, np.float64)
    goals = np.asarray(scenario.goals, np.float64)
    mask = np.asarray(scenario.robot_mask, bool)
    if starts.ndim != 2 or starts.shape[-1] != 2:
        raise ValueError(f"scenario.starts: expected one trial of shape (N, 2), got {starts.shape}")
    if goals.shape != starts.shape or mask.shape != starts.shape[:1]:
        raise ValueError(f"scenario.goals / robot_mask: expected shapes {starts.shape} / {starts.shape[:1]}, "
                         f"got {goals.shape} / {mask.shape}")
    if not (np.isfinite(starts[mask]).all() and np.isfinite(goals[mask]).all()):
        raise ValueError("scenario.starts / goals: non-finite value for a real robot")
    hpos = np.asarray(scenario.crowd.positions, np.float64)
    hpres = np.asarray(scenario.crowd.present, bool)
    if hpos.ndim != 3 or hpos.shape[-1] != 2 or hpres.shape != hpos.shape[:2]:
        raise ValueError(f"scenario.crowd: expected positions (M, S, 2) and present (M, S), got "
                         f"{hpos.shape} and {hpres.shape}")
    if not np.isfinite(hpos[hpres]).all():
        raise ValueError("scenario.crowd.positions: non-finite position of a present human")
    return starts, goals, mask, hpos, hpres


def _build_simulator(rvo, starts, mask, n_humans, polygons, world: WorldConfig, p: OrcaParams):
    """Simulator with the real robots, then the humans (parked), then the processed obstacles."""
    sim = rvo.RVOSimulator()
    sim.set_time_step(float(world.dt))
    robot_ids = {}
    for i in np.flatnonzero(mask):
        robot_ids[int(i)] = sim.add_agent(
            (float(starts[i, 0]), float(starts[i, 1])), p.neighbor_dist, p.max_neighbors, p.time_horizon,
            p.time_horizon_obst, world.robot_radius + p.radius_margin, p.max_speed, (0.0, 0.0))
    human_radius = world.human_radius + p.radius_margin + p.human_radius_extra
    human_ids = [sim.add_agent(_parked(j, p), 0.0, 0, p.time_horizon, p.time_horizon_obst, human_radius,
                               p.max_speed, (0.0, 0.0)) for j in range(n_humans)]
    for polygon in polygons:
        sim.add_obstacle(polygon)
    sim.process_obstacles()
    return sim, robot_ids, human_ids


def _parked(j: int, p: OrcaParams) -> tuple[float, float]:
    return (p.park_distance + j * p.park_spacing, p.park_distance)


def _set_robots(sim, robot_ids: dict, current: np.ndarray, pref: np.ndarray, frozen: np.ndarray) -> None:
    """Preferred velocities (N, 2) m/s of the moving robots; frozen ones are held at ``current`` (N, 2) m."""
    for i, agent in robot_ids.items():
        if frozen[i]:
            sim.set_agent_position(agent, (float(current[i, 0]), float(current[i, 1])))
            sim.set_agent_velocity(agent, (0.0, 0.0))
            sim.set_agent_pref_velocity(agent, (0.0, 0.0))
        else:
            sim.set_agent_pref_velocity(agent, (float(pref[i, 0]), float(pref[i, 1])))


def _set_humans(sim, human_ids: list, pos: np.ndarray, vel: np.ndarray, present: np.ndarray,
                p: OrcaParams) -> None:
    """Overwrite the human agents with the true positions (M, 2) m and velocities (M, 2) m/s; park the absent."""
    for j, agent in enumerate(human_ids):
        if present[j]:
            at, v = (float(pos[j, 0]), float(pos[j, 1])), (float(vel[j, 0]), float(vel[j, 1]))
        else:
            at, v = _parked(j, p), (0.0, 0.0)
        sim.set_agent_position(agent, at)
        sim.set_agent_velocity(agent, v)
        sim.set_agent_pref_velocity(agent, v)


def run_trial(scenario, key=None, world: WorldConfig = WorldConfig(), predictor: str = "perfect", *,
              params: OrcaParams = OrcaParams()):
    """Run one trial with ORCA robots among non-reactive humans.

    Args:
      scenario: ONE :class:`~mrrd_jax.world.scenarios.Scenario` (starts/goals (N, 2) m, robot_mask
        (N,), map, crowd positions (M, S, 2) m / present (M, S)).
      key: PRNG key, unused (ORCA is deterministic).
      world: dt, radii, goal tolerance, ``max_iterations * execute`` steps (T = 176 by default).
      predictor: validated, unused (humans' velocities come from their true last two positions).
      params: :class:`OrcaParams`.

    Returns:
      (Rollout, planning_times): the Rollout of :func:`mrrd_jax.baselines.rollout_from_positions`
      (positions (N, T + 1, 2) m; status per block STATUS_AT_GOAL for robots within the goal
      tolerance at the block's start, STATUS_INACTIVE for padding slots, else STATUS_OK;
      planned_flag False for blocks in which every robot was frozen, only with
      ``freeze_at_goal``) and planning_times (max_iterations,) float64 s, NaN where nothing was
      planned.

    Raises:
      MissingExtraError when ``pyrvo`` is not installed; ValueError for a batched or malformed scenario.
    """
    from mrrd_jax.status import STATUS_AT_GOAL, STATUS_INACTIVE, STATUS_OK, at_goal

    get_predictor(predictor)
    starts, goals, mask, hpos, hpres = _checked_inputs(scenario)
    polygons = map_polygons(scenario.map, params.circle_sides)
    rvo = require("pyrvo", "baselines", "orca")

    iters, k, dt = world.max_iterations, world.execute, float(world.dt)
    steps = iters * k
    stop = world.goal_tolerance / 2.0 if params.stop_distance is None else params.stop_distance
    n, m = starts.shape[0], hpos.shape[0]
    sim, robot_ids, human_ids = _build_simulator(rvo, starts, mask, m, polygons, world, params)

    positions = np.repeat(starts[:, None], steps + 1, axis=1)  # (N, T + 1, 2); padding slots stay put
    current = starts.copy()  # (N, 2) m, executed positions at the current step
    frozen = ~mask  # (N,) bool, not moved by the simulator (padding; arrived robots with freeze_at_goal)
    if params.freeze_at_goal:
        frozen |= (at_goal(starts, goals, world.goal_tolerance))
    planning_times = np.full(iters, np.nan, np.float64)
    status = np.full((iters, n), STATUS_OK, np.int32)
    planned_flag = np.zeros(iters, bool)

    for block in range(iters):
        arrived = (at_goal(current, goals, world.goal_tolerance))
        status[block:] = np.where(~mask, STATUS_INACTIVE, np.where(arrived, STATUS_AT_GOAL, STATUS_OK))
        if frozen.all():  # every robot arrived and stands still: nothing to plan, nothing moves
            positions[:, block * k + 1:] = current[:, None]
            break
        planned_flag[block] = True
        elapsed = 0.0
        for t in range(block * k, (block + 1) * k):
            humans = human_states(hpos, hpres, t, dt)
            tic = time.perf_counter()
            pref = preferred_velocity(current, goals, params.preferred_speed, params.slow_radius, stop)
            _set_robots(sim, robot_ids, current, pref, frozen)
            _set_humans(sim, human_ids, *humans, params)
            sim.do_step()
            elapsed += time.perf_counter() - tic
            for i, agent in robot_ids.items():
                if not frozen[i]:
                    q = sim.get_agent_position(agent)
                    current[i] = (q.x, q.y)
            positions[:, t + 1] = current
            if params.freeze_at_goal:
                frozen |= (at_goal(current, goals, world.goal_tolerance))
        planning_times[block] = elapsed

    rollout = rollout_from_positions(scenario, positions, world, status=status, planned_flag=planned_flag)
    return rollout, planning_times
