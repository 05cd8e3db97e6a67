"""The reactive safety layer (mrrd_jax.safety) and its place in the execution (mrrd_jax.rolling).

Layer-level tests drive :func:`safe_step` in a ``lax.scan`` (one compile per test shape); the
rollout-level tests use a hand-written straight-line planner (no model), so the file runs in
seconds and each answer can be checked by hand.
"""

from __future__ import annotations

import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import subprocess_env

from mrrd_jax.collisions import robot_human_min_distance
from mrrd_jax.config import ConfigError, PlanConfig, SafetyConfig, WorldConfig
from mrrd_jax.rolling import Carry, execute, make_rollout, resolved_safety, rollout_host
from mrrd_jax.safety import Observation, observe_crowd, orca_half_plane, safe_step
from mrrd_jax.segment import STATUS_OK, SegmentPlan
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.maps import get_map, make_map, sdf
from mrrd_jax.world.scenarios import Scenario

WORLD = WorldConfig()
SAFETY = resolved_safety(PlanConfig())  # the defaults, speed limit resolved
EMPTY = get_map("empty")
KEY = jax.random.PRNGKey(0)
DT = WORLD.dt


def _run_layer(p0, nominal_fn, humans, human_vel, steps, world_map=EMPTY, cfg=SAFETY):
    """Drive robots (N, 2) from p0 for ``steps`` steps: humans (M, 2) walk at human_vel (M, 2) and are
    always present; nominal_fn(t, p) gives the plan's next positions. Returns robot (steps+1, N, 2) and
    human (steps+1, M, 2) tracks."""
    n = p0.shape[0]

    def step(state, t):
        p, v, h = state
        seen = Observation(positions=h, velocities=human_vel, present=jnp.ones(h.shape[0], bool))
        nxt, _ = safe_step(p, v, nominal_fn(t, p), jnp.ones(n, bool), seen, world_map, cfg, WORLD, cfg.max_speed)
        h_next = h + human_vel * DT
        return (nxt, (nxt - p) / DT, h_next), (nxt, h_next)

    init = (jnp.asarray(p0, jnp.float32), jnp.zeros_like(jnp.asarray(p0, jnp.float32)), jnp.asarray(humans, jnp.float32))
    _, (robots, people) = jax.lax.scan(step, init, jnp.arange(steps))
    return jnp.concatenate([init[0][None], robots]), jnp.concatenate([init[2][None], people])


def _min_distance(robots, people):
    """Smallest robot-human centre distance (m), sub-stepped like the metrics: robots (T, N, 2), people (T, M, 2)."""
    present = jnp.ones((people.shape[1], people.shape[0]), bool)
    d = jax.vmap(lambda path: robot_human_min_distance(path, jnp.swapaxes(people, 0, 1), present, WORLD.substeps))(
        jnp.swapaxes(robots, 0, 1))
    return float(jnp.min(d))


@pytest.mark.parametrize("offset", [0.0, 0.2, -0.35])
def test_parked_robot_steps_aside_for_a_walker_heading_at_it_and_comes_back(offset):
    """A walker at 1.4 m/s straight at a robot parked at the origin (exactly head-on, or a little off):
    the robot never comes within 0.45 m, and it is back home once the walker has passed."""
    home = jnp.zeros((1, 2))
    robots, people = _run_layer(home, lambda t, p: home, [[-5.0, offset]], jnp.asarray([[1.4, 0.0]]), 80)
    assert _min_distance(robots, people) >= WORLD.robot_human_distance
    excursion = float(jnp.max(jnp.linalg.norm(robots[:, 0], axis=-1)))
    assert 0.05 < excursion < 1.5, excursion  # it moved, but only aside
    np.testing.assert_allclose(np.asarray(robots[-1, 0]), [0.0, 0.0], atol=1e-3)


def test_without_the_layer_the_same_walker_collides():
    """The check above can fail: the parked robot executing its plan as is gets walked into."""
    people = jnp.asarray([[-5.0, 0.0]]) + jnp.asarray([[1.4, 0.0]]) * DT * jnp.arange(81.0)[:, None, None]
    robots = jnp.zeros((81, 1, 2))
    assert _min_distance(robots, people) < WORLD.robot_human_distance


