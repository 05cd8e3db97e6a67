"""Warm start from the previous plan (issue 14): the prior smoother, the continuation, the sampler, the rollout.

The prior is the unexecuted rest of the previous plan (``segment.continuation``), pulled on by
the smoother with weights that decay over the first free waypoints (soft inpainting). The
sampler-level tests use the bundled model at a small B; the rollout test runs two horizons
of the host driver, warm and cold, on one shape.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.config import CBSConfig, ConfigError, PlanConfig, SafetyConfig, SamplerConfig, WorldConfig
from mrrd_jax.denoiser import pinned_smoother, prior_smoother, warm_start_weights
from mrrd_jax.metrics import acceleration_norms
from mrrd_jax.planner import BUNDLED_MODEL, load_planner
from mrrd_jax.rolling import blend_join, blended_robots, initial_carry, rollout_host
from mrrd_jax.sampler import compiled_generate, make_query, make_scene, retime_start
from mrrd_jax.segment import (STATUS_HOLDING, STATUS_OK, SegmentState, continuation, pad_state, plan_segment)
from mrrd_jax.validation import InputError
from mrrd_jax.world.crowds import empty_crowd
from mrrd_jax.world.maps import get_map
from mrrd_jax.world.scenarios import Scenario

WORLD = WorldConfig()
H, K, PINS = WORLD.horizon, WORLD.execute, 2
WEIGHT, DECAY, LAM = 10.0, 8.0, 10.0


def _acc(paths: np.ndarray) -> np.ndarray:
    """(..., H, 2) m -> (..., H-2) m/s^2, |second difference| / dt^2 centred at waypoints 1 .. H-2."""
    return acceleration_norms(paths, WORLD.dt)


# ----------------------------------------------------------------------------------------------
# The smoother
# ----------------------------------------------------------------------------------------------


def test_warm_start_weights_vanish_on_the_pins_and_past_the_remainder():
    c = warm_start_weights(H, PINS, WEIGHT, DECAY, H - K)
    assert c.shape == (H,)
    assert (c[:PINS] == 0).all() and (c[H - K:] == 0).all()
    assert c[PINS] == pytest.approx(WEIGHT)
    assert (np.diff(c[PINS:H - K]) < 0).all()  # decays along the remainder


def test_prior_smoother_without_a_prior_is_the_pinned_smoother():
    x = jax.random.normal(jax.random.PRNGKey(0), (5, H, 2))
    prior = jax.random.normal(jax.random.PRNGKey(1), (5, H, 2))
    smooth = prior_smoother(H, PINS, LAM, 0.0, 3.0, warm_start_weights(H, PINS, WEIGHT, DECAY, H - K))
    out = smooth(x, prior, jnp.zeros(5, bool))
    np.testing.assert_array_equal(np.asarray(out), np.asarray(pinned_smoother(H, PINS, LAM)(x)))


def test_a_straight_sample_on_its_own_straight_prior_is_unchanged():
    t = jnp.arange(H, dtype=jnp.float32)
    line = jnp.stack([0.1 * t, 0.03 * t], axis=-1)[None]  # (1, H, 2)
    smooth = prior_smoother(H, PINS, LAM, 0.0, 3.0, warm_start_weights(H, PINS, WEIGHT, DECAY, H - K))
    np.testing.assert_allclose(np.asarray(smooth(line, line, jnp.ones(1, bool))), np.asarray(line), atol=1e-5)


def test_the_prior_pulls_the_first_free_waypoints_and_keeps_the_pins():
    t = jnp.arange(H, dtype=jnp.float32)
    prior = jnp.stack([0.1 * t, jnp.zeros(H)], axis=-1)[None]  # straight on at 1 m/s (dt 0.1)
    turning = prior.at[0, PINS:, 1].add(0.05 * (t[PINS:] - 1))  # the new sample veers off from waypoint 2
    smooth = prior_smoother(H, PINS, LAM, 0.0, 3.0, warm_start_weights(H, PINS, WEIGHT, DECAY, H - K))
    warm = np.asarray(smooth(turning, prior, jnp.ones(1, bool)))[0]
    cold = np.asarray(pinned_smoother(H, PINS, LAM)(turning))[0]
    np.testing.assert_array_equal(warm[:PINS], np.asarray(turning)[0, :PINS])
    off_warm, off_cold = np.abs(warm[PINS:8, 1]), np.abs(cold[PINS:8, 1])
    assert (off_warm < off_cold).all(), (off_warm, off_cold)
    assert _acc(warm[None])[0, :3].max() < _acc(cold[None])[0, :3].max()


@pytest.mark.parametrize("ratio", [0.0, 0.5])
def test_retiming_keeps_the_route_and_ramps_the_speed_from_the_robots(ratio):
    t = np.arange(H, dtype=np.float32)
    v0 = 1.3 * ratio  # m/s, the robot's speed (pinned waypoint 1)
    walk = np.stack([np.where(t <= 1, v0 * WORLD.dt * t, v0 * WORLD.dt + 0.13 * (t - 1)), np.zeros(H)], axis=-1)
    x = jnp.asarray(np.stack([walk, walk]))
    out = np.asarray(retime_start(x, jnp.full(2, ratio), jnp.array([True, False]), 8.0))
    np.testing.assert_array_equal(out[1], walk)  # a row not retimed is left alone
    np.testing.assert_allclose(out[0, :PINS], walk[:PINS], atol=1e-6)  # the pins stay
    assert np.abs(out[0, :, 1]).max() == 0 and (np.diff(out[0, :, 0]) >= -1e-6).all()  # the same route, forward
    speed = np.diff(out[0, :, 0]) / WORLD.dt
    assert speed[1] == pytest.approx(v0, abs=0.1)  # continuous at the join
    assert speed[-1] == pytest.approx(1.3, abs=1e-4)  # then the sample's own
    assert np.abs(np.diff(speed)).max() / WORLD.dt < 2.5  # m/s^2, against 13 * (1 - ratio) for the raw row
    same = np.asarray(retime_start(x, jnp.ones(2), jnp.ones(2, bool), 8.0))
    np.testing.assert_allclose(same, np.asarray(x), atol=1e-6)  # ratio 1: nothing to ramp


# ----------------------------------------------------------------------------------------------
# The continuation and the state
# ----------------------------------------------------------------------------------------------


def test_continuation_moves_the_rest_of_the_plan_to_where_the_robot_is():
    paths = np.asarray(jax.random.normal(jax.random.PRNGKey(2), (3, H, 2)))
    positions = paths[:, K] + np.array([[0.0, 0.0], [0.0, 0.0], [0.2, -0.1]], np.float32)  # robot 2 was moved
    status = jnp.array([STATUS_OK, STATUS_HOLDING, STATUS_OK], jnp.int32)
    prior, mask = continuation(jnp.asarray(paths), status, jnp.asarray(positions), K)
    prior = np.asarray(prior)
    np.testing.assert_allclose(prior[:, : H - K], paths[:, K:] - paths[:, K:K + 1] + positions[:, None], atol=1e-6)
    np.testing.assert_allclose(prior[:, H - K:], np.repeat(prior[:, H - K - 1:H - K], K, axis=1), atol=1e-6)
    np.testing.assert_allclose(prior[:, 0], positions, atol=1e-6)
    assert np.asarray(mask).tolist() == [True, False, True]  # a held plan is no prior


def test_state_create_checks_the_prior():
    pos, goals = [[0.0, 0.0], [2.0, 0.0]], [[5.0, 0.0], [5.0, 2.0]]
    good = np.zeros((2, H, 2), np.float32)
    state = SegmentState.create(pos, goals, prior_path=good)
    assert state.prior_mask.tolist() == [True, True]
    with pytest.raises(InputError, match="prior_path"):
        SegmentState.create(pos, goals, prior_path=np.zeros((2, H - 1, 2)))
    with pytest.raises(InputError, match="prior_path"):
        SegmentState.create(pos, goals, prior_path=np.full((2, H, 2), np.nan))
    with pytest.raises(InputError, match="prior_mask"):
        SegmentState.create(pos, goals, prior_mask=[True, False])
    padded = pad_state(SegmentState.create(pos, goals, prior_path=good, prior_mask=[True, False]))
    assert padded.prior_path.shape == (4, H, 2) and padded.prior_mask.tolist() == [True, False, False, False]


# ----------------------------------------------------------------------------------------------
# The join blend of the execution (WorldConfig.join_blend)
# ----------------------------------------------------------------------------------------------


def _line(direction, speed=1.0, start=(0.0, 0.0)):
    """(H, 2) m: a straight plan from ``start`` at ``speed`` m/s along ``direction`` (radians)."""
    step = speed * WORLD.dt * np.array([np.cos(direction), np.sin(direction)])
    return (np.asarray(start) + np.arange(H)[:, None] * step).astype(np.float32)


def test_join_blend_leaves_a_plan_that_continues_the_velocity_unchanged():
    paths = jnp.asarray(np.stack([_line(0.3), _line(-1.0, 1.3, (2.0, 1.0))]))
    velocity = jnp.asarray([[np.cos(0.3), np.sin(0.3)], [1.3 * np.cos(-1.0), 1.3 * np.sin(-1.0)]], jnp.float32)
    out = blend_join(paths, velocity, jnp.ones(2, bool), 4, WORLD.dt)
    np.testing.assert_allclose(np.asarray(out), np.asarray(paths), atol=1e-5)


def test_join_blend_turns_into_the_plan_without_the_velocity_jump():
    # the robot walks along y at 1 m/s, the new plan goes along x: executed as is, the first step
    # jumps by 1.41 m/s (14 m/s^2); blended, the curve starts at the robot's velocity, meets the
    # plan at waypoint `steps` and follows it exactly after; an unmasked robot keeps its plan
    plan = _line(0.0)
    paths = jnp.asarray(np.stack([plan, plan]))
    velocity = jnp.asarray([[0.0, 1.0], [0.0, 1.0]], jnp.float32)
    for steps in (4, 8):
        out = np.asarray(blend_join(paths, velocity, jnp.asarray([True, False]), steps, WORLD.dt))
        np.testing.assert_array_equal(out[1], plan)
        np.testing.assert_array_equal(out[0, 0], plan[0])
        np.testing.assert_allclose(out[0, steps:], plan[steps:], atol=1e-6)
        before = np.asarray(velocity[0]) * WORLD.dt  # the last executed step
        executed = np.concatenate([out[0, :1] - before, out[0, : steps + 2]])
        raw = np.concatenate([plan[:1] - before, plan[: steps + 2]])
        assert _acc(executed).max() < 0.7 * _acc(raw).max(), (_acc(executed).max(), _acc(raw).max())
        # the first blended step is close to the robot's own velocity (the curve's tangent at 0)
        first = (out[0, 1] - out[0, 0]) / WORLD.dt
        assert np.linalg.norm(first - np.asarray(velocity[0])) < 0.5 * np.sqrt(2.0)


def test_join_blend_is_checked_and_off_by_default():
    assert WorldConfig().join_blend == 0
    for bad in (-1, 1, K + 1, True, 2.0):  # 1 would rewrite no waypoint
        with pytest.raises(ConfigError, match="join_blend"):
            WorldConfig(join_blend=bad)
    assert WorldConfig(join_blend=2).join_blend == 2 and WorldConfig(join_blend=K).join_blend == K
    with pytest.raises(ConfigError, match="join_blend"):  # the curve must end on a planned waypoint: H - 2
        WorldConfig(horizon=17, execute=16, join_blend=16)
    assert WorldConfig(horizon=17, execute=16, join_blend=15).join_blend == 15
    # the blended steps are not the checked plan: only with the safety layer
    with pytest.raises(ConfigError, match="safety layer"):
        PlanConfig(world=WorldConfig(join_blend=8), safety=SafetyConfig(enabled=False))
    assert PlanConfig(world=WorldConfig(join_blend=8)).world.join_blend == 8
    paths = jnp.zeros((1, H, 2))
    for bad in (0, 1, H - 1):
        with pytest.raises(ValueError, match="steps"):
            blend_join(paths, jnp.zeros((1, 2)), jnp.ones(1, bool), bad, WORLD.dt)
    # an old plan configuration (no field) reads as the run it was: off
    assert PlanConfig.from_dict({"world": {"execute": K}}).world.join_blend == 0


# ----------------------------------------------------------------------------------------------
# The sampler with the bundled model
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bundled():
    if not (BUNDLED_MODEL / "config.json").exists():
        pytest.skip(f"the bundled model is not exported ({BUNDLED_MODEL} has no config.json)")
    return load_planner()


# cold: neither warm start nor retime; the smoothing of the sharp motion (10), so each mechanism is measured
# alone (the default smoothing, 50, already halves the from-rest jump that the retime is checked against)
SAMPLER = SamplerConfig(samples=6, steps=4, warm_start_weight=0.0, start_acceleration=0.0, smoothing=10.0)
WARM = dataclasses.replace(SAMPLER, warm_start_weight=WEIGHT, warm_start_decay=DECAY)
RETIMED = dataclasses.replace(SAMPLER, start_acceleration=2.0)


def _moving_query(with_prior: bool):
    """Two robots walking at 1 m/s toward goals 12 m ahead, the previous plan straight on at that speed."""
    start = np.array([[-6.0, 1.0], [-6.0, -1.0]], np.float32)
    velocity = np.array([[1.0, 0.0], [1.0, 0.0]], np.float32)
    goal = start + np.array([12.0, 0.0], np.float32)
    query = make_query(start, goal, velocity)
    if not with_prior:
        return query
    prior = start[:, None] + velocity[:, None] * WORLD.dt * np.arange(H, dtype=np.float32)[None, :, None]
    return query.replace(prior_path=jnp.asarray(prior), prior_mask=jnp.ones(2, bool))


def test_a_straight_run_continues_straight_with_no_spike_at_the_join(bundled):
    key = jax.random.PRNGKey(4)
    scene = make_scene(horizon=H)
    cold = compiled_generate(bundled.graphdef, bundled.config, SAMPLER, WORLD)(bundled.params, key,
                                                                               _moving_query(False), scene)
    warm = compiled_generate(bundled.graphdef, bundled.config, WARM, WORLD)(bundled.params, key,
                                                                            _moving_query(True), scene)
    join_cold = _acc(np.asarray(cold.paths))[..., :3]  # centred at waypoints 1, 2, 3: the join
    join_warm = _acc(np.asarray(warm.paths))[..., :3]
    assert join_warm.mean() < 0.5 * join_cold.mean(), (join_warm.mean(), join_cold.mean())
    assert join_warm.max() < 2.0, join_warm.max()  # m/s^2
    lateral = np.abs(np.asarray(warm.paths)[..., :8, 1] - np.array([1.0, -1.0])[:, None, None])
    assert lateral.max() < 0.1  # m: the first 0.8 s stay near the straight line


def test_warm_start_is_deterministic_and_inert_without_a_prior(bundled):
    key = jax.random.PRNGKey(5)
    scene = make_scene(horizon=H)
    warm_fn = compiled_generate(bundled.graphdef, bundled.config, WARM, WORLD)
    cold_fn = compiled_generate(bundled.graphdef, bundled.config, SAMPLER, WORLD)
    q = _moving_query(True)
    a, b = warm_fn(bundled.params, key, q, scene), warm_fn(bundled.params, key, q, scene)
    np.testing.assert_array_equal(np.asarray(a.paths), np.asarray(b.paths))
    cold = np.asarray(cold_fn(bundled.params, key, _moving_query(False), scene).paths)
    masked = warm_fn(bundled.params, key, q.replace(prior_mask=jnp.zeros(2, bool)), scene)
    np.testing.assert_allclose(np.asarray(masked.paths), cold, atol=1e-6)
    absent = warm_fn(bundled.params, key, _moving_query(False), scene)
    np.testing.assert_allclose(np.asarray(absent.paths), cold, atol=1e-6)


def test_the_first_horizon_from_rest_is_unaffected_and_the_next_one_continues(bundled):
    starts = np.array([[-4.0, 1.0], [-4.0, -1.0]], np.float32)
    scenario = Scenario(starts=jnp.asarray(starts), goals=jnp.asarray(starts + np.array([8.0, 0.0], np.float32)),
                        robot_mask=jnp.ones(2, bool), map=get_map("empty"), crowd=empty_crowd(16, 208))
    cbs = CBSConfig(max_expansions=2, node_capacity=8)
    runs = {}
    for name, sampler in (("cold", SAMPLER), ("warm", WARM)):
        config = PlanConfig(sampler=sampler, cbs=cbs, world=WORLD)
        plan = lambda key, state, config=config: plan_segment(state, bundled, key=key, config=config, pad=False)
        runs[name], _ = rollout_host(scenario, plan, jax.random.PRNGKey(6), WORLD, max_iterations=2)
    cold, warm = runs["cold"], runs["warm"]
    assert not np.asarray(initial_carry(scenario, jax.random.PRNGKey(6), WORLD).prior_mask).any()
    np.testing.assert_allclose(np.asarray(warm.planned)[0], np.asarray(cold.planned)[0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(warm.positions)[:, : K + 1], np.asarray(cold.positions)[:, : K + 1],
                               atol=1e-6)
    assert np.abs(np.asarray(warm.planned)[1] - np.asarray(cold.planned)[1]).max() > 1e-3  # the prior acted
    # the second segment's first waypoints follow the first segment's rest
    first, second = np.asarray(warm.planned)[0], np.asarray(warm.planned)[1]
    np.testing.assert_allclose(second[:, 2] - second[:, 0], first[:, K + 2] - first[:, K], atol=0.05)


def test_only_a_robot_moving_on_from_a_followed_plan_onto_a_new_one_is_blended():
    from mrrd_jax.status import STATUS_AT_GOAL, STATUS_INACTIVE, STATUS_NO_FEASIBLE

    # robots: moving on; first segment (no prior); no feasible sample; holding; arrived; padding slot
    prior = jnp.asarray([True, False, True, True, True, False])
    status = jnp.asarray([STATUS_OK, STATUS_OK, STATUS_NO_FEASIBLE, STATUS_HOLDING, STATUS_AT_GOAL, STATUS_INACTIVE],
                         jnp.int32)
    arrived = jnp.asarray([False, False, False, False, True, True])
    np.testing.assert_array_equal(np.asarray(blended_robots(prior, status, arrived)),
                                  [True, False, False, False, False, False])
    # an arrived robot whose plan still reads ok (it walks back after being pushed) keeps its plan too
    assert not bool(blended_robots(jnp.asarray([True]), jnp.asarray([STATUS_OK], jnp.int32), jnp.asarray([True]))[0])


def test_join_blend_in_the_rollout_changes_only_the_first_steps_of_a_later_segment(bundled):
    # two horizons of the host driver, blend off and on: the first segment (from rest, no prior) is
    # executed alike, the second one's plan is the same, and the blend only rewrites its first
    # `steps` executed positions, starting at the velocity the robot had
    starts = np.array([[-4.0, 1.0], [-4.0, -1.0]], np.float32)
    scenario = Scenario(starts=jnp.asarray(starts), goals=jnp.asarray(starts + np.array([8.0, 3.0], np.float32)),
                        robot_mask=jnp.ones(2, bool), map=get_map("empty"), crowd=empty_crowd(16, 208))
    steps = 4
    # the planner does not read join_blend: one compiled planner (the first-horizon test's) serves both runs
    config = PlanConfig(sampler=SAMPLER, cbs=CBSConfig(max_expansions=2, node_capacity=8), world=WORLD)
    plan = lambda key, state: plan_segment(state, bundled, key=key, config=config, pad=False)
    runs = {}
    for blend in (0, steps):
        world = dataclasses.replace(WORLD, join_blend=blend)
        runs[blend], _ = rollout_host(scenario, plan, jax.random.PRNGKey(6), world, max_iterations=2)
    off, on = runs[0], runs[steps]
    np.testing.assert_array_equal(np.asarray(on.planned), np.asarray(off.planned))
    x_off, x_on = np.asarray(off.positions), np.asarray(on.positions)
    np.testing.assert_array_equal(x_on[:, : K + 1], x_off[:, : K + 1])
    np.testing.assert_allclose(x_on[:, K + steps :], x_off[:, K + steps :], atol=1e-5)
    assert np.abs(x_on[:, K + 1 : K + steps] - x_off[:, K + 1 : K + steps]).max() > 1e-4  # it acted
    join_on = _acc(x_on[:, K - 1 : K + steps + 2])  # centred at steps K .. K + steps
    join_off = _acc(x_off[:, K - 1 : K + steps + 2])
    assert join_on.max() < join_off.max(), (join_on, join_off)


def test_a_start_from_rest_speeds_up_gently_along_the_same_route(bundled):
    key = jax.random.PRNGKey(8)
    scene = make_scene(horizon=H)
    start = np.array([[-6.0, 1.0], [-6.0, -1.0]], np.float32)
    query = make_query(start, start + np.array([10.0, 0.0], np.float32))  # at rest
    cold = np.asarray(compiled_generate(bundled.graphdef, bundled.config, SAMPLER, WORLD)(
        bundled.params, key, query, scene).paths)
    ramp = np.asarray(compiled_generate(bundled.graphdef, bundled.config, RETIMED, WORLD)(
        bundled.params, key, query, scene).paths)
    first_cold, first_ramp = _acc(cold)[..., :3], _acc(ramp)[..., :3]  # centred at waypoints 1-3
    assert first_ramp.mean() < 0.5 * first_cold.mean(), (first_ramp.mean(), first_cold.mean())
    # the same samples, later: every retimed waypoint lies on its cold sample's route (within smoothing)
    gap = np.linalg.norm(ramp[..., 8:, None, :] - cold[..., None, :, :], axis=-1).min(axis=-1)
    assert gap.max() < 0.15, gap.max()


# ----------------------------------------------------------------------------------------------
# The default motion (smooth) and the sharp one before it
# ----------------------------------------------------------------------------------------------


def test_the_smooth_motion_is_the_default_and_sharp_gives_back_exactly_the_motion_before(tmp_path):
    from mrrd_jax.config import SHARP_MOTION, sharp_motion
    from mrrd_jax.evaluation import EvalError, EvalOptions, check_options, eval_plan_config, resolved_options

    base = PlanConfig()
    sharp = sharp_motion(base)
    for section, fields in SHARP_MOTION.items():
        for name, value in fields.items():
            assert getattr(getattr(sharp, section), name) == value
            assert getattr(getattr(base, section), name) != value, f"{section}.{name}: the default is not smooth"
        # nothing else changes
        back = dataclasses.replace(getattr(sharp, section), **{n: getattr(getattr(base, section), n) for n in fields})
        assert back == getattr(base, section)
    assert sharp.cbs == base.cbs and sharp.world == base.world
    assert sharp_motion(sharp) == sharp
    assert resolved_options(EvalOptions()).motion == "smooth"
    assert resolved_options(EvalOptions(planner="orca")).motion is None  # a baseline has no motion preset
    assert eval_plan_config(EvalOptions(motion="smooth")) == eval_plan_config(EvalOptions())
    assert eval_plan_config(EvalOptions(motion="sharp")) == sharp_motion(eval_plan_config(EvalOptions()))
    with pytest.raises(EvalError, match="--motion"):
        check_options(EvalOptions(motion="fast"), tmp_path / "a")
    with pytest.raises(EvalError, match="--motion"):
        check_options(EvalOptions(planner="orca", motion="sharp"), tmp_path / "b")


def test_folders_of_the_sharp_motion_resume_only_as_sharp(tmp_path):
    """A folder written when the sharp motion was the default (options.json with motion "default", a plan
    configuration without the fields added since) resumes with --motion sharp and refuses the default;
    a baseline's "default" is no motion at all."""
    from mrrd_jax.config import SHARP_MOTION, sharp_motion
    from mrrd_jax.evaluation import (EvalError, EvalOptions, _check_resume, eval_plan_config, resolved_options,
                                     saved_options, upgraded_plan_config)

    opt = resolved_options(EvalOptions(crowd="social_force", robots=2, trials=2, motion="sharp"))
    (tmp_path / "options.json").write_text(json.dumps({**dataclasses.asdict(opt), "motion": "default"}))
    saved = sharp_motion(eval_plan_config(opt)).to_dict()
    for section, fields in SHARP_MOTION.items():  # written before these fields existed
        for name in fields:
            saved[section].pop(name)
    (tmp_path / "plan_config.json").write_text(json.dumps(saved))
    assert upgraded_plan_config(saved, "saved") == eval_plan_config(opt)
    _check_resume(tmp_path, opt, eval_plan_config(opt))  # accepted as sharp
    smooth = resolved_options(EvalOptions(crowd="social_force", robots=2, trials=2))
    with pytest.raises(EvalError, match="other options"):
        _check_resume(tmp_path, smooth, eval_plan_config(smooth))
    (tmp_path / "options.json").write_text(json.dumps(dataclasses.asdict(smooth)))  # a smooth run's options
    with pytest.raises(EvalError, match="another plan configuration"):
        _check_resume(tmp_path, smooth, eval_plan_config(smooth))
    orca = resolved_options(EvalOptions(crowd="social_force", planner="orca"))
    assert saved_options({**dataclasses.asdict(orca), "motion": "default"})["motion"] is None
    legacy = {k: v for k, v in dataclasses.asdict(orca).items() if k not in ("motion", "finish")}
    assert saved_options(legacy)["motion"] is None and saved_options(legacy)["finish"] == "on"
    mrrd = {k: v for k, v in dataclasses.asdict(opt).items() if k not in ("motion", "finish")}
    assert saved_options(mrrd)["motion"] == "sharp" and saved_options(mrrd)["finish"] == "off"


