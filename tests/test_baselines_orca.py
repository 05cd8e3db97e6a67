"""Tests for the ORCA baseline (mrrd_jax.baselines.orca) on hand-built trials with known answers."""

import math
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.baselines import MissingExtraError
from mrrd_jax.baselines.orca import (
    OrcaParams,
    box_polygon,
    circle_polygon,
    human_states,
    preferred_velocity,
    run_trial,
)
from mrrd_jax.config import ConfigError, WorldConfig
from mrrd_jax.metrics import rollout_metrics
from mrrd_jax.world.crowds import Crowd, empty_crowd
from mrrd_jax.world.maps import get_map, make_map
from mrrd_jax.world.scenarios import Scenario, make_scenarios

WORLD = WorldConfig()
STEPS = WORLD.max_iterations * WORLD.execute  # 176
CROWD_STEPS = 208
KEY = jax.random.PRNGKey(0)


def _scenario(starts, goals, mask=None, world_map=None, crowd=None) -> Scenario:
    starts = np.asarray(starts, np.float32)
    goals = np.asarray(goals, np.float32)
    mask = np.ones(len(starts), bool) if mask is None else np.asarray(mask, bool)
    return Scenario(starts=jnp.asarray(starts), goals=jnp.asarray(goals), robot_mask=jnp.asarray(mask),
                    map=get_map("empty") if world_map is None else world_map,
                    crowd=empty_crowd(3, CROWD_STEPS) if crowd is None else crowd)


def _walker(start, velocity, steps=CROWD_STEPS) -> Crowd:
    """One human walking at constant velocity (m/s) from start (m), present throughout."""
    t = np.arange(steps)[:, None] * WORLD.dt
    pos = (np.asarray(start) + t * np.asarray(velocity)).astype(np.float32)[None]
    return Crowd(positions=jnp.asarray(pos), present=jnp.ones((1, steps), bool))


def _swap() -> Scenario:
    # two robots swap places head-on; slot 2 is padding; the absent humans sit at the origin
    return _scenario([(-3.0, 0.0), (3.0, 0.0), (0.0, 0.0)], [(3.0, 0.0), (-3.0, 0.0), (0.0, 0.0)],
                     [True, True, False])


# ----------------------------------------------------------------------------------------------
# Pure helpers (no pyrvo needed)
# ----------------------------------------------------------------------------------------------


def _signed_area(vertices) -> float:
    v = np.asarray(vertices)
    return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))


def test_circle_polygon_is_ccw_and_circumscribes_the_circle():
    poly = np.asarray(circle_polygon(1.0, -2.0, 0.5, 16))
    assert poly.shape == (16, 2)
    assert _signed_area(poly) > 0  # counter-clockwise
    radii = np.linalg.norm(poly - (1.0, -2.0), axis=1)
    np.testing.assert_allclose(radii, 0.5 / math.cos(math.pi / 16), rtol=1e-12)
    midpoints = 0.5 * (poly + np.roll(poly, -1, axis=0))  # the closest points of each edge
    np.testing.assert_allclose(np.linalg.norm(midpoints - (1.0, -2.0), axis=1), 0.5, rtol=1e-12)


def test_box_polygon_is_ccw_with_the_right_corners():
    poly = box_polygon(1.0, 2.0, 0.5, 0.25)
    assert _signed_area(poly) == pytest.approx(4 * 0.5 * 0.25)
    assert sorted(poly) == [(0.5, 1.75), (0.5, 2.25), (1.5, 1.75), (1.5, 2.25)]


def test_preferred_velocity_slows_inside_the_slow_radius_and_stops_near_the_goal():
    goal = np.zeros(2)
    pos = np.array([[5.0, 0.0], [0.0, -0.5], [0.05, 0.0]])
    v = preferred_velocity(pos, goal, 1.2, 1.0, 0.1)
    np.testing.assert_allclose(v, [[-1.2, 0.0], [0.0, 0.6], [0.0, 0.0]], atol=1e-12)


def test_human_states_backward_difference_velocity():
    pos = np.zeros((2, 4, 2))
    pos[0, :, 0] = [0.0, 0.1, 0.3, 0.6]
    pos[1, :, 1] = [9.0, 5.0, 5.2, 5.4]
    present = np.array([[True] * 4, [False, True, True, True]])
    p, v, here = human_states(pos, present, 0, 0.1)
    np.testing.assert_allclose(v, 0.0)  # no earlier step: no velocity
    p, v, here = human_states(pos, present, 1, 0.1)
    np.testing.assert_allclose(v, [[1.0, 0.0], [0.0, 0.0]], atol=1e-12)  # human 1 just entered
    p, v, here = human_states(pos, present, 3, 0.1)
    np.testing.assert_allclose(v, [[3.0, 0.0], [0.0, 2.0]], atol=1e-9)
    np.testing.assert_allclose(p, pos[:, 3])
    _, _, here = human_states(pos, present, 4, 0.1)  # past the timeline: absent
    assert not here.any()