APPEAR = 10  # step at which the crossing walker appears


def _crossing_walker(k: int, horizon: int = WORLD.horizon):
    """A plan (made with nobody around) driving one robot +x at 1 m/s, and a walker who appears at
    step APPEAR, 1.5 m ahead of the robot and 2.1 m to the side, and walks across the robot's line
    at 1.4 m/s, timed to meet it at step 25: (path (1, H, 2), run), run(safety) -> (track (K+1, 2)
    m, adjusted (K, 1) bool, closest robot-human distance m) of K executed steps."""
    world = WorldConfig(execute=k, horizon=horizon)
    start = np.zeros((1, 2), np.float32)
    path = start[:, None] + np.array([1.0, 0.0], np.float32) * DT * np.arange(world.horizon, dtype=np.float32)[:, None]
    t = np.arange(80)
    walker = np.stack([np.full(t.size, 2.5), -2.1 + 1.4 * DT * (t - APPEAR)], -1).astype(np.float32)
    crowd = Crowd(positions=jnp.asarray(walker[None]), present=jnp.asarray((t >= APPEAR)[None]))
    carry = Carry(position=jnp.asarray(start), velocity=jnp.asarray([[1.0, 0.0]]), arrived=jnp.zeros(1, bool),
                  arrival_step=jnp.full(1, -1, jnp.int32), key=KEY)
    goals = jnp.asarray([[20.0, 0.0]])

    def run(safety):
        _, executed, adjusted = execute(carry, jnp.asarray(path), goals, 0, world, robot_mask=jnp.ones(1, bool),
                                        safety=safety, scene=(crowd, EMPTY))
        track = jnp.concatenate([carry.position[None], executed])[:, 0]  # (K+1, 2)
        closest = float(robot_human_min_distance(track, crowd.positions[:, : k + 1], crowd.present[:, : k + 1],
                                                 WORLD.substeps))
        return np.asarray(track), np.asarray(adjusted), closest

    return path, run


def test_a_walker_who_enters_after_the_plan_and_crosses_the_path_is_avoided():
    """The crossing walker of :func:`_crossing_walker`, over 30 steps. Executed through the layer
    (observations only), no collision; executed as planned, one."""
    _, run = _crossing_walker(30)
    _, adjusted, safe = run(SAFETY)
    _, untouched, plain = run(None)
    assert plain < WORLD.robot_human_distance
    assert safe >= WORLD.robot_human_distance
    assert not adjusted[:APPEAR].any() and adjusted.any()
    assert not untouched.any()


def test_a_gentle_return_avoids_the_same_walker_and_rejoins_the_plan_without_a_dash():
    """The same walker over 60 steps, with ``return_time``: still no collision, and once the walker
    has passed the robot steers back with the plan's velocity plus offset / return_time instead of
    the whole offset in one step, so its top speed stays lower (and its top acceleration no
    higher); it ends within 0.1 m of its plan."""
    import dataclasses

    k = 60
    path, run = _crossing_walker(k, horizon=64)
    out = {}
    for name, return_time in (("snap", None), ("gentle", 0.5)):
        track, _, closest = run(dataclasses.replace(SAFETY, return_time=return_time))
        assert closest >= WORLD.robot_human_distance, name
        speed = np.linalg.norm(np.diff(track, axis=0), axis=-1) / DT
        acc = np.linalg.norm(np.diff(track, 2, axis=0), axis=-1) / DT**2
        out[name] = (speed.max(), acc.max(), np.linalg.norm(track[-1] - path[0, k]))
    assert out["gentle"][0] < out["snap"][0] and out["gentle"][1] <= out["snap"][1] + 1e-6, out
    assert out["gentle"][2] < 0.1, out


def _between_two_walkers(cfg):
    """A robot whose plan heads +x at 1.3 m/s, straight between two walkers side by side (0.9 m
    apart, 3 m ahead) coming at it at 1.5 m/s: (robot track (T, 2), closest robot-human distance)."""
    robots, people = _run_layer(jnp.zeros((1, 2)), lambda t, p: p + jnp.asarray([[1.3 * DT, 0.0]]),
                                [[3.0, 0.45], [3.0, -0.45]], jnp.asarray([[-1.5, 0.0], [-1.5, 0.0]]), 100, cfg=cfg)
    return np.asarray(robots[:, 0]), _min_distance(robots, people)


