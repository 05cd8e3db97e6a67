"""Guided sampler: pins, urgencies, batch independence, determinism, selection, retracing, bad input."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.config import ConfigError, ModelConfig, SamplerConfig, TrainedModelConfig, WorldConfig
from mrrd_jax.planner import load_planner, planner_from_params
from mrrd_jax.sampler import (
    build_generate,
    check_samples,
    choose_samples,
    compiled_generate,
    generate_sequential,
    join_acceleration,
    make_query,
    make_scene,
    urgency_spread,
)
from mrrd_jax.train import init_state
from mrrd_jax.validation import InputError

TINY = TrainedModelConfig(model=ModelConfig(base_channels=8, channel_mults=(1, 2), context_dim=16, groups=4))
SCFG = SamplerConfig(samples=4, steps=3, guidance_inner_steps=1, final_guidance_steps=1)
WORLD = WorldConfig()


@pytest.fixture(scope="module")
def tiny_planner():
    state = init_state(TINY)
    return planner_from_params(TINY, state.params)


@pytest.fixture(scope="module")
def model_sampler():
    """The bundled model's compiled sampler at a small B and S (one compile for the module)."""
    planner = load_planner()
    cfg = SamplerConfig(samples=6, steps=4)
    return compiled_generate(planner.graphdef, planner.config, cfg, WORLD, True), planner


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
    u = np.asarray(urgency_spread(start, goal, cfg, mc, WORLD.dt))
    assert u.shape == (3, 8)
    # far goal: u_min = 10 * 4 = 40; linear to (not including) 200
    np.testing.assert_array_equal(u[0], np.floor(40 + 160 * np.arange(8) / 8))
    # 2 m: u_min = 20 < H: clamped to the trained minimum 32
    assert u[1, 0] == mc.u_min and np.all(np.diff(u[1]) >= 0)
    assert u.max() <= mc.u_max - 1 and u.min() >= mc.u_min
    # the walking-speed floor: 10 m at <= 1.5 m/s needs >= 66.7 waypoints
    slow = np.asarray(urgency_spread(start, goal, SamplerConfig(samples=8, max_speed=1.5), mc, WORLD.dt))  # explicit, not the default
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


def _expected_choice(feasible, violation, urgency):
    """The selection rule written out: feasible first, then constraint-honouring, then smallest u, then index."""
    keys = [(not f, v > 1e-6, u, i) for i, (f, v, u) in enumerate(zip(feasible, violation, urgency))]
    return min(keys)[-1]


def test_selection_rule_on_a_hand_built_batch():
    # rows: (a) the fastest sample is infeasible; (b) a faster feasible sample violates its sphere
    # constraints; (c) nothing is feasible: the largest clearance wins (-1: hits an obstacle)
    feasible = jnp.asarray([[False, True, True, False], [True, True, False, False], [False] * 4])
    violation = jnp.asarray([[0.0, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0], [0.0] * 4])
    urgency = jnp.asarray([[30, 50, 40, 20], [40, 45, 35, 32], [40, 50, 60, 70]], jnp.int32)
    clearance = jnp.asarray([[0.1, 0.9, 0.8, 0.3], [0.5] * 4, [0.20, 0.41, -1.0, 0.35]])
    choice, any_ok = choose_samples(feasible, violation, urgency, clearance)
    np.testing.assert_array_equal(np.asarray(choice), [2, 1, 1])
    np.testing.assert_array_equal(np.asarray(any_ok), [True, True, False])
    for r in range(2):
        assert int(choice[r]) == _expected_choice(*(np.asarray(a[r]) for a in (feasible, violation, urgency)))