@pytest.mark.parametrize("field, value", [("circle_sides", 2), ("max_neighbors", 0), ("time_horizon", 0.0),
                                          ("radius_margin", -0.1), ("preferred_speed", float("nan"))])
def test_bad_params_name_the_field(field, value):
    with pytest.raises(ConfigError, match=f"OrcaParams.{field}"):
        OrcaParams(**{field: value})


def test_missing_pyrvo_raises_missing_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrvo", None)  # makes `import pyrvo` raise ImportError
    with pytest.raises(MissingExtraError, match=r"mrrd-jax\[baselines\]"):
        run_trial(_swap(), KEY, WORLD, "perfect")


def test_bad_inputs_raise_clear_errors():
    batch = jax.tree.map(lambda a: jnp.stack([a, a]), _swap())
    with pytest.raises(ValueError, match="scenario.starts: expected one trial"):
        run_trial(batch, KEY, WORLD, "perfect")
    with pytest.raises(ValueError, match="unknown predictor"):
        run_trial(_swap(), KEY, WORLD, "clairvoyant")


# ----------------------------------------------------------------------------------------------
# Trials (need pyrvo)
# ----------------------------------------------------------------------------------------------


@pytest.fixture
def rvo():
    return pytest.importorskip("pyrvo")


def _metrics(rollout, scenario, times):
    return rollout_metrics(rollout, scenario, times, world=WORLD)


def test_two_robot_swap_reaches_goals_without_collision(rvo):
    scenario = _swap()
    rollout, times = run_trial(scenario, KEY, WORLD, "perfect")
    pos = np.asarray(rollout.positions)
    assert pos.shape == (3, STEPS + 1, 2)
    assert np.isfinite(pos).all()
    np.testing.assert_array_equal(pos[:, 0], np.asarray(scenario.starts))
    np.testing.assert_array_equal(pos[2], 0.0)  # padding slot never moves
    arrival = np.asarray(rollout.arrival_step)
    assert (arrival[:2] >= 0).all() and arrival[2] == -1
    final = np.linalg.norm(pos[:2, -1] - np.asarray(scenario.goals)[:2], axis=-1)
    assert (final < WORLD.goal_tolerance).all()
    m = _metrics(rollout, scenario, times)
    assert not m["rr"] and m["arrival"]
    # ORCA keeps the agents' combined radius 2 * (0.15 + 0.05) = 0.40 m (measured 0.4002 m)
    assert m["min_robot_distance"] >= WORLD.robot_robot_distance
    assert m["min_robot_distance"] > 0.39
    assert m["max_speed"] <= OrcaParams().max_speed + 1e-3


def test_absent_humans_do_not_disturb_the_robots(rvo):
    # the absent human placeholders of empty_crowd sit at the origin, on the robot's straight line
    scenario = _scenario([(-3.0, 0.0)], [(3.0, 0.0)])
    rollout, _ = run_trial(scenario, KEY, WORLD, "perfect")
    pos = np.asarray(rollout.positions)[0]
    assert np.abs(pos[:, 1]).max() < 1e-4
    # cruise at the preferred speed: 1.2 m/s * 0.1 s per step, before the 1 m slow-down zone
    np.testing.assert_allclose(np.diff(pos[:20, 0]), 0.12, atol=1e-4)


def test_robot_avoids_a_non_reactive_human_walking_at_it(rvo):
    # a human walks from the robot's goal straight down its line at 1 m/s, ignoring the robot
    scenario = _scenario([(-3.0, 0.0)], [(3.0, 0.0)], crowd=_walker((3.0, 0.0), (-1.0, 0.0)))
    rollout, times = run_trial(scenario, KEY, WORLD, "perfect")
    m = _metrics(rollout, scenario, times)
    # measured: 0.550 m, the combined ORCA radius (0.15 + 0.05) + (0.30 + 0.05); lateral detour 0.56 m
    assert not m["rh"]
    assert m["min_human_distance"] > WORLD.robot_human_distance + 0.05
    assert np.abs(np.asarray(rollout.positions)[0, :, 1]).max() > 0.3
    assert m["arrival"]