def test_a_robot_between_two_oncoming_walkers_slips_out_instead_of_being_pushed_ahead():
    """The pair leaves no gap and does not yield. With the side step the robot gets out of their
    way (never backing off more than 0.6 m) and goes on along its plan; without it, ORCA's nearest
    admissible velocity backs it off at the walkers' speed for as long as they walk (12 m in 10 s).
    No collision either way."""
    import dataclasses

    track, closest = _between_two_walkers(dataclasses.replace(SAFETY, side_step_speed=1.0))
    assert closest >= WORLD.robot_human_distance
    assert track[:, 0].min() > -0.6 and track[-1, 0] > 10.0, track[[0, 50, -1]]
    pushed, closest_off = _between_two_walkers(dataclasses.replace(SAFETY, side_step_speed=0.0))
    assert closest_off >= WORLD.robot_human_distance
    assert pushed[:, 0].min() < -10.0


def test_side_step_leaves_a_nominal_that_meets_every_human_line_alone_and_steps_to_the_walkers_right():
    from mrrd_jax.safety import side_step

    lines = (jnp.asarray([[-1.0, 0.0]]), jnp.asarray([-2.0]), jnp.asarray([True]))  # v_x <= 2
    v_nom = jnp.asarray([1.0, 0.3])
    out, stepped = side_step(v_nom, v_nom, lines, jnp.asarray([[3.0, 0.0]]), jnp.asarray([[-1.4, 0.0]]), 1.0)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(v_nom))
    assert not bool(stepped)
    # a parked robot, a walker exactly head-on (walking -x): the line asks it to back off; the step
    # is 1 m/s to his right (-x heading: his right is +y), the backing off along his heading kept
    lines = (jnp.asarray([[-1.0, 0.0]]), jnp.asarray([0.5]), jnp.asarray([True]))  # v_x <= -0.5
    out, stepped = side_step(jnp.zeros(2), jnp.asarray([-0.5, 0.0]), lines, jnp.asarray([[1.0, 0.0]]),
                             jnp.asarray([[-1.4, 0.0]]), 1.0)
    assert bool(stepped)
    np.testing.assert_allclose(np.asarray(out), [-0.5, 1.0], atol=1e-6)


def test_a_safe_nominal_step_is_left_unchanged_exactly():
    rng = np.random.default_rng(3)
    p = rng.uniform(-5, 5, (6, 2)).astype(np.float32) * np.array([3.0, 1.0], np.float32)  # robots > 0.3 m apart
    v = rng.normal(0, 0.5, (6, 2)).astype(np.float32)
    nominal = p + (v + rng.normal(0, 0.05, (6, 2)).astype(np.float32)) * DT  # well within the limits
    far = Observation(positions=jnp.asarray([[40.0, 40.0], [-40.0, 40.0]]), velocities=jnp.zeros((2, 2)),
                      present=jnp.asarray([True, True]))
    nxt, viol = jax.jit(safe_step, static_argnames=("cfg", "world", "v_max"))(
        jnp.asarray(p), jnp.asarray(v), jnp.asarray(nominal), jnp.ones(6, bool), far, EMPTY, cfg=SAFETY, world=WORLD,
        v_max=SAFETY.max_speed)
    np.testing.assert_array_equal(np.asarray(nxt), nominal)
    assert float(jnp.max(viol)) == 0.0


def _pair_distance(p):
    d = jnp.linalg.norm(p[:, None] - p[None], axis=-1)
    return jnp.min(jnp.where(jnp.eye(p.shape[0], dtype=bool), jnp.inf, d))