def test_join_weight_trades_urgency_for_a_smooth_join_within_the_best_group():
    # one row, four feasible samples: the fastest kinks hard at the join; an infeasible one is smoothest
    feasible = jnp.asarray([[True, True, True, False]])
    violation = jnp.zeros((1, 4))
    urgency = jnp.asarray([[40, 50, 60, 70]], jnp.int32)
    clearance = jnp.ones((1, 4))
    join = jnp.asarray([[4.0, 0.5, 0.4, 0.0]])  # m/s^2
    assert int(choose_samples(feasible, violation, urgency, clearance)[0][0]) == 0  # off: the paper's rule
    assert int(choose_samples(feasible, violation, urgency, clearance, join, 0.0)[0][0]) == 0
    # 10 waypoints per m/s^2: 40 + 40 = 80 against 50 + 5 = 55 and 60 + 4 = 64
    assert int(choose_samples(feasible, violation, urgency, clearance, join, 10.0)[0][0]) == 1
    # whatever the weight, an infeasible sample is never preferred to a feasible one
    assert int(choose_samples(feasible, violation, urgency, clearance, join, 1e4)[0][0]) == 2
    # a feasible sample that breaks its sphere constraints still ranks after those that keep them
    violated = jnp.asarray([[0.0, 0.5, 0.5, 0.0]])
    assert int(choose_samples(feasible, violated, urgency, clearance, join, 1e4)[0][0]) == 0


def test_join_acceleration_of_a_straight_run_is_zero_and_of_a_kink_is_its_second_difference():
    dt = WORLD.dt
    t = jnp.arange(32, dtype=jnp.float32)[:, None] * dt
    straight = jnp.concatenate([1.2 * t, 0.0 * t], axis=-1)  # 1.2 m/s along x
    assert float(join_acceleration(straight, dt)) < 1e-3
    kinked = straight.at[2:, 1].add(0.01 * (jnp.arange(30, dtype=jnp.float32) + 1.0))  # turns at waypoint 1
    # second differences centred at 1, 2, 3: 0.01 m, 0, 0 -> mean 1/3 cm / dt^2
    np.testing.assert_allclose(float(join_acceleration(kinked, dt)), 0.01 / 3 / dt**2, rtol=1e-3)


def test_join_weight_must_be_non_negative():
    with pytest.raises(ConfigError, match="join_weight"):
        SamplerConfig(join_weight=-1.0)


def test_selection_wired_into_the_sampler_with_the_bundled_model(model_sampler):
    fn, planner = model_sampler
    q = make_query([[-3.0, 0.0], [0.0, -3.0], [2.0, 2.0]], [[3.0, 0.5], [0.5, 3.0], [-4.0, 2.5]])
    out = fn(planner.params, jax.random.PRNGKey(0), q, make_scene(_humans(m=3)))
    feas, viol, urg, choice = (np.asarray(a) for a in (out.feasible, out.constraint_violation, out.urgency, out.choice))
    assert feas.any(axis=1).all(), "the scene is meant to leave every robot a feasible sample"
    for r in range(3):
        assert choice[r] == _expected_choice(feas[r], viol[r], urg[r])
        assert feas[r, choice[r]]
    np.testing.assert_array_equal(np.asarray(out.chosen_urgency), urg[np.arange(3), choice])
    np.testing.assert_array_equal(np.asarray(out.any_feasible), feas.any(axis=1))


def test_with_no_feasible_sample_the_least_bad_is_chosen(tiny_planner):
    # the untrained tiny model's samples all leave the workspace: the no-feasible branch
    out = _fn(tiny_planner)(tiny_planner.params, jax.random.PRNGKey(0), _query(n=4), make_scene(_humans(m=12), world_map="spheres"))
    feas, choice = np.asarray(out.feasible), np.asarray(out.choice)
    assert not feas.any() and not np.asarray(out.any_feasible).any()
    bad = np.asarray(out.obstacle_collision) | np.asarray(out.out_of_bounds)
    assert bad.all()  # every sample scores clearance -1: the first index wins the argmax
    np.testing.assert_array_equal(choice, 0)