def test_human_radius_extra_widens_the_berth(rvo):
    scenario = _scenario([(-3.0, 0.0)], [(3.0, 0.0)], crowd=_walker((3.0, 0.0), (-1.0, 0.0)))
    plain, _ = run_trial(scenario, KEY, WORLD, "perfect")
    wide, _ = run_trial(scenario, KEY, WORLD, "perfect", params=OrcaParams(human_radius_extra=0.2))
    plain, wide = _metrics(plain, scenario, None), _metrics(wide, scenario, None)
    assert wide["min_human_distance"] > plain["min_human_distance"] + 0.15  # measured 0.750 vs 0.550 m


def test_robot_goes_around_a_circle_obstacle_on_its_line(rvo):
    world_map = make_map(circles=[(0.0, 0.2, 0.75)])  # the straight line y = 0 cuts through it
    scenario = _scenario([(-3.0, 0.0)], [(3.0, 0.0)], world_map=world_map)
    rollout, times = run_trial(scenario, KEY, WORLD, "perfect")
    m = _metrics(rollout, scenario, times)
    # the polygon circumscribes the circle and the agent radius is 0.20 m: measured SDF 0.204 m
    assert not m["ro"] and m["min_obstacle_sdf"] > WORLD.robot_radius
    assert m["arrival"]


def test_box_obstacle_is_solid(rvo):
    # a box across the line y = 0 (its lower edge 0.3 m below the line): the robot must go round it
    world_map = make_map(boxes=[(0.0, 0.2, 0.5, 0.5)])
    scenario = _scenario([(-3.0, 0.0)], [(3.0, 0.0)], world_map=world_map)
    rollout, times = run_trial(scenario, KEY, WORLD, "perfect")
    m = _metrics(rollout, scenario, times)
    assert not m["ro"] and m["min_obstacle_sdf"] > WORLD.robot_radius  # measured 0.200 m (clockwise: -0.30)
    # (it then stalls at the flat face square to its goal: ORCA is local, so arrival is not asserted)


def test_planning_times_and_determinism(rvo):
    scenario = _swap()
    first, times = run_trial(scenario, KEY, WORLD, "perfect")
    second, times2 = run_trial(scenario, jax.random.PRNGKey(1), WORLD, "constant_velocity")
    assert times.shape == (WORLD.max_iterations,) and times.dtype == np.float64
    assert np.isfinite(times).all() and (times >= 0).all()  # reactive robots are simulated every block
    assert np.asarray(first.planned_flag).all()
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(second)):  # key / predictor do not matter
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_freeze_at_goal_holds_arrived_robots(rvo):
    scenario = _swap()
    rollout, times = run_trial(scenario, KEY, WORLD, "perfect", params=OrcaParams(freeze_at_goal=True))
    pos = np.asarray(rollout.positions)
    arrival = np.asarray(rollout.arrival_step)
    for i in range(2):
        held = pos[i, arrival[i]:]
        np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    # nothing is planned once every robot stands at its goal
    last = int(arrival[:2].max())
    planned = np.asarray(rollout.planned_flag)
    expect = np.arange(WORLD.max_iterations) * WORLD.execute < last  # blocks starting before the last arrival
    np.testing.assert_array_equal(planned, expect)
    np.testing.assert_array_equal(np.isfinite(times), expect)
    status = np.asarray(rollout.status)
    assert (status[~expect, :2] == 1).all() and (status[:, 2] == 4).all()  # at goal / inactive


def _data_root() -> Path | None:
    env = os.environ.get("MRRD_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data" / "eth_ucy"
    return root if root.is_dir() else None


def test_ucy_trial_smoke(rvo):
    root = _data_root()
    if root is None:
        pytest.skip("ETH/UCY data folder not found (set MRRD_DATA)")
    batch = make_scenarios(0, 1, 10, "spheres", "ucy", data_root=root)
    scenario = jax.tree.map(lambda a: a[0], batch)
    rollout, times = run_trial(scenario, KEY, WORLD, "perfect")
    assert np.asarray(rollout.positions).shape == (10, STEPS + 1, 2)
    assert np.isfinite(np.asarray(rollout.positions)).all() and np.isfinite(times).all()
    m = _metrics(rollout, scenario, times)
    # measured on this trial: no R-R / R-O, 9 of 10 robots arrive (one stalls behind standing humans)
    assert not m["rr"] and not m["ro"]
    assert m["arrival_rate"] >= 0.8