def test_robot_robot_and_obstacle_clearance_are_never_made_worse():
    """Random scenes (robots near each other, near obstacles, humans pushing them): wherever the nominal
    step keeps robot-robot >= 0.30 m and SDF >= 0.15 m, so does the layer's."""
    circles = np.array([[0.0, 0.0, 1.0], [2.5, 0.5, 0.6]], np.float32)
    world_map = make_map(circles=circles)
    rng = np.random.default_rng(0)
    scenes = 200
    n, m = 4, 6
    p = rng.uniform(-3.0, 3.0, (scenes, n, 2)).astype(np.float32)
    v = rng.normal(0.0, 0.6, (scenes, n, 2)).astype(np.float32)
    nominal = p + (v + rng.normal(0.0, 0.3, (scenes, n, 2)).astype(np.float32)) * DT
    humans = rng.uniform(-3.5, 3.5, (scenes, m, 2)).astype(np.float32)
    hvel = rng.normal(0.0, 1.0, (scenes, m, 2)).astype(np.float32)

    def one(p, v, nom, h, hv):
        seen = Observation(positions=h, velocities=hv, present=jnp.ones(m, bool))
        nxt, _ = safe_step(p, v, nom, jnp.ones(n, bool), seen, world_map, SAFETY, WORLD, SAFETY.max_speed)
        return nxt

    out = jax.jit(jax.vmap(one))(p, v, nominal, humans, hvel)
    rr_nom, rr_out = jax.vmap(_pair_distance)(jnp.asarray(nominal)), jax.vmap(_pair_distance)(out)
    so_nom = jnp.min(sdf(world_map, jnp.asarray(nominal)), axis=1)
    so_out = jnp.min(sdf(world_map, out), axis=1)
    ok = np.asarray((rr_nom >= WORLD.robot_robot_distance) & (so_nom >= WORLD.robot_radius))
    start_ok = np.asarray((jax.vmap(_pair_distance)(jnp.asarray(p)) >= WORLD.robot_robot_distance)
                          & (jnp.min(sdf(world_map, jnp.asarray(p)), axis=1) >= WORLD.robot_radius))
    case = ok & start_ok
    assert case.sum() > 50  # the property is checked on many scenes
    assert np.all(np.asarray(rr_out)[case] >= WORLD.robot_robot_distance - 1e-4)
    assert np.all(np.asarray(so_out)[case] >= WORLD.robot_radius - 1e-4)
    moved = np.linalg.norm(np.asarray(out) - nominal, axis=-1).max(axis=1)
    assert (moved[case] > 1e-3).sum() > 10  # and the layer did act on many of them
    speed = np.linalg.norm((np.asarray(out) - p) / DT, axis=-1)
    accel = np.linalg.norm((np.asarray(out) - p) / DT - v, axis=-1) / DT
    assert speed.max() <= SAFETY.max_speed + 1e-3 or np.all(np.linalg.norm(v, axis=-1) > SAFETY.max_speed)
    assert np.all(accel[np.linalg.norm(v, axis=-1) <= SAFETY.max_speed] <= SAFETY.max_acceleration + 1e-2)