def test_a_robot_pushed_out_of_the_workspace_may_plan_its_way_back_in():
    """The safety layer can push a robot over the workspace's edge (x = 10 m). From a start 0.2 m
    outside, a sample heading back in and one running along the edge at the same overshoot pass the
    bounds check; one heading further out does not. From a start inside, any waypoint outside still
    fails, as before (samples used to fail from any start outside, so such a robot held there to the
    end of the trial)."""
    from mrrd_jax.world.maps import get_map, outside_distance

    h = WORLD.horizon
    steps = 0.05 * np.arange(h, dtype=np.float32)
    outside = np.array([10.2, 0.0], np.float32)
    paths = np.stack([outside + np.stack([-steps, 0 * steps], -1),  # back in
                      outside + np.stack([0 * steps, steps], -1),  # along the edge
                      outside + np.stack([steps, 0 * steps], -1),  # further out
                      np.array([9.0, 0.0], np.float32) + np.stack([steps, 0 * steps], -1)])  # from inside, out
    scene = make_scene(world_map="empty", horizon=h)
    empty = jnp.zeros((4, 1, 2)), jnp.zeros((4, 1), jnp.int32), jnp.zeros((4, 1), bool)
    checks = check_samples(jnp.asarray(paths), scene, *empty, SamplerConfig(), WORLD, 2)
    np.testing.assert_array_equal(np.asarray(checks.out_of_bounds), [False, False, True, True])
    np.testing.assert_allclose(np.asarray(outside_distance(get_map("empty"), jnp.asarray(
        [[10.2, 0.0], [0.0, -10.5], [3.0, 3.0], [10.0, 10.0]]))), [0.2, 0.5, 0.0, 0.0], atol=1e-6)


def test_a_human_closer_than_the_robot_human_distance_makes_a_sample_infeasible():
    # a straight sample along y = 0; a standing human 0.40 m beside it: inside the 0.45 m
    # robot-human collision distance but outside the 0.30 m robot-robot one
    path = jnp.stack([jnp.linspace(-1.0, 1.0, 32), jnp.zeros(32)], axis=-1)[None]  # (1, H, 2), 0.6 m/s
    cfg = SamplerConfig()
    empty = jnp.zeros((1, cfg.constraint_slots, 2)), jnp.zeros((1, cfg.constraint_slots), jnp.int32), \
        jnp.zeros((1, cfg.constraint_slots), bool)
    assert WORLD.robot_robot_distance < 0.40 < WORLD.robot_human_distance
    for gap, hit in ((0.40, True), (0.50, False)):
        scene = make_scene(np.broadcast_to([[0.0, gap]], (1, 32, 2)))
        checks = check_samples(path, scene, *empty, cfg, WORLD, pinned=2)
        assert bool(checks.human_collision[0]) is hit and bool(checks.feasible[0]) is not hit
        np.testing.assert_allclose(float(checks.clearance[0]), gap, atol=1e-3)  # closest dense point passes x = 0 within 1 mm


def test_more_sampling_steps_than_trained_is_an_error(tiny_planner):
    with pytest.raises(ConfigError, match="exceeds the model's 25 training diffusion steps"):
        build_generate(tiny_planner.graphdef, tiny_planner.config, SamplerConfig(steps=50), WORLD)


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


def test_goal_relief_without_the_rows_goals_is_refused():
    """The relieved radius needs each row's goal: a guidance built without one fails at once instead
    of silently guiding with the plain radius."""
    from mrrd_jax.sampler import guidance_gradient

    zeros = jnp.zeros((1, 2))
    args = (make_scene(_humans()), zeros, jnp.zeros((1, 1, 2)), jnp.zeros((1, 1), jnp.int32), jnp.zeros((1, 1), bool),
            1.0, SamplerConfig(goal_relief=0.1), WorldConfig())
    with pytest.raises(ValueError, match="goal_relief is set; pass goal="):
        guidance_gradient(*args)
    assert callable(guidance_gradient(*args, goal=zeros))


def test_goal_relief_lets_a_robot_reach_a_goal_beside_a_standing_human(bundled):
    """A human stands 0.45 m beside the goal: the 0.7 m guidance radius keeps every sample's end
    outside the 0.2 m arrival disc; the goal relief lets the chosen sample arrive, still clear of
    the human by the collision distance plus the relief."""
    q = make_query([[0.0, 0.0]], [[1.5, 0.0]], [[0.8, 0.0]])
    human = np.broadcast_to(np.array([1.5, 0.45]), (1, 32, 2))
    sc = make_scene(human)
    closest = {}
    for relief in (None, 0.1):
        cfg = SamplerConfig(samples=8, goal_relief=relief)
        out = _fn(bundled, cfg, True)(bundled.params, jax.random.PRNGKey(0), q, sc)
        path = np.asarray(out.path)[0]
        closest[relief] = np.linalg.norm(path - [1.5, 0.0], axis=-1).min()
        assert bool(np.asarray(out.feasible)[0, out.choice[0]])
        if relief is not None:
            assert np.linalg.norm(path - human[0], axis=-1).min() >= WORLD.robot_human_distance + relief - 0.02
    assert closest[None] > WORLD.goal_tolerance
    assert closest[0.1] < WORLD.goal_tolerance


