"""Tests of the CoBL-style fixed-time baseline (mrrd_jax.baselines.cobl) and the goal-pinned
diffusion variant it needs (DiffusionConfig.pin_goal, sample_windows(goal_at_end=True)).

Mechanics (pins, shapes, determinism, retracing, errors) use a tiny untrained fixed-time model
(horizon 16); the 2-robot swap uses the bundled model in mrrd_jax/assets/cobl_model with the
default CoblConfig (what `--planner cobl` runs).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import tiny_model_config
from mrrd_jax.baselines import cobl
from mrrd_jax.baselines.cobl import CoblConfig, CoblModelError
from mrrd_jax.config import ConfigError, DiffusionConfig, TrainedModelConfig, TrainConfig, WorldConfig
from mrrd_jax.data.synthetic import synthetic_tracks
from mrrd_jax.data.windows import build_bank, sample_windows
from mrrd_jax.diffusion import apply_end_pin, diffusion_loss, make_schedule, reverse_step
from mrrd_jax.world.crowds import Crowd, empty_crowd
from mrrd_jax.world.maps import get_map
from mrrd_jax.world.scenarios import Scenario

ROOT = Path(__file__).resolve().parents[1]
TINY_H = 16  # waypoints of the tiny fixed-time model
WORLD = WorldConfig()
STEPS = WORLD.max_iterations * WORLD.execute + 1  # executed positions per trial (177)


def tiny_fixed_time_config() -> TrainedModelConfig:
    return TrainedModelConfig(
        model=tiny_model_config(u_min=TINY_H - 1, u_max=TINY_H),
        diffusion=DiffusionConfig(steps=10, pinned=1, p_velocity=0.0, pin_goal=True),
        train=TrainConfig(steps=4, batch_size=8, warmup_steps=1, balance_urgency=False),
    )


@pytest.fixture(scope="module")
def tiny_planner():
    from mrrd_jax.planner import planner_from_params
    from mrrd_jax.train import init_state

    cfg = tiny_fixed_time_config()
    return planner_from_params(cfg, init_state(cfg).params)


TINY_COBL = CoblConfig(horizon=TINY_H, samples=4, steps=3, final_guidance_steps=1)


def _scenario(starts, goals, mask=None, humans=None, present=None, map_name="empty") -> Scenario:
    starts = np.asarray(starts, np.float32)
    mask = np.ones(len(starts), bool) if mask is None else np.asarray(mask, bool)
    if humans is None:
        crowd = empty_crowd(3, STEPS)
    else:
        crowd = Crowd(positions=jnp.asarray(humans, jnp.float32), present=jnp.asarray(present, bool))
    return Scenario(starts=jnp.asarray(starts), goals=jnp.asarray(goals, jnp.float32), robot_mask=jnp.asarray(mask),
                    map=get_map(map_name), crowd=crowd)


def swap_scenario() -> Scenario:
    """2 robots swap places 6 m apart on the empty map; all human slots absent."""
    return _scenario([[-3.0, 0.0], [3.0, 0.0]], [[3.0, 0.0], [-3.0, 0.0]])


# ---------------------------------------------------------------------------------------
# diffusion: the pinned last waypoint
# ---------------------------------------------------------------------------------------


def _loss_inputs(b=8, h=12):
    k0, k1 = jax.random.split(jax.random.PRNGKey(0))
    x0 = jax.random.normal(k0, (b, h, 2)).at[:, 0].set(0.0)
    return x0, jax.random.normal(k1, (b, 2)), jnp.full((b,), h - 1, jnp.int32), jnp.ones((b,), jnp.int32)


def test_loss_with_pinned_end_ignores_the_last_waypoint_and_shows_it_clean():
    sched = make_schedule(DiffusionConfig(steps=10))
    x0, goal, urgency, n_pins = _loss_inputs()
    key = jax.random.PRNGKey(4)
    seen = {}
    base = lambda x, t, g, u, n: 0.3 * x
    last = (jnp.arange(x0.shape[1]) == x0.shape[1] - 1)[None, :, None]

    def garbage_at_end(x, t, g, u, n):
        seen["x"] = np.asarray(x)
        return jnp.where(last, 1e3, base(x, t, g, u, n))

    pinned = diffusion_loss(base, key, x0, goal, urgency, n_pins, sched, 1, pin_end=True)
    assert float(diffusion_loss(garbage_at_end, key, x0, goal, urgency, n_pins, sched, 1, pin_end=True)) == float(pinned)
    np.testing.assert_array_equal(seen["x"][:, -1], np.asarray(x0[:, -1]))  # the model sees the clean goal
    np.testing.assert_array_equal(seen["x"][:, 0], np.asarray(x0[:, 0]))
    # without pin_end the last waypoint is noisy and counts (the rolling-horizon default is unchanged)
    free = float(diffusion_loss(garbage_at_end, key, x0, goal, urgency, n_pins, sched, 1))
    assert free > 1e4
    assert not np.array_equal(seen["x"][:, -1], np.asarray(x0[:, -1]))
    assert float(diffusion_loss(base, key, x0, goal, urgency, n_pins, sched, 1, pin_end=False)) == float(
        diffusion_loss(base, key, x0, goal, urgency, n_pins, sched, 1))


def test_reverse_step_keeps_the_end_pinned_after_every_step():
    sched = make_schedule(DiffusionConfig(steps=10))
    k0, k1, k2 = jax.random.split(jax.random.PRNGKey(1), 3)
    x = jax.random.normal(k0, (3, 12, 2))
    pins = jnp.zeros((3, 1, 2))
    end = jnp.array([[1.0, 2.0], [-0.5, 0.25], [0.0, 3.0]])
    x = apply_end_pin(x, end)
    for k in range(sched.num_steps - 1, -1, -1):
        eps = jax.random.normal(jax.random.fold_in(k1, k), x.shape)
        noise = jax.random.normal(jax.random.fold_in(k2, k), x.shape)
        x = reverse_step(x, eps, sched, jnp.asarray(k), noise, pins, None, mean_shift=0.7, end_pin=end)
        np.testing.assert_array_equal(np.asarray(x[:, -1]), np.asarray(end))
        np.testing.assert_array_equal(np.asarray(x[:, 0]), 0.0)
    # end_pin=None is the old behaviour: the last waypoint is free
    free = reverse_step(x, eps, sched, jnp.asarray(3), noise, pins, None)
    assert not np.allclose(np.asarray(free[:, -1]), np.asarray(end))


def test_goal_at_end_windows_end_at_their_goal():
    bank = build_bank(synthetic_tracks(12, 40, 0.1, 0), horizon=TINY_H)
    w = jax.jit(sample_windows, static_argnames=("batch", "horizon", "u_max", "balance_urgency", "goal_at_end"))(
        jax.random.PRNGKey(0), bank, batch=32, horizon=TINY_H, u_max=TINY_H, goal_at_end=True)
    assert w.paths.shape == (32, TINY_H, 2)
    np.testing.assert_array_equal(np.asarray(w.goals), np.asarray(w.paths[:, -1]))
    np.testing.assert_array_equal(np.asarray(w.urgency), TINY_H - 1)
    np.testing.assert_array_equal(np.asarray(w.paths[:, 0]), 0.0)


def test_old_config_json_without_pin_goal_still_loads():
    bundled = json.loads((ROOT / "mrrd_jax" / "assets" / "model" / "config.json").read_text())
    assert "pin_goal" not in bundled["diffusion"]
    cfg = TrainedModelConfig.from_dict(bundled)
    assert cfg.diffusion.pin_goal is False
    fixed = tiny_fixed_time_config()
    assert TrainedModelConfig.from_json(fixed.to_json()) == fixed


def test_fixed_time_training_step_runs_with_finite_loss():
    from mrrd_jax.train import init_state, make_train_step

    cfg = tiny_fixed_time_config()
    bank = build_bank(synthetic_tracks(12, 40, 0.1, 0), horizon=TINY_H)
    step = make_train_step(cfg)
    state = init_state(cfg)
    for _ in range(2):
        state, loss = step(state, bank)
        assert np.isfinite(float(loss)) and 0.0 < float(loss) < 5.0


# ---------------------------------------------------------------------------------------
# costs and smoother
# ---------------------------------------------------------------------------------------


def test_cbf_cost_matches_hand_computation():
    # one static agent at the origin, r = 0.5 m, alpha = 1/s, dt = 0.1 s
    path = jnp.array([[1.0, 0.0], [0.5, 0.0], [0.5, 0.0]])
    agent = jnp.zeros((1, 3, 2))
    mask = jnp.ones((1, 3), bool)
    # h = (0.75, 0, 0); step 0: dh = -7.5, v = relu(7.5 - 0.75) = 6.75; step 1: v = 0; rank weight 3
    got = float(cobl.cbf_cost(path, agent, mask, 0.5, 1.0, 0.1, top_m=3))
    np.testing.assert_allclose(got, 3 * 6.75, rtol=1e-6)
    # an absent agent (at either end of a step) costs nothing
    assert float(cobl.cbf_cost(path, agent, mask.at[0, 1].set(False), 0.5, 1.0, 0.1)) == 0.0
    # two agents: the larger violation is weighted 3, the smaller 2
    far = jnp.array([[[2.0, 0.0], [2.0, 0.0], [2.0, 0.0]]])  # h = (0.75, 2, 2) -> step 0 dh = 12.5: no violation
    close = jnp.array([[[0.0, 0.0], [0.25, 0.0], [0.25, 0.0]]])  # h = (0.75, -0.1875, ...)
    both = jnp.concatenate([agent, close, far])
    v_close = max(0.0, -((-0.1875 - 0.75) / 0.1 + 0.75))  # 8.625
    v_close1 = max(0.0, -(0.0 + 1.0 * -0.1875))  # step 1: dh = 0, h = -0.1875 -> 0.1875
    expected = 3 * v_close + 2 * 6.75 + 3 * v_close1
    np.testing.assert_allclose(float(cobl.cbf_cost(path, both, jnp.ones((3, 3), bool), 0.5, 1.0, 0.1)), expected, rtol=1e-6)
    grad = jax.grad(lambda p: cobl.cbf_cost(p, agent, mask, 0.5, 1.0, 0.1))(path)
    assert np.all(np.isfinite(np.asarray(grad)))


# ---------------------------------------------------------------------------------------
# config and model checks
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("field, value, match", [
    ("samples", 0, "samples"), ("steps", 0, "steps"), ("guide_fraction", 1.5, "guide_fraction"),
    ("alpha", -1.0, "alpha"), ("weight_robot", float("nan"), "weight_robot"), ("horizon", 2, "horizon"),
])
def test_bad_cobl_config_raises_naming_the_field(field, value, match):
    with pytest.raises(ConfigError, match=match):
        CoblConfig(**{field: value})


def test_rolling_horizon_model_is_refused_with_a_clear_error():
    with pytest.raises(CoblModelError, match="pin_goal is False.*model.horizon is 32"):
        cobl.load_cobl_planner(ROOT / "mrrd_jax" / "assets" / "model")


def test_fixed_time_model_of_another_horizon_is_refused(tiny_planner):
    with pytest.raises(CoblModelError, match="model.horizon is 16, the fixed-time planner needs 80"):
        cobl.run_trial(swap_scenario(), jax.random.PRNGKey(0), WORLD, planner=tiny_planner)
    with pytest.raises(ConfigError, match="CoblConfig"):
        cobl.run_trial(swap_scenario(), jax.random.PRNGKey(0), WORLD, planner=tiny_planner, config={"samples": 4})


# ---------------------------------------------------------------------------------------
# planning mechanics with the tiny model
# ---------------------------------------------------------------------------------------


def _three_slot_scenario():
    humans = np.zeros((2, STEPS, 2), np.float32)
    humans[0, :, 0] = np.linspace(-4.0, 4.0, STEPS)
    humans[0, :, 1] = 1.5
    present = np.zeros((2, STEPS), bool)
    present[0] = True
    return _scenario([[-3.0, -1.0], [3.0, 1.0], [0.0, 0.0]], [[3.0, -1.0], [-3.0, 1.0], [0.0, 0.0]],
                     mask=[True, True, False], humans=humans, present=present, map_name="simple")


def test_every_path_has_the_horizon_with_both_ends_pinned_and_padding_holds(tiny_planner):
    scn = _three_slot_scenario()
    out = cobl.plan_paths(scn, jax.random.PRNGKey(0), WORLD, "perfect", planner=tiny_planner, config=TINY_COBL)
    paths = out["paths"]
    assert paths.shape == (3, TINY_H, 2)
    assert np.all(np.isfinite(paths))
    np.testing.assert_allclose(paths[:2, 0], np.asarray(scn.starts[:2]), atol=1e-6)
    np.testing.assert_allclose(paths[:2, -1], np.asarray(scn.goals[:2]), atol=1e-6)
    for plan in out["plans"][:2]:  # every candidate, not only the chosen one
        np.testing.assert_allclose(np.asarray(plan.paths[:, 0]), np.broadcast_to(plan.path[0], (4, 2)), atol=1e-6)
        np.testing.assert_allclose(np.asarray(plan.paths[:, -1]), np.broadcast_to(plan.path[-1], (4, 2)), atol=1e-6)
        assert np.all(np.isfinite(np.asarray(plan.cost)))
    np.testing.assert_array_equal(paths[2], 0.0)  # padding slot stays at its start
    assert out["status"][2] == cobl.STATUS_INACTIVE and out["plans"][2] is None
    assert set(out["status"][:2]) <= {cobl.STATUS_OK, cobl.STATUS_NO_FEASIBLE}


def test_choice_is_the_lowest_cost_feasible_candidate(tiny_planner):
    out = cobl.plan_paths(_three_slot_scenario(), jax.random.PRNGKey(3), WORLD, planner=tiny_planner, config=TINY_COBL)
    for plan in out["plans"][:2]:
        feasible, cost = np.asarray(plan.feasible), np.asarray(plan.cost)
        pool = np.where(feasible)[0] if feasible.any() else np.arange(cost.size)
        assert int(plan.choice) == pool[np.argmin(cost[pool])]
        np.testing.assert_array_equal(np.asarray(plan.path), np.asarray(plan.paths[int(plan.choice)]))
        assert bool(plan.any_feasible) == bool(feasible.any())


def test_plans_are_deterministic_under_a_key(tiny_planner):
    scn = _three_slot_scenario()
    a = cobl.plan_paths(scn, jax.random.PRNGKey(5), WORLD, planner=tiny_planner, config=TINY_COBL)["paths"]
    b = cobl.plan_paths(scn, jax.random.PRNGKey(5), WORLD, planner=tiny_planner, config=TINY_COBL)["paths"]
    c = cobl.plan_paths(scn, jax.random.PRNGKey(6), WORLD, planner=tiny_planner, config=TINY_COBL)["paths"]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[:2], c[:2])


def test_one_trace_serves_every_robot_and_trial(tiny_planner, monkeypatch):
    """The per-robot function is traced once per shape: no re-jit per robot or per trial."""
    traces = []
    real = cobl.robot_cost

    def counting(*args, **kwargs):
        traces.append(1)  # Python side effect: runs only while tracing
        return real(*args, **kwargs)

    monkeypatch.setattr(cobl, "robot_cost", counting)
    cfg = dataclasses.replace(TINY_COBL, samples=3)  # a config no other test compiled
    scn = _three_slot_scenario()
    cobl.plan_paths(scn, jax.random.PRNGKey(0), WORLD, planner=tiny_planner, config=cfg)
    after_first_trial = len(traces)
    assert after_first_trial > 0
    cobl.plan_paths(scn, jax.random.PRNGKey(1), WORLD, planner=tiny_planner, config=cfg)
    other = _scenario([[-2.0, 2.0], [2.0, -2.0], [1.0, 1.0]], [[2.0, 2.0], [-2.0, -2.0], [-1.0, -1.0]],
                      humans=np.zeros((2, STEPS, 2)), present=np.zeros((2, STEPS), bool), map_name="simple")
    cobl.plan_paths(other, jax.random.PRNGKey(2), WORLD, planner=tiny_planner, config=cfg)  # 3 robots, other trial
    assert len(traces) == after_first_trial


def test_run_trial_returns_a_rollout_and_one_planning_time(tiny_planner):
    scn = _three_slot_scenario()
    rollout, times = cobl.run_trial(scn, jax.random.PRNGKey(0), WORLD, "constant_velocity",
                                    planner=tiny_planner, config=TINY_COBL)
    pos = np.asarray(rollout.positions)
    assert pos.shape == (3, STEPS, 2)
    assert times.shape == (WORLD.max_iterations,)
    assert np.isfinite(times[0]) and times[0] > 0 and np.all(np.isnan(times[1:]))
    np.testing.assert_allclose(pos[:2, TINY_H - 1:], np.broadcast_to(np.asarray(scn.goals[:2])[:, None], (2, STEPS - TINY_H + 1, 2)), atol=1e-6)
    assert np.asarray(rollout.arrived).tolist() == [True, True, False]
    assert np.asarray(rollout.planned_flag).tolist() == [True] + [False] * (WORLD.max_iterations - 1)
    assert np.asarray(rollout.status)[0, 2] == cobl.STATUS_INACTIVE


# ---------------------------------------------------------------------------------------
# the bundled fixed-time model: 2-robot swap
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bundled():
    return cobl.default_cobl_planner()


def test_bundled_model_is_a_small_fixed_time_model(bundled):
    cfg = bundled.config
    assert cfg.model.horizon == 80 and cfg.diffusion.pin_goal and cfg.model.num_urgencies == 1
    size = sum(p.stat().st_size for p in cobl.BUNDLED_COBL_MODEL.rglob("*") if p.is_file())
    assert size < 2.5e6
    checks = bundled.card["sample_statistics"]["checks"]
    assert checks["no_nan"] and checks["end_pins_exact"]


@pytest.fixture(scope="module")
def swap_run(bundled):
    scn = swap_scenario()
    out = cobl.plan_paths(scn, jax.random.PRNGKey(0), WORLD, "perfect", planner=bundled)
    rollout, times = cobl.run_trial(scn, jax.random.PRNGKey(0), WORLD, "perfect", planner=bundled)
    return scn, out, rollout, times


def test_swap_paths_have_80_waypoints_with_both_ends_pinned(swap_run):
    scn, out, rollout, times = swap_run
    assert out["paths"].shape == (2, 80, 2)
    assert np.all(np.isfinite(out["paths"]))
    np.testing.assert_allclose(out["paths"][:, 0], np.asarray(scn.starts), atol=1e-6)
    np.testing.assert_allclose(out["paths"][:, 79], np.asarray(scn.goals), atol=1e-6)
    # what is executed is that path, then a hold at the goal
    np.testing.assert_array_equal(np.asarray(rollout.positions)[:, :80], out["paths"])
    np.testing.assert_allclose(np.asarray(rollout.positions)[:, 79:], np.broadcast_to(
        np.asarray(scn.goals)[:, None], (2, STEPS - 79, 2)), atol=1e-6)
    assert np.isfinite(times[0]) and np.all(np.isnan(times[1:]))


def test_swap_is_collision_free_and_reaches_both_goals(swap_run):
    """Robot 1 sees robot 0's chosen path (guidance + selection) and the goals are pinned.

    Both ends are pinned, so reaching the goal is guaranteed by construction (waypoint 79 is the
    goal, then the robot holds). Collision-freedom is NOT guaranteed by the method in general:
    robot 0 ignores robot 1, and robot 1 only picks a collision-free candidate if one of its B
    samples is. On this swap the default config finds one (checked below: status ok); on a
    crowded scene the lower-priority robots may end with status no_feasible.
    """
    from mrrd_jax.metrics import trial_metrics

    scn, out, rollout, _ = swap_run
    assert out["status"].tolist() == [cobl.STATUS_OK, cobl.STATUS_OK]
    m = trial_metrics(rollout.positions, scn.goals, scn.robot_mask, rollout.human_positions, rollout.human_present,
                      scn.map, arrival_step=rollout.arrival_step)
    assert not m["rr"] and not m["rh"] and not m["ro"]
    assert m["arrival"] and m["gr"] < 1e-5
    assert np.asarray(rollout.arrived).all()