# ----------------------------------------------------------------------------------------------
# The continuous motion: the bundled velocity-context model (issue 14's join)
# ----------------------------------------------------------------------------------------------


def test_continuous_motion_is_the_smooth_one_with_the_finish_pass_and_the_velocity_model(tmp_path):
    from mrrd_jax.config import CONTINUOUS_MOTION, continuous_motion
    from mrrd_jax.evaluation import EvalError, EvalOptions, check_options, eval_plan_config, trial_runner
    from mrrd_jax.planner import VELOCITY_MODEL

    base = PlanConfig()
    cont = continuous_motion(base)
    assert cont.sampler == dataclasses.replace(base.sampler, **CONTINUOUS_MOTION["sampler"])
    assert cont.safety == base.safety and cont.world == base.world and cont.cbs == base.cbs
    assert base.sampler.finish_pass is False and base.sampler.finish_reach == 0.0  # the default is untouched
    assert eval_plan_config(EvalOptions(motion="continuous")) == continuous_motion(eval_plan_config(EvalOptions()))
    velocity = load_planner(VELOCITY_MODEL)
    assert velocity.config.model.velocity_context and not load_planner().config.model.velocity_context
    opt = EvalOptions(crowd="social_force", robots=2, trials=1, motion="continuous")
    assert trial_runner(opt).model_path == str(VELOCITY_MODEL)  # the velocity model unless --model says otherwise
    assert trial_runner(dataclasses.replace(opt, model=str(BUNDLED_MODEL))).model_path == str(BUNDLED_MODEL)
    with pytest.raises(EvalError, match="--model"):
        check_options(EvalOptions(model=str(tmp_path)), tmp_path / "a")  # no config.json there
    with pytest.raises(EvalError, match="--model"):
        check_options(EvalOptions(planner="orca", model=str(BUNDLED_MODEL)), tmp_path / "b")