def test_yield_point_is_aside_of_the_robot_that_needs_the_place():
    """A robot parked at (1, 0) with a sphere constraint centred 0.3 m behind it on y = 0 (the other
    robot comes along +x): the point lies 1 m to the side (+y on a tie), on the freer side when an
    obstacle is on the other one, along +y of +x where centre and robot coincide, and inside the
    workspace."""
    from mrrd_jax.sampler import yield_points
    from mrrd_jax.world.maps import get_map, make_map

    q = make_query([[1.0, 0.0], [1.0, 0.0], [1.0, 9.8]], [[1.0, 0.0], [1.0, 0.0], [1.0, 9.8]],
                   constraints=[[(0.7, 0.0, 10)], [(1.0, 0.0, 10)], [(0.7, 9.8, 10)]])
    pts = np.asarray(yield_points(q, 1.0, get_map("empty")))
    np.testing.assert_allclose(pts[0], [1.0, 1.0], atol=1e-5)
    np.testing.assert_allclose(pts[1], [1.0, 1.0], atol=1e-5)  # coincident: the approach is taken as +x
    np.testing.assert_allclose(pts[2], [1.0, 9.5], atol=1e-5)  # clipped 0.5 m inside the bounds
    walled = make_map(circles=[(1.0, 1.6, 0.5)])  # an obstacle on the +y side
    np.testing.assert_allclose(np.asarray(yield_points(q, 1.0, walled))[0], [1.0, -1.0], atol=1e-5)


def test_only_a_parked_robot_whose_holding_breaks_a_constraint_yields():
    """yielding_robots: parked and constrained within the sphere radius -> yields; a parked robot whose
    constraint lies beyond the radius, a moving robot and an inactive slot do not."""
    from mrrd_jax.sampler import yielding_robots

    cfg = SamplerConfig()
    starts = [[0.0, 0.0], [3.0, 0.0], [6.0, 0.0], [9.0, 0.0]]
    near = [(0.3, 0.0, 10)]  # within constraint_radius (0.9 m) of the held position
    q = make_query(starts, starts, constraints=[near, [(3.0 + cfg.constraint_radius + 0.1, 0.0, 10)],
                                               [(6.3, 0.0, 10)], [(9.3, 0.0, 10)]])
    q = q.replace(active=jnp.array([True, True, True, False]))
    hold = jnp.broadcast_to(q.start[:, None, :], (4, 32, 2))
    parked = jnp.array([True, True, False, True])
    np.testing.assert_array_equal(np.asarray(yielding_robots(hold, q, parked, cfg)), [True, False, False, False])


def test_parked_yield_lets_a_robot_past_one_parked_on_its_line(bundled):
    """Robot 0 heads 2.3 m along y = 0 and robot 1 is parked half-way, on that line. Without the yield
    the search keeps the slow sample that stops short of robot 1 (robot 0 ends more than 1 m from its
    goal); with SamplerConfig.parked_yield robot 1 steps aside and robot 0 reaches its goal within the
    segment, with no robot-robot conflict either way."""
    import dataclasses

    from mrrd_jax import SegmentState, plan_segment
    from mrrd_jax.config import PlanConfig

    state = SegmentState.create(positions=np.array([[0.0, 0.0], [1.15, 0.0]]),
                                goals=np.array([[2.3, 0.0], [1.15, 0.0]]), velocities=np.array([[0.8, 0.0], [0.0, 0.0]]))
    ends = {}
    for flag in (False, True):
        base = PlanConfig()
        config = dataclasses.replace(base, sampler=dataclasses.replace(base.sampler, parked_yield=flag))
        plan = plan_segment(state, bundled, key=jax.random.PRNGKey(0), config=config)
        paths = np.asarray(plan.paths)
        ends[flag] = float(np.linalg.norm(paths[0, -1] - [2.3, 0.0]))
        assert bool(plan.solved) and int(plan.remaining_conflicts) == 0
        assert np.linalg.norm(paths[0] - paths[1], axis=-1).min() >= WORLD.robot_robot_distance
        moved = float(np.linalg.norm(paths[1] - [1.15, 0.0], axis=-1).max())
        assert (moved > 0.5) if flag else (moved < 1e-5)  # held in place without the yield
    assert ends[False] > 1.0 and ends[True] < WORLD.goal_tolerance