def _random_scenes(seed: int, scenes: int, n: int = 3, m: int = 5):
    """Random layer scenes: ``scenes`` x ``n`` robots (positions, velocities, nominal next positions with
    a random velocity change) among ``m`` walkers on the empty map. Returns (p, v, nominal, run), where
    run(cfg) -> (next positions, violations) of the jitted, vmapped safe_step over all scenes."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-3.0, 3.0, (scenes, n, 2)).astype(np.float32)
    v = rng.normal(0.0, 0.6, (scenes, n, 2)).astype(np.float32)
    nominal = p + (v + rng.normal(0.0, 0.4, (scenes, n, 2)).astype(np.float32)) * DT
    humans = rng.uniform(-3.5, 3.5, (scenes, m, 2)).astype(np.float32)
    hvel = rng.normal(0.0, 1.0, (scenes, m, 2)).astype(np.float32)

    def run(cfg):
        def one(p, v, nom, h, hv):
            seen = Observation(positions=h, velocities=hv, present=jnp.ones(m, bool))
            return safe_step(p, v, nom, jnp.ones(n, bool), seen, EMPTY, cfg, WORLD, cfg.max_speed)

        nxt, viol = jax.jit(jax.vmap(one))(p, v, nominal, humans, hvel)
        return np.asarray(nxt), np.asarray(viol)

    return p, v, nominal, run


def test_inertia_changes_only_the_objective_and_never_a_larger_velocity_change():
    """SafetyConfig.inertia: on random scenes where every constraint can hold, the layer with inertia
    keeps them all too (the same constraints), changes the robot's velocity by no more than without
    it (it minimises |v - v_nom|^2 + inertia |v - v_now|^2 over the same convex set), and leaves an
    admissible nominal exactly as it is."""
    import dataclasses

    p, v, nominal, run = _random_scenes(seed=1, scenes=200)
    plain = dataclasses.replace(SAFETY, side_step_speed=0.0, inertia=0.0)
    heavy = dataclasses.replace(plain, inertia=3.0)
    (out0, viol0), (out3, viol3) = run(plain), run(heavy)
    feasible = np.all(viol0 <= 1e-4, axis=-1)  # (scenes, n)
    changed = np.linalg.norm(out0 - nominal, axis=-1) > 1e-5
    assert (feasible & changed).sum() > 30 and (~changed).sum() > 30  # both cases are exercised
    assert np.all(viol3[feasible] <= 1e-4)
    dv0 = np.linalg.norm((out0 - p) / DT - v, axis=-1)
    dv3 = np.linalg.norm((out3 - p) / DT - v, axis=-1)
    assert np.all(dv3[feasible] <= dv0[feasible] + 1e-3)
    assert (dv3[feasible & changed] < dv0[feasible & changed] - 1e-3).sum() > 10  # and it does act
    np.testing.assert_array_equal(out3[~changed], out0[~changed])  # an admissible nominal, as it is


def test_gentle_acceleration_keeps_every_constraint_and_falls_back_to_the_hard_limit():
    """SafetyConfig.gentle_acceleration on random scenes: where the gentle answer keeps every
    constraint it is taken, so the velocity changes by at most the gentle limit; elsewhere the
    answer is exactly the hard limit's (the layer without it). Every constraint that holds without
    it holds with it too (the same constraints), both cases occur, and a plan kink of 5 m/s^2 with
    nobody near is eased to the gentle 3 m/s^2, along the kink."""
    import dataclasses

    p, v, _, run = _random_scenes(seed=2, scenes=300)
    gentle = dataclasses.replace(SAFETY, gentle_acceleration=3.0)
    (out8, viol8), (out3, viol3) = run(SAFETY), run(gentle)
    dv3 = np.linalg.norm((out3 - p) / DT - v, axis=-1) / DT  # m/s^2
    took_gentle = np.all(viol3 <= 1e-6, axis=-1) & (dv3 <= 3.0 + 1e-3)
    same = np.all(np.abs(out3 - out8) <= 1e-6, axis=-1)
    assert np.all(took_gentle | same)  # gentle where it is safe, else the hard limit's answer
    assert (took_gentle & ~same).sum() > 30 and (~took_gentle).sum() > 10  # both cases are exercised
    assert np.all(viol3[np.all(viol8 <= 1e-6, axis=-1)] <= 1e-6)

    far = Observation(positions=jnp.asarray([[9.0, 9.0]]), velocities=jnp.zeros((1, 2)), present=jnp.ones(1, bool))
    kink, _ = safe_step(jnp.zeros((1, 2)), jnp.asarray([[1.0, 0.0]]), jnp.asarray([[0.1, 0.05]]), jnp.ones(1, bool),
                        far, EMPTY, gentle, WORLD, 1.8)
    np.testing.assert_allclose(np.asarray(kink) / DT, [[1.0, 0.3]], atol=1e-4)  # 0.5 m/s of kink -> 0.3 in one step
    with pytest.raises(ConfigError, match="gentle_acceleration"):
        SafetyConfig(gentle_acceleration=9.0)
    with pytest.raises(ConfigError, match="gentle_acceleration"):
        SafetyConfig(gentle_acceleration=0.0)


def test_orca_half_plane_geometry():
    """A neighbour 2 m ahead, R = 0.5, tau = 1: closing at 1.8 m/s, contact comes within tau and the
    closest exit of the velocity obstacle is slowing to 1.5 m/s (the cut-off disc, normal -p); closing
    at 1 m/s, contact comes after tau and the current velocity satisfies its own half-plane."""
    u, n = orca_half_plane(jnp.asarray([2.0, 0.0]), jnp.asarray([1.8, 0.0]), 0.5, 1.0, 0.1)
    np.testing.assert_allclose(np.asarray(n), [-1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(u), [-0.3, 0.0], atol=1e-5)
    u, n = orca_half_plane(jnp.asarray([2.0, 0.0]), jnp.asarray([1.0, 0.0]), 0.5, 1.0, 0.1)
    assert float(jnp.dot(u, n)) < 0.0
    # passing beside: the closest exit is a leg, normal perpendicular-ish to the approach
    u, n = orca_half_plane(jnp.asarray([2.0, 0.3]), jnp.asarray([1.8, 0.0]), 0.5, 1.0, 0.1)
    assert float(n[1]) < -0.5 and float(jnp.linalg.norm(n)) == pytest.approx(1.0, abs=1e-5)


def test_observation_uses_only_the_past():
    pos = jnp.asarray([[[0.0, 0.0], [0.1, 0.0], [0.3, 0.0], [9.0, 9.0]]])  # (1, 4, 2)
    present = jnp.asarray([[True, True, True, True]])
    seen = observe_crowd(pos, present, 2, DT)
    np.testing.assert_allclose(np.asarray(seen.velocities), [[2.0, 0.0]], atol=1e-5)  # (0.3 - 0.1) / 0.1, not step 3
    np.testing.assert_allclose(np.asarray(seen.positions), [[0.3, 0.0]])
    assert not bool(observe_crowd(pos, present, 7, DT).present[0])  # past the timeline: nobody


def test_safe_step_jits_vmaps_without_retracing():
    traces = []

    def fn(p, nominal, h):
        traces.append(1)
        seen = Observation(positions=h, velocities=jnp.zeros_like(h), present=jnp.ones(h.shape[0], bool))
        return safe_step(p, jnp.zeros_like(p), nominal, jnp.ones(p.shape[0], bool), seen, EMPTY, SAFETY, WORLD,
                         SAFETY.max_speed)[0]

    jitted = jax.jit(jax.vmap(fn))
    rng = np.random.default_rng(1)
    outs = []
    for _ in range(3):
        p = jnp.asarray(rng.uniform(-2, 2, (5, 3, 2)), jnp.float32)
        outs.append(jitted(p, p + 0.05, jnp.asarray(rng.uniform(-2, 2, (5, 4, 2)), jnp.float32)))
    assert len(traces) == 1
    single = jax.jit(fn)(p[0], p[0] + 0.05, jnp.asarray(rng.uniform(-2, 2, (4, 2)), jnp.float32))
    assert single.shape == (3, 2)


def test_safety_config_is_validated():
    with pytest.raises(ConfigError, match="look_ahead"):
        SafetyConfig(look_ahead=0.0)
    with pytest.raises(ConfigError, match="human_neighbours"):
        SafetyConfig(human_neighbours=0)
    with pytest.raises(ConfigError, match="side_step_speed"):
        SafetyConfig(side_step_speed=-1.0)
    with pytest.raises(ConfigError, match="inertia"):
        SafetyConfig(inertia=-0.5)
    assert resolved_safety(PlanConfig(safety=SafetyConfig(enabled=False))) is None
    assert resolved_safety(PlanConfig()).max_speed == PlanConfig().safety.max_speed == 1.8  # the smooth motion
    from mrrd_jax.config import sharp_motion

    assert resolved_safety(sharp_motion(PlanConfig())).max_speed == PlanConfig().sampler.speed_limit


# ----------------------------------------------------------------------------------------------
# In the rollout, with a straight-line planner
# ----------------------------------------------------------------------------------------------


def straight_line_plan(key, state) -> SegmentPlan:
    """Every robot walks straight to its goal at 1 m/s, ignoring humans (a plan that needs the layer)."""
    n, h = state.positions.shape[0], state.humans.shape[1]
    offset = state.goals - state.positions
    dist = jnp.linalg.norm(offset, axis=-1, keepdims=True)
    travelled = jnp.minimum(DT * jnp.arange(h, dtype=jnp.float32)[None, :], dist)
    paths = state.positions[:, None] + travelled[..., None] * (offset / jnp.maximum(dist, 1e-9))[:, None]
    zero = jnp.zeros((), jnp.int32)
    return SegmentPlan(paths=paths, urgency=jnp.zeros((n,), jnp.int32), status=jnp.full((n,), STATUS_OK, jnp.int32),
                       expansions=zero, solved=jnp.ones((), bool), remaining_conflicts=zero, search_conflicts=zero,
                       best_node=zero)


def _walker_scenario() -> Scenario:
    """Two robots crossing 4 m to their goals while a walker comes down their lines, and later walks
    through robot 0's goal after it has arrived."""
    steps = 208
    t = np.arange(steps)
    walker_a = np.stack([np.full(steps, 1.0), 4.0 - 1.3 * DT * t], -1)
    walker_b = np.stack([-6.0 + 1.3 * DT * t, np.full(steps, 3.05)], -1)
    positions = np.stack([walker_a, walker_b]).astype(np.float32)
    crowd = Crowd(positions=jnp.asarray(positions), present=jnp.ones((2, steps), bool))
    starts = np.array([[-1.0, 0.0], [1.0, -3.0]], np.float32)
    goals = np.array([[0.0, 3.0], [1.0, 1.0]], np.float32)
    return Scenario(starts=jnp.asarray(starts), goals=jnp.asarray(goals), robot_mask=jnp.ones(2, bool),
                    map=EMPTY, crowd=crowd)


