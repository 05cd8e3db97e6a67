"""Your own human predictions in a rollout: ``register_predictor(name, fn)`` then ``predictor=name``.

The rollouts run a stand-in planner (no model to compile): every robot copies the predicted
motion of human 0 (its plan is the robot's position plus human 0's predicted displacement), so
what a predictor says shows directly in the executed trajectory.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.config import WorldConfig
from mrrd_jax.rolling import make_rollout, rollout_host
from mrrd_jax.segment import STATUS_OK, SegmentPlan
from mrrd_jax.world import predictors
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.maps import get_map
from mrrd_jax.world.predictors import (PREDICTORS, get_predictor, predict_constant_velocity, register_predictor,
                                       unregister_predictor)
from mrrd_jax.world.scenarios import Scenario

WORLD = WorldConfig(max_iterations=2)  # 2 horizons x K = 16 steps
CROWD_STEPS = 64
HUMAN_SPEED = 1.0  # m/s along +x
KEY = jax.random.PRNGKey(0)


@pytest.fixture(autouse=True)
def _clean_registry():
    before = dict(PREDICTORS)
    yield
    PREDICTORS.clear()
    PREDICTORS.update(before)


def stand_still(crowd, t0, horizon):
    """Every present human stays where it is now (pure, jittable; only steps <= t0 are read)."""
    p_now, _, here = predictors.observed_now(crowd, t0)
    positions = jnp.broadcast_to(p_now[:, None], p_now.shape[:1] + (horizon, 2))
    return positions, jnp.broadcast_to(here[:, None], here.shape + (horizon,))


def shifted(dy):
    def predict(crowd, t0, horizon):
        positions, present = predict_constant_velocity(crowd, t0, horizon)
        return positions + jnp.asarray([0.0, dy], positions.dtype), present

    return predict


def follow_human_zero(key, state) -> SegmentPlan:
    """Stand-in planner: each robot's path is its position plus human 0's predicted displacement."""
    n = state.positions.shape[0]
    motion = state.humans[0] - state.humans[0, :1]  # (H, 2) m
    paths = state.positions[:, None] + motion[None]
    zero = jnp.zeros((), jnp.int32)
    return SegmentPlan(paths=paths, urgency=jnp.zeros((n,), jnp.int32), status=jnp.full((n,), STATUS_OK, jnp.int32),
                       expansions=zero, solved=jnp.ones((), bool), remaining_conflicts=zero, search_conflicts=zero,
                       best_node=zero)


def _scenario() -> Scenario:
    t = WORLD.dt * np.arange(CROWD_STEPS, dtype=np.float32)
    human = np.stack([-6.0 + HUMAN_SPEED * t, np.full_like(t, 4.0)], -1)  # walks +x at 1 m/s
    crowd = Crowd(positions=jnp.asarray(human[None]), present=jnp.ones((1, CROWD_STEPS), bool))
    return Scenario(starts=jnp.asarray([[-5.0, 0.0]]), goals=jnp.asarray([[9.0, 0.0]]), robot_mask=jnp.array([True]),
                    map=get_map("empty"), crowd=crowd)


def test_a_registered_predictor_drives_the_compiled_rollout():
    register_predictor("stand_still", stand_still)
    scenario = _scenario()
    executed = WORLD.max_iterations * WORLD.execute
    moving = jax.jit(make_rollout(follow_human_zero, WORLD, "constant_velocity"))(KEY, scenario)
    still = jax.jit(make_rollout(follow_human_zero, WORLD, "stand_still"))(KEY, scenario)
    # constant velocity: the robot copies the human's 1 m/s for every executed step; stand still: it never moves
    np.testing.assert_allclose(np.asarray(moving.positions)[0, -1], [-5.0 + HUMAN_SPEED * WORLD.dt * executed, 0.0],
                               atol=1e-4)
    np.testing.assert_allclose(np.asarray(still.positions)[0], np.broadcast_to([-5.0, 0.0], (executed + 1, 2)),
                               atol=1e-6)


def test_the_rollout_plans_on_exactly_what_the_predictor_returns_and_overwrite_rebuilds():
    scenario = _scenario()
    seen = []

    def plan(key, state):
        seen.append(np.asarray(state.humans))
        return follow_human_zero(key, state)

    expected, _ = predict_constant_velocity(scenario.crowd, 0, WORLD.horizon)
    register_predictor("shifted", shifted(1.0))
    rollout_host(scenario, plan, KEY, WORLD, "shifted", max_iterations=1)
    np.testing.assert_allclose(seen[-1], np.asarray(expected) + [0.0, 1.0], atol=1e-6)
    with pytest.raises(ValueError, match="already registered; pass overwrite=True"):
        register_predictor("shifted", shifted(2.0))
    register_predictor("shifted", shifted(2.0), overwrite=True)
    rollout_host(scenario, plan, KEY, WORLD, "shifted", max_iterations=1)  # not the programs cached for shift 1
    np.testing.assert_allclose(seen[-1], np.asarray(expected) + [0.0, 2.0], atol=1e-6)


def test_unknown_names_list_the_registered_ones():
    register_predictor("stand_still", stand_still)
    for call in (lambda: get_predictor("nope"), lambda: make_rollout(follow_human_zero, WORLD, "nope")):
        with pytest.raises(ValueError, match=r"unknown predictor 'nope'; registered: constant_velocity, learned, learned_blend, learned_samples, "
                                             r"perfect, "
                                             r"stand_still \(add one with"):
            call()
    unregister_predictor("stand_still")
    with pytest.raises(ValueError, match="unknown predictor 'stand_still'"):
        get_predictor("stand_still")


def test_bad_registrations_are_refused():
    with pytest.raises(ValueError, match="built-in predictor and cannot be replaced"):
        register_predictor("perfect", stand_still, overwrite=True)
    with pytest.raises(ValueError, match="non-empty str"):
        register_predictor("", stand_still)
    with pytest.raises(ValueError, match="must be callable"):
        register_predictor("x", 3)
    with pytest.raises(ValueError, match=r"must return \(positions \(R, H, 2\) float32, present \(R, H\) bool\)"):
        register_predictor("flat", lambda crowd, t0, h: (crowd.positions[:, :h, 0], crowd.present[:, :h]))
    with pytest.raises(ValueError, match="R = M or K \\* M"):  # rows must be whole hypotheses per human
        register_predictor("ragged", lambda crowd, t0, h: (crowd.positions[:-1, :h], crowd.present[:-1, :h]))
    with pytest.raises(ValueError, match="with a traced t0 failed"):
        register_predictor("python_int", lambda crowd, t0, h: (crowd.positions[:, int(t0):int(t0) + h],
                                                               crowd.present[:, int(t0):int(t0) + h]))
    with pytest.raises(ValueError, match="built-in"):
        unregister_predictor("constant_velocity")
    assert set(PREDICTORS) == {"perfect", "constant_velocity", "learned", "learned_samples", "learned_blend"}


def test_hypotheses_as_rows_are_accepted():
    fn = lambda crowd, t0, h: (jnp.tile(crowd.positions[:, :h], (3, 1, 1)), jnp.tile(crowd.present[:, :h], (3, 1)))  # noqa: E731
    register_predictor("three_hypotheses", fn)
    assert get_predictor("three_hypotheses") is fn