# ---------------------------------------------------------------------------------------
# Velocity-context models (issue 14's join) and the finish's pass-by rule
# ---------------------------------------------------------------------------------------


def test_pin_modes_show_the_velocity_only_above_the_context_urgency():
    from mrrd_jax.diffusion import VELOCITY_IN_CONTEXT
    from mrrd_jax.sampler import pin_modes

    urgency = jnp.array([32, 33, 60, 199], jnp.int32)
    np.testing.assert_array_equal(pin_modes(urgency, 2, False, 32), [2, 2, 2, 2])  # a model without the option
    np.testing.assert_array_equal(pin_modes(urgency, 2, True, 32), [2, VELOCITY_IN_CONTEXT, VELOCITY_IN_CONTEXT,
                                                                   VELOCITY_IN_CONTEXT])
    np.testing.assert_array_equal(pin_modes(urgency, 2, True, 0), [VELOCITY_IN_CONTEXT] * 4)
    np.testing.assert_array_equal(pin_modes(urgency, 1, True, 0), [1, 1, 1, 1])  # no velocity pinned, none shown


def test_velocity_context_model_samples_keep_the_pins_and_differ_from_mode_two():
    # a tiny untrained velocity-context model: its output layer randomised, so the context matters
    cfg = TrainedModelConfig(model=ModelConfig(base_channels=8, channel_mults=(1, 2), context_dim=16, groups=4,
                                               velocity_context=True))
    state = init_state(cfg)
    params = state.params
    params["out"]["kernel"] = jax.random.normal(jax.random.PRNGKey(3), params["out"]["kernel"].shape) * 0.3
    planner = planner_from_params(cfg, params)
    query, scene = _query(n=2), make_scene(_humans())
    key = jax.random.PRNGKey(0)
    shown = _fn(planner, SCFG)(planner.params, key, query, scene)  # urgencies > H: velocity in the context
    hidden = _fn(planner, dataclasses.replace(SCFG, context_urgency=1000))(planner.params, key, query, scene)
    for batch in (shown, hidden):
        paths = np.asarray(batch.paths)  # (N, B, H, 2)
        start = np.broadcast_to(np.asarray(query.start)[:, None], paths[:, :, 0].shape)
        step = np.broadcast_to(np.asarray(query.velocity)[:, None] * WORLD.dt, paths[:, :, 0].shape)
        np.testing.assert_allclose(paths[:, :, 0], start, atol=1e-5)
        np.testing.assert_allclose(paths[:, :, 1] - paths[:, :, 0], step, atol=1e-5)
    assert np.max(np.abs(np.asarray(shown.paths) - np.asarray(hidden.paths))) > 1e-4


def test_cut_at_closest_holds_a_path_at_its_closest_waypoint():
    from mrrd_jax.sampler import cut_at_closest

    t = np.arange(32, dtype=np.float32)
    passing = np.stack([0.1 * t, np.zeros(32, np.float32)], -1)  # straight along x, past the goal at x = 1
    ending = passing * 0.3  # still short of it at the end
    paths = jnp.asarray(np.stack([passing, ending]))
    goals = jnp.array([[1.0, 0.2], [1.0, 0.0]])
    cut = np.asarray(cut_at_closest(paths, goals))
    np.testing.assert_array_equal(cut[0, :11], passing[:11])
    np.testing.assert_allclose(cut[0, 11:], np.broadcast_to(passing[10], (21, 2)))  # held where it was closest
    np.testing.assert_array_equal(cut[1], ending)  # a path that ends closest is unchanged


def test_finish_pass_without_a_reach_is_refused():
    with pytest.raises(ConfigError, match="finish_pass"):
        SamplerConfig(finish_pass=True)
    assert SamplerConfig(finish_pass=True, finish_reach=0.5).finish_pass