def test_rollout_with_the_layer_compiled_equals_host_and_is_deterministic():
    world = WorldConfig(max_iterations=6)
    scen = _walker_scenario()
    compiled = jax.jit(make_rollout(straight_line_plan, world, "constant_velocity", SAFETY))
    a = compiled(KEY, scen)
    b = compiled(KEY, scen)
    host, _ = rollout_host(scen, straight_line_plan, KEY, world, "constant_velocity", safety=SAFETY)
    np.testing.assert_array_equal(np.asarray(a.positions), np.asarray(b.positions))
    np.testing.assert_allclose(np.asarray(a.positions), np.asarray(host.positions), atol=1e-5)
    np.testing.assert_array_equal(np.asarray(a.adjusted), np.asarray(host.adjusted))
    plain = jax.jit(make_rollout(straight_line_plan, world, "constant_velocity"))(KEY, scen)
    human = lambda r: float(jnp.min(jax.vmap(lambda p: robot_human_min_distance(
        p, r.human_positions, r.human_present, WORLD.substeps))(r.positions)))
    assert human(plain) < WORLD.robot_human_distance  # the plan alone walks into the walkers
    assert human(a) >= WORLD.robot_human_distance  # over the full timeline, parked robots included
    assert np.asarray(a.arrived).all()
    assert not np.asarray(plain.adjusted).any() and np.asarray(a.adjusted).any()


