"""Guided sampler: pins, urgencies, batch independence, determinism, selection, retracing, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.config import ModelConfig, PlannerConfig, SamplerConfig, WorldConfig
from mrrd_jax.planner import planner_from_params
from mrrd_jax.sampler import (
    compiled_generate,
    generate_sequential,
    make_query,
    make_scene,
    urgency_spread,
)
from mrrd_jax.train import init_state
from mrrd_jax.validation import InputError

TINY = PlannerConfig(model=ModelConfig(base_channels=8, channel_mults=(1, 2), context_dim=16, groups=4))
SCFG = SamplerConfig(samples=4, steps=3, guidance_inner_steps=1, final_guidance_steps=1)
WORLD = WorldConfig()


@pytest.fixture(scope="module")
def tiny_planner():
    state = init_state(TINY)
    return planner_from_params(TINY, state.params)


def _fn(planner, cfg=SCFG, guided=True):
    return compiled_generate(planner.graphdef, planner.config, cfg, WORLD, guided)


def _query(n=3, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return make_query(rng.uniform(-6, 6, (n, 2)), rng.uniform(-6, 6, (n, 2)), rng.normal(0, 0.8, (n, 2)), **kw)


def _humans(m=4, seed=1):
    rng = np.random.default_rng(seed)
    p0 = rng.uniform(-6, 6, (m, 1, 2))
    v = rng.normal(0, 1.0, (m, 1, 2))
    return p0 + v * 0.1 * np.arange(32)[None, :, None]


def test_urgency_spread_linear_and_clamped():
    cfg = SamplerConfig(samples=8, max_speed=100.0)
    mc = ModelConfig()
    start = jnp.zeros((3, 2))
    goal = jnp.array([[10.0, 0.0], [2.0, 0.0], [0.5, 0.0]])
    u = np.asarray(urgency_spread(start, goal, cfg, mc))
    assert u.shape == (3, 8)
    # far goal: u_min = 10 * 4 = 40; linear to (not including) 200
    np.testing.assert_array_equal(u[0], np.floor(40 + 160 * np.arange(8) / 8))
    # 2 m: u_min = 20 < H: clamped to the trained minimum 32
    assert u[1, 0] == mc.u_min and np.all(np.diff(u[1]) >= 0)
    assert u.max() <= mc.u_max - 1 and u.min() >= mc.u_min
    # the walking-speed floor: 10 m at <= 1.5 m/s needs >= 66.7 waypoints
    slow = np.asarray(urgency_spread(start, goal, SamplerConfig(samples=8, max_speed=1.5), mc))  # explicit, not the default
    assert slow[0, 0] == 66 and slow[1, 0] == 32


def test_pins_shapes_and_no_nan(tiny_planner):
    q = _query()
    out = _fn(tiny_planner)(tiny_planner.params, jax.random.PRNGKey(0), q, make_scene(_humans()))
    paths = np.asarray(out.paths)
    assert paths.shape == (3, SCFG.samples, 32, 2)
    assert np.isfinite(paths).all()
    start = np.asarray(q.start)[:, None, :]
    np.testing.assert_allclose(paths[:, :, 0], np.broadcast_to(start, paths[:, :, 0].shape), atol=1e-5)
    second = start + np.asarray(q.velocity)[:, None, :] * WORLD.dt
    np.testing.assert_allclose(paths[:, :, 1], np.broadcast_to(second, paths[:, :, 1].shape), atol=1e-5)
    assert out.path.shape == (3, 32, 2)


def test_deterministic_under_key_and_key_matters(tiny_planner):
    fn, q, sc = _fn(tiny_planner), _query(), make_scene(_humans())
    a = fn(tiny_planner.params, jax.random.PRNGKey(3), q, sc)
    b = fn(tiny_planner.params, jax.random.PRNGKey(3), q, sc)
    c = fn(tiny_planner.params, jax.random.PRNGKey(4), q, sc)
    np.testing.assert_array_equal(np.asarray(a.paths), np.asarray(b.paths))
    assert not np.allclose(np.asarray(a.paths), np.asarray(c.paths))


def test_robot_sample_independent_of_batch_composition(tiny_planner):
    fn, sc = _fn(tiny_planner), make_scene(_humans())
    full = _query(n=3)
    key = jax.random.PRNGKey(7)
    batched = fn(tiny_planner.params, key, full, sc)
    # robot 1 alone, with its own id, and robot 1 next to two different robots
    alone = fn(tiny_planner.params, key, jax.tree.map(lambda a: a[1:2], full), sc)
    np.testing.assert_allclose(np.asarray(batched.paths[1]), np.asarray(alone.paths[0]), atol=1e-4)
    other = _query(n=3, seed=9)
    mixed = jax.tree.map(lambda a, b: a.at[1].set(b[1]), other, full)
    mixed_out = fn(tiny_planner.params, key, mixed, sc)
    np.testing.assert_allclose(np.asarray(batched.paths[1]), np.asarray(mixed_out.paths[1]), atol=1e-4)


def test_sequential_mode_matches_parallel(tiny_planner):
    fn, q, sc = _fn(tiny_planner), _query(n=3), make_scene(_humans())
    key = jax.random.PRNGKey(11)
    par = fn(tiny_planner.params, key, q, sc)
    seq = generate_sequential(fn, tiny_planner.params, key, q, sc)
    np.testing.assert_allclose(np.asarray(par.paths), np.asarray(seq.paths), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(par.choice), np.asarray(seq.choice))


def test_selection_prefers_feasible_then_fastest(tiny_planner):
    out = _fn(tiny_planner)(tiny_planner.params, jax.random.PRNGKey(0), _query(n=4), make_scene(_humans(m=12), world_map="spheres"))
    feas, choice, urg = np.asarray(out.feasible), np.asarray(out.choice), np.asarray(out.urgency)
    for r in range(4):
        if feas[r].any():
            assert feas[r, choice[r]], "a feasible sample existed but an infeasible one was chosen"
            assert urg[r, choice[r]] == urg[r][feas[r]].min() or np.asarray(out.constraint_violation)[r, choice[r]] == 0
        assert bool(out.any_feasible[r]) == bool(feas[r].any())
    np.testing.assert_array_equal(np.asarray(out.chosen_urgency), urg[np.arange(4), choice])


def test_robot_at_goal_and_inactive_robot_hold_position(tiny_planner):
    q = make_query([[0.0, 0.0], [3.0, 3.0]], [[0.1, 0.0], [-3.0, 3.0]], active=[True, False])
    out = _fn(tiny_planner)(tiny_planner.params, jax.random.PRNGKey(0), q, make_scene())
    path = np.asarray(out.path)
    np.testing.assert_array_equal(path[0], np.broadcast_to([0.0, 0.0], (32, 2)))
    np.testing.assert_array_equal(path[1], np.broadcast_to([3.0, 3.0], (32, 2)))
    assert bool(out.at_goal[0]) and not bool(out.at_goal[1])


def test_no_retracing_for_equal_shapes(tiny_planner):
    cfg = SamplerConfig(samples=2, steps=2, guidance_inner_steps=1, final_guidance_steps=0)
    fn = _fn(tiny_planner, cfg)
    sc = make_scene(_humans())
    for seed in range(3):
        jax.block_until_ready(fn(tiny_planner.params, jax.random.PRNGKey(seed), _query(seed=seed), sc))
    assert fn._cache_size() == 1
    assert compiled_generate(tiny_planner.graphdef, tiny_planner.config, cfg, WORLD, True) is fn


@pytest.fixture(scope="module")
def bundled():
    from mrrd_jax.planner import load_planner

    return load_planner()


def test_guidance_pushes_away_from_a_human_standing_on_the_path(bundled):
    """Same key, bundled model: the guided batch keeps more distance from a human on the way."""
    tiny_planner = bundled
    q = make_query([[0.0, 0.0]], [[8.0, 0.0]], [[1.0, 0.0]])
    human = np.broadcast_to(np.array([1.5, 0.15]), (1, 32, 2))  # slightly off-axis: a head-on centre has no lateral gradient
    sc = make_scene(human)
    cfg = SamplerConfig(samples=8, steps=10)
    guided = _fn(tiny_planner, cfg, True)(tiny_planner.params, jax.random.PRNGKey(0), q, sc)
    plain = _fn(tiny_planner, cfg, False)(tiny_planner.params, jax.random.PRNGKey(0), q, sc)

    def min_dist(p):
        return np.linalg.norm(np.asarray(p)[0, :, 2:] - human[0, 2:][None], axis=-1).min(axis=-1).mean()

    assert min_dist(guided.paths) > min_dist(plain.paths) + 0.05
    assert np.asarray(guided.human_collision).mean() < np.asarray(plain.human_collision).mean()


def test_smoothing_keeps_pins_and_straight_lines():
    from mrrd_jax.sampler import smooth_paths, smoothing_matrices

    a, b = smoothing_matrices(32, 2, 10.0)
    line = jnp.asarray(np.stack([np.linspace(0, 3, 32), np.linspace(1, -2, 32)], -1)[None], jnp.float32)
    np.testing.assert_allclose(np.asarray(smooth_paths(line, a, b)), np.asarray(line), atol=1e-4)
    rng = np.random.default_rng(0)
    noisy = line + jnp.asarray(rng.normal(0, 0.01, line.shape), jnp.float32)
    out = np.asarray(smooth_paths(noisy, a, b))
    np.testing.assert_array_equal(out[:, :2], np.asarray(noisy)[:, :2])
    rough = lambda p: np.abs(np.diff(p, 2, axis=1)).mean()
    assert rough(out) < 0.3 * rough(np.asarray(noisy))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(start=[[np.nan, 0.0]], goal=[[1.0, 1.0]]), "start"),
        (dict(start=[[0.0, 0.0]], goal=[[1.0, 1.0, 1.0]]), "goal: expected shape"),
        (dict(start=[[0.0, 0.0]], goal=[[30.0, 0.0]]), "outside the workspace"),
        (dict(start=np.zeros((0, 2)), goal=np.zeros((0, 2))), "N = 0"),
        (dict(start=[[0.0, 0.0]], goal=[[1.0, 1.0]], constraints=[[(0, 0, 1)] * 9]), "exceed the 8 slots"),
        (dict(start=[[0.0, 0.0]], goal=[[1.0, 1.0]], velocity=[[0.0, np.inf]]), "velocity"),
    ],
)
def test_make_query_rejects_bad_input(kwargs, match):
    with pytest.raises(InputError, match=match):
        make_query(**kwargs)


def test_make_scene_rejects_bad_humans():
    with pytest.raises(InputError, match="humans: expected shape"):
        make_scene(np.zeros((3, 10, 2)))
    with pytest.raises(InputError, match="humans: contains NaN"):
        make_scene(np.full((1, 32, 2), np.nan))


def test_escape_point_is_aside_of_the_threatening_humans_line():
    """A human walks +x along y = 0.1 past a robot at the origin: the closest approach is at x = 0,
    the human's velocity is +x, so the escape point lies 1 m along -y (the robot's side of the line).
    Without a present human the robot's own position comes back."""
    from mrrd_jax.sampler import SceneInputs, escape_points
    from mrrd_jax.world.maps import get_map

    h = 32
    x = -1.5 + 0.1 * np.arange(h, dtype=np.float32)
    humans = jnp.asarray(np.stack([x, np.full_like(x, 0.1)], axis=-1)[None])
    start = jnp.asarray([[0.0, 0.0], [9.8, 0.0]])
    scene = SceneInputs(humans=humans, human_mask=jnp.ones((1, h), bool), world_map=get_map("empty"))
    pts = np.asarray(escape_points(start, scene, 1.0, scene.world_map))
    np.testing.assert_allclose(pts[0], [0.0, -1.0], atol=1e-5)
    assert pts[1][0] <= 9.5 + 1e-6  # kept 0.5 m inside the workspace
    absent = scene.replace(human_mask=jnp.zeros((1, h), bool))
    np.testing.assert_allclose(np.asarray(escape_points(start, absent, 1.0, scene.world_map)), np.asarray(start))
