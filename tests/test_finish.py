"""The final approach (``SamplerConfig.finish_speed``): a sample that reaches the goal within the
segment is also read faster, along the same route, and taken where that copy is feasible.

Without it the urgency floor (u >= H) makes such a sample take the whole 3.1 s segment, so a
robot 1 m from its goal creeps in at about 0.3 m/s and covers half the rest per executed 1.6 s.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.config import ConfigError, SamplerConfig, WorldConfig
from mrrd_jax.planner import BUNDLED_MODEL, load_planner
from mrrd_jax.sampler import bend_to_goal, compiled_generate, make_query, make_scene, retime_finish

WORLD = WorldConfig()
H, DT = WORLD.horizon, WORLD.dt


def _straight(length: float) -> np.ndarray:
    """(1, H, 2) m: a straight path of ``length`` m along x at a constant pace over the segment."""
    x = length * np.arange(H) / (H - 1)
    return np.stack([x, np.zeros(H)], axis=-1)[None].astype(np.float32)


def _speeds(path: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(path, axis=-2), axis=-1) / DT


@pytest.mark.parametrize("length", [0.4, 1.0, 2.0])
def test_a_short_approach_is_read_faster_along_the_same_route(length):
    path = _straight(length)
    quick = np.asarray(retime_finish(jnp.asarray(path), jnp.array([True]), 1.3, 2.0, DT)[0])[0]
    np.testing.assert_array_equal(quick[:2], path[0, :2])  # the pins stay
    np.testing.assert_allclose(quick[:, 1], 0.0, atol=1e-7)  # the same (straight) route
    assert np.all(np.diff(quick[:, 0]) >= -1e-6)  # never backwards
    done = int(np.argmax(np.abs(quick[:, 0] - length) < 1e-5))
    assert done < H - 1 - 10  # at the goal at least 1 s sooner than the segment's end
    np.testing.assert_allclose(quick[done:], np.broadcast_to(path[0, -1], (H - done, 2)), atol=1e-5)  # then held
    v = _speeds(quick)
    assert v.max() <= 1.3 + 1e-4
    assert abs(v[0] - _speeds(path[0])[0]) < 1e-5  # the first step is the robot's own velocity


def test_a_row_at_speed_or_not_used_is_left_alone():
    fast = _straight(5.0)  # 1.6 m/s over the segment: faster than the finish speed
    both = np.concatenate([fast, _straight(1.0)])
    out, changed = retime_finish(jnp.asarray(both), jnp.array([True, False]), 1.3, 2.0, DT)
    np.testing.assert_allclose(np.asarray(out), both, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(changed), [False, False])
    _, changed = retime_finish(jnp.asarray(both), jnp.array([True, True]), 1.3, 2.0, DT)
    np.testing.assert_array_equal(np.asarray(changed), [False, True])


@pytest.mark.parametrize("acceleration", [1.0, 4.0])
def test_the_speed_ramps_up_and_brakes_at_the_asked_acceleration(acceleration):
    path = _straight(2.0)  # 0.65 m/s over the segment
    v = _speeds(np.asarray(retime_finish(jnp.asarray(path), jnp.array([True]), 1.3, acceleration, DT)[0])[0])
    dv = np.diff(v) / DT  # m/s^2
    assert np.abs(dv).max() <= acceleration * 1.02 + 1e-3, dv  # up, cruise, down: never harder
    assert v.max() > 1.3 - 1e-3  # it does reach the cruise speed on 2 m
    stopped = int(np.argmax(v < 1e-6))
    assert np.all(v[stopped:] < 1e-6) and v[stopped - 1] <= acceleration * DT + 1e-3  # braked to a stop


def test_the_robot_enters_the_goal_tolerance_at_the_arrival_speed():
    """The execution stops a robot where it comes within the goal tolerance: the profile brakes to
    the arrival speed by then, so that stop is gentle."""
    tol = WORLD.goal_tolerance
    path = _straight(1.5)
    quick = np.asarray(retime_finish(jnp.asarray(path), jnp.array([True]), 1.3, 1.0, DT, 0.3, tol)[0])[0]
    v = _speeds(quick)
    inside = np.linalg.norm(quick - path[0, -1], axis=-1) <= tol
    first = int(np.argmax(inside))
    assert 0 < first < H - 1 - 10
    assert v[first - 1] <= 0.3 + 0.05  # the step into the tolerance
    assert v.max() > 0.8  # and it did hurry before


def test_a_robot_faster_than_the_finish_speed_brakes_instead_of_overshooting():
    x = np.concatenate([[0.0], 0.2 + 0.6 * np.arange(H - 1) / (H - 2)])  # 2 m/s pinned step, then 0.2 m/s
    path = np.stack([x, np.zeros(H)], axis=-1)[None].astype(np.float32)
    quick = np.asarray(retime_finish(jnp.asarray(path), jnp.array([True]), 1.3, 2.0, DT)[0])[0]
    assert quick[:, 0].max() <= 0.8 + 1e-5  # never past the goal
    v = _speeds(quick)
    assert v[0] == pytest.approx(2.0, abs=1e-4) and v[1:].max() <= 2.0 + 1e-4


def test_finish_settings_are_validated():
    with pytest.raises(ConfigError, match="finish_speed"):
        SamplerConfig(finish_speed=-1.0)
    with pytest.raises(ConfigError, match="finish_acceleration"):
        SamplerConfig(finish_acceleration=0.0)
    assert SamplerConfig().finish_pace == SamplerConfig().max_speed  # on by default, at the sampler's walking pace
    assert SamplerConfig(finish_speed=0.0).finish_pace == 0.0  # off
    with pytest.raises(ConfigError, match="finish_reach"):
        SamplerConfig(finish_reach=-0.1)


def test_bending_to_the_goal_keeps_the_pins_and_ends_on_the_goal():
    path = jnp.asarray(_straight(1.0))
    goal = jnp.asarray([[1.1, 0.2]])
    bent = np.asarray(bend_to_goal(path, goal))
    np.testing.assert_allclose(bent[0, :2], np.asarray(path)[0, :2], atol=1e-7)  # position and velocity pins
    np.testing.assert_allclose(bent[0, -1], [1.1, 0.2], atol=1e-6)
    shift = np.linalg.norm(bent[0] - np.asarray(path)[0], axis=-1)
    assert np.all(np.diff(shift) >= -1e-7) and shift[-1] == pytest.approx(np.hypot(0.1, 0.2), abs=1e-6)


@pytest.fixture(scope="module")
def bundled():
    if not (BUNDLED_MODEL / "config.json").exists():
        pytest.skip(f"the bundled model is not exported ({BUNDLED_MODEL} has no config.json)")
    return load_planner()


def test_a_robot_near_its_goal_arrives_within_the_executed_steps(bundled):
    """1 m from the goal, walking toward it at 0.3 m/s: without the finish the chosen sample is not
    within the goal tolerance after the K executed steps; with it, it is, and sooner."""
    sampler = SamplerConfig(samples=6, steps=4, finish_speed=0.0)
    start = np.array([[0.0, 1.0], [0.0, -1.0]], np.float32)
    goal = start + np.array([1.0, 0.0], np.float32)
    query = make_query(start, goal, np.array([[0.3, 0.0], [0.3, 0.0]], np.float32))
    key, scene = jax.random.PRNGKey(3), make_scene(horizon=H)
    slow = compiled_generate(bundled.graphdef, bundled.config, sampler, WORLD)(bundled.params, key, query, scene)
    fin = compiled_generate(bundled.graphdef, bundled.config, dataclasses.replace(sampler, finish_speed=1.3),
                            WORLD)(bundled.params, key, query, scene)
    k = WORLD.execute

    def arrival(path):  # (N, H, 2) -> (N,) first waypoint within the tolerance (H if none)
        close = np.linalg.norm(np.asarray(path) - goal[:, None], axis=-1) <= WORLD.goal_tolerance
        return np.where(close.any(axis=1), close.argmax(axis=1), H)

    assert np.all(arrival(slow.path) > k), arrival(slow.path)
    assert np.all(arrival(fin.path) <= k), arrival(fin.path)
    assert np.all(np.asarray(fin.any_feasible))
    # the samples that do not reach the goal in the segment are untouched
    untouched = np.asarray(slow.urgency) > H
    np.testing.assert_allclose(np.asarray(fin.paths)[untouched], np.asarray(slow.paths)[untouched], atol=1e-6)


def test_a_sample_ending_just_short_of_the_goal_is_bent_onto_it(bundled):
    """Twelve robots 0.25-0.6 m from their goals, creeping toward them at 0.3 m/s: with this key one
    chosen sample ends 0.28 m from its goal, outside the 0.2 m tolerance, so that robot does not
    arrive within the executed steps; with finish_reach 0.5 m every chosen path reaches the goal by
    then, and paths that already ended inside the tolerance are unchanged."""
    rng = np.random.default_rng(3)
    n = 12
    start = rng.uniform(-5, 5, (n, 2)).astype(np.float32)
    angle = rng.uniform(0, 2 * np.pi, n)
    goal = (start + np.stack([np.cos(angle), np.sin(angle)], -1) * rng.uniform(0.25, 0.6, n)[:, None]).astype(np.float32)
    velocity = 0.3 * (goal - start) / np.linalg.norm(goal - start, axis=-1, keepdims=True)
    query, scene, key = make_query(start, goal, velocity), make_scene(horizon=H), jax.random.PRNGKey(0)
    out = {}
    for reach in (0.0, 0.5):
        sampler = SamplerConfig(samples=8, finish_reach=reach)
        out[reach] = compiled_generate(bundled.graphdef, bundled.config, sampler, WORLD)(bundled.params, key, query,
                                                                                          scene)
    k = WORLD.execute

    def arrived(path):  # (N,) within the tolerance by the last executed step
        return (np.linalg.norm(np.asarray(path)[:, : k + 1] - goal[:, None], axis=-1) < WORLD.goal_tolerance).any(1)

    assert not arrived(out[0.0].path).all()
    assert arrived(out[0.5].path).all()
    inside = np.linalg.norm(np.asarray(out[0.0].path)[:, -1] - goal, axis=-1) < WORLD.goal_tolerance
    np.testing.assert_allclose(np.asarray(out[0.5].path)[inside], np.asarray(out[0.0].path)[inside], atol=1e-6)