# ----------------------------------------------------------------------------------------------
# A reactive social-force crowd inside the rollout
# ----------------------------------------------------------------------------------------------


def test_reactive_crowd_reacts_to_the_robots_in_both_drivers():
    from mrrd_jax.world.scenarios import ScenarioError, make_scenarios

    world = WorldConfig(max_iterations=3)
    reactive = make_scenarios(1, 2, 3, "simple", "social_force", n_humans=(8, 10), capacity=16, reactive=True)
    fixed = make_scenarios(1, 2, 3, "simple", "social_force", n_humans=(8, 10), capacity=16)
    np.testing.assert_array_equal(np.asarray(reactive.crowd.positions), np.asarray(fixed.crowd.positions))
    one = jax.tree.map(lambda a: a[0], reactive)
    rollout_fn = make_rollout(straight_line_plan, world, "constant_velocity", SAFETY)
    compiled = jax.jit(rollout_fn)(KEY, one)
    host, _ = rollout_host(one, straight_line_plan, KEY, world, "constant_velocity", safety=SAFETY)
    np.testing.assert_allclose(np.asarray(compiled.positions), np.asarray(host.positions), atol=1e-5)
    np.testing.assert_allclose(np.asarray(compiled.human_positions), np.asarray(host.human_positions), atol=1e-5)
    walked = np.asarray(compiled.human_positions)  # (M, I*K + 1, 2)
    robot_free = np.asarray(one.crowd.positions)[:, : walked.shape[1]]
    np.testing.assert_array_equal(walked[:, 0], robot_free[:, 0])  # the same humans start in the same places
    assert np.abs(walked - robot_free).max() > 0.1  # and then they react to the robots
    batched = jax.jit(jax.vmap(rollout_fn))(jax.random.split(KEY, 2), reactive)
    np.testing.assert_allclose(np.asarray(batched.positions[1]),
                               np.asarray(jax.jit(rollout_fn)(jax.random.split(KEY, 2)[1],
                                                              jax.tree.map(lambda a: a[1], reactive)).positions),
                               atol=1e-5)
    with pytest.raises(ScenarioError, match="reactive=True needs crowd_kind 'social_force'"):
        make_scenarios(1, 1, 2, "empty", "ucy", reactive=True)