def test_velocity_model_continues_a_turned_velocity_without_the_join_kink():
    # raw samples (no smoother) of the bundled velocity-context model, the velocity 0.5 rad off the goal:
    # with the velocity in the context the jump at the join is within the samples' own jitter; without
    # it (the mode the sampler uses for samples that must reach the goal) the model snaps toward the goal
    from mrrd_jax.planner import VELOCITY_MODEL

    planner = load_planner(VELOCITY_MODEL)
    velocity = 1.0 * np.array([np.cos(0.5), np.sin(0.5)], np.float32)
    acc = {}
    for shown in (True, False):
        p = planner.sample(jax.random.PRNGKey(0), np.zeros(2), np.array([8.0, 0.0]), 80, 128, velocity=velocity,
                           velocity_in_context=shown)
        a = acceleration_norms(p, WorldConfig.dt).mean(axis=0)
        acc[shown] = (a[0], a[5:].mean())
    join, later = acc[True]
    assert join < 1.5 * later, acc
    assert acc[False][0] > 2.0 * join, acc
    with pytest.raises(ValueError, match="velocity_context"):
        load_planner().sample(jax.random.PRNGKey(0), np.zeros(2), np.array([8.0, 0.0]), 80, 4, velocity=velocity,
                              velocity_in_context=True)