def test_perfect_prediction_of_a_reactive_crowd_simulates_it_forward():
    """With the robots far away the forecast is the crowd's own robot-free timeline."""
    from mrrd_jax.world.scenarios import make_scenarios
    from mrrd_jax.world.social_force import forecast_social_force

    sc = jax.tree.map(lambda a: a[0], make_scenarios(2, 1, 2, "spheres", "social_force", n_humans=(5, 6), capacity=8,
                                                     reactive=True))
    humans, present = forecast_social_force(sc.reactive.state, sc.reactive.params, sc.map,
                                            jnp.asarray([[500.0, 500.0]]), jnp.ones(1, bool), 32)
    np.testing.assert_allclose(np.asarray(humans), np.asarray(sc.crowd.positions[:, :32]), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(present), np.asarray(sc.crowd.present[:, :32]))


GOLDEN_SCRIPT = textwrap.dedent(
    """
    import importlib.util, sys
    from pathlib import Path
    import jax, numpy as np
    from mrrd_jax.config import PlanConfig, SafetyConfig
    from mrrd_jax.rolling import make_rollout, resolved_safety, rollout_host

    here = Path(sys.argv[1])
    spec = importlib.util.spec_from_file_location("make_execution_golden", here / "make_execution_golden.py")
    golden_module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(golden_module)
    golden = np.load(here / "execution_golden.npz")
    sc = golden_module.scenarios()
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    world = golden_module.WORLD
    compiled = jax.jit(make_rollout(golden_module.wobbly_plan, world, "constant_velocity", None))
    assert resolved_safety(PlanConfig(safety=SafetyConfig(enabled=False))) is None  # what --safety off passes
    for i in range(2):
        one = jax.tree.map(lambda a: a[i], sc)
        host, _ = rollout_host(one, golden_module.wobbly_plan, keys[i], world, "constant_velocity", safety=None)
        for name, res in (("compiled", compiled(keys[i], one)), ("host", host)):
            np.testing.assert_array_equal(np.asarray(res.positions), golden[f"{name}_positions_{i}"])
            np.testing.assert_array_equal(np.asarray(res.arrival_step), golden[f"{name}_arrival_step_{i}"])
    print("OK")
    """
)


def test_without_the_layer_execution_equals_the_golden_trials():
    """With the layer off, this checkout executes the trials of tests/data/execution_golden.npz (written
    by the last commit before the layer, tests/data/make_execution_golden.py) bit for bit, in both
    drivers. In a subprocess compiled at XLA's default optimisation level, the one the golden trials
    were written at (the suite's own level 0 moves them by ~1e-5 m, tests/conftest.py)."""
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).parent / "data"
    golden = np.load(here / "execution_golden.npz")
    # the golden trials do exercise the execution rules: some robot arrives and holds
    assert (golden["compiled_arrival_step_0"] >= 0).any() or (golden["compiled_arrival_step_1"] >= 0).any()
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", GOLDEN_SCRIPT, str(here)], cwd=root,
                          env=subprocess_env(users_level=True), capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0 and proc.stdout.strip().endswith("OK"), proc.stdout[-2000:] + proc.stderr[-4000:]
