"""plan_segment / build_plan_segment: inputs, drivers, vmap, retracing, fallback, quality.

Mechanics tests use a tiny randomly initialised U-net (its paths are meaningless but the search,
drivers and fallback must behave the same); quality tests use the bundled model and skip when it
is absent (set MRRD_TEST_PLANNER to a model directory to run them against another export).
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mrrd_jax import segment
from mrrd_jax.cbs import find_conflicts, rescue_infeasible
from mrrd_jax.config import CBSConfig, ConfigError, DiffusionConfig, ModelConfig, TrainedModelConfig, SamplerConfig, WorldConfig
from mrrd_jax.planner import BUNDLED_MODEL, load_planner, planner_from_params
from mrrd_jax.sampler import compiled_generate
from mrrd_jax.segment import (
    STATUS_AT_GOAL,
    STATUS_HOLDING,
    STATUS_INACTIVE,
    STATUS_NAMES,
    PlanConfig,
    SegmentState,
    build_plan_segment,
    plan_segment,
    state_inputs,
)
from mrrd_jax.model import create_model
from mrrd_jax.validation import InputError

# clip_denoised keeps the untrained model's samples within 4 m of the start (inside the map), so
# they are feasible and the robots' conflicts, not the no-feasible-sample hold rule, drive the tests
TINY = TrainedModelConfig(model=ModelConfig(base_channels=8, channel_mults=(1, 2), context_dim=16, groups=4),
                     diffusion=DiffusionConfig(clip_denoised=1.0))
# the untrained tiny model jumps 1-2 m per step: lift the speed limit so these search-mechanics
# tests see feasible samples and real robot-robot conflicts
SAMPLER = SamplerConfig(samples=4, steps=3, guidance_inner_steps=1, final_guidance_steps=1, speed_limit=100.0)
CONFIG = PlanConfig(sampler=SAMPLER, cbs=CBSConfig(max_expansions=3, node_capacity=7))
WORLD = WorldConfig()
H = 32


@pytest.fixture(scope="module")
def tiny_planner():
    _, params = nnx.split(create_model(TINY.model, jax.random.PRNGKey(0)), nnx.Param)
    return planner_from_params(TINY, params)


@pytest.fixture(scope="module")
def compiled_single(tiny_planner):
    """The compiled driver for one state, jitted once for the module."""
    return jax.jit(_compiled(tiny_planner))


@pytest.fixture(scope="module")
def model_planner():
    path = os.environ.get("MRRD_TEST_PLANNER")
    if path:
        return load_planner(path)
    if not (BUNDLED_MODEL / "config.json").exists():
        pytest.skip(f"quality test: the bundled model is not exported yet ({BUNDLED_MODEL} has no config.json; "
                    "run train/train_bundled.py)")
    return load_planner()


def _crowded(seed: int = 0, n: int = 6) -> SegmentState:
    """n robots on a 0.6 m grid heading ~6 m across the group; robots 0 and 1 start 0.6 m apart
    and run into each other at 3.5 m/s, so they collide within the pinned first step (waypoint 1
    = start + v dt): the search is certainly needed and cannot separate that pair."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(3) * 0.6, np.arange((n + 2) // 3) * 0.6), -1).reshape(-1, 2)[:n]
    starts = grid - grid.mean(0) + rng.uniform(-0.05, 0.05, (n, 2))
    goals = -starts * 6.0 / np.linalg.norm(starts, axis=1, keepdims=True).clip(0.3)
    velocities = np.zeros((n, 2))
    velocities[0], velocities[1] = [3.5, 0.0], [-3.5, 0.0]
    humans = rng.uniform(-8, 8, (3, 1, 2)) + rng.normal(0, 1, (3, 1, 2)) * 0.1 * np.arange(H)[None, :, None]
    return SegmentState.create(starts, goals, humans=humans, velocities=velocities, speed_limit=SAMPLER.speed_limit)


def _compiled(planner, config=CONFIG):
    return build_plan_segment(planner.graphdef, planner.config, config)


def _min_pair_distance(paths) -> float:
    from mrrd_jax.collisions import pairwise_min_distance

    n = paths.shape[0]
    return float(jnp.min(pairwise_min_distance(jnp.asarray(paths), jnp.ones((n,), bool), WORLD.substeps)))


# ------------------------------------------------------------------ SegmentState.create


def test_create_defaults_and_obstacles():
    s = SegmentState.create([[0, 0], [1, 1]], [[5, 3], [1, 6]], obstacles=[[-5, 5, 1.0]], map="simple")
    assert s.positions.shape == (2, 2) and s.velocities.shape == (2, 2)
    np.testing.assert_array_equal(np.asarray(s.velocities), 0.0)
    assert s.humans.shape == (0, H, 2) and s.human_mask.shape == (0, H)
    assert np.asarray(s.robot_mask).tolist() == [True, True]
    circles = np.asarray(s.world_map.circles)[np.asarray(s.world_map.circle_mask)]
    np.testing.assert_allclose(circles, [[-5, 0, 0.9], [5, 0, 0.9], [-5, 5, 1.0]])
    h = SegmentState.create([[0, 0]], [[5, 0]], humans=np.zeros((4, 16, 2)), human_mask=np.ones((4, 16), bool))
    assert h.horizon == 16


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(positions=[[np.nan, 0.0]], goals=[[1.0, 0.0]]), r"positions: contains NaN"),
        (dict(positions=np.zeros((0, 2)), goals=np.zeros((0, 2))), r"positions: no robots \(N = 0\)"),
        (dict(positions=[[0.0, 0.0], [2.0, 0.0]], goals=[[1.0, 1.0]]), r"goals: expected shape \(2, 2\)"),
        (dict(positions=[[0.0, 0.0, 0.0]], goals=[[1.0, 1.0]]), r"positions: expected shape \(\*, 2\)"),
        (dict(positions=[[0.0, 0.0]], goals=[[1.0, 1.0]], velocities=[[0.0, np.inf]]), r"velocities: contains NaN"),
        (dict(positions=[[0.0, 0.0]], goals=[[12.0, 0.0]]), r"goals\[0\] = \[12.0, 0.0\] is outside the workspace"),
        (dict(positions=[[-5.0, 0.1]], goals=[[1.0, 1.0]], map="simple"), r"positions\[0\] .* obstacle"),
        (dict(positions=[[0.0, 0.0]], goals=[[3.0, 3.05]], obstacles=[[3, 3, 0.5]]), r"goals\[0\] .* obstacle"),
        (dict(positions=[[0.0, 0.0], [0.2, 0.0]], goals=[[5.0, 0.0], [-5.0, 0.0]]),
         r"positions\[0\] and positions\[1\] are 0.200 m apart"),
        (dict(positions=[[0.0, 0.0]], goals=[[1.0, 1.0]], humans=np.zeros((2, H, 3))), r"humans: expected shape"),
        (dict(positions=[[0.0, 0.0]], goals=[[1.0, 1.0]], humans=np.zeros((2, H, 2)), human_mask=np.ones((2, 5))),
         r"human_mask: expected shape \(2, 32\)"),
        (dict(positions=[[0.0, 0.0]], goals=[[1.0, 1.0]], humans=np.full((1, H, 2), np.nan)), r"humans: contains NaN"),
        (dict(positions=[[0.0, 0.0]], goals=[[1.0, 1.0]], obstacles=[[1, 1, -1.0]]), r"obstacles\[0\]: radius"),
        (dict(positions=[[0.0, 0.0]], goals=[[1.0, 1.0]], map="nowhere"), r"map: unknown map 'nowhere'"),
    ],
)
def test_create_rejects_bad_input(kwargs, match):
    with pytest.raises(InputError, match=match):
        SegmentState.create(**kwargs)


def test_create_rejects_a_robot_faster_than_the_speed_limit():
    # 10 m/s used to give status 2 and a robot frozen at its start with no word
    with pytest.raises(InputError, match=r"velocities\[1\] = \[10.0, 0.0\]: speed 10 m/s exceeds the speed limit 2.5 m/s"):
        SegmentState.create([[0.0, 0.0], [3.0, 0.0]], [[5.0, 0.0], [-5.0, 0.0]], velocities=[[1.0, 0.0], [10.0, 0.0]])
    fast = SegmentState.create([[0.0, 0.0]], [[5.0, 0.0]], velocities=[[3.0, 0.0]], speed_limit=4.0)
    np.testing.assert_allclose(np.asarray(fast.velocities), [[3.0, 0.0]])
    # a padding robot's velocity is not checked
    SegmentState.create([[0.0, 0.0], [3.0, 0.0]], [[5.0, 0.0], [3.0, 0.0]], velocities=[[0.0, 0.0], [9.0, 0.0]],
                        robot_mask=[True, False])


# ------------------------------------------------------------------ capacity buckets


def test_capacity_buckets():
    assert [segment.robot_capacity(n) for n in (1, 4, 5, 8, 9, 15, 16, 17, 40)] == [4, 4, 8, 8, 16, 16, 16, 32, 64]
    assert [segment.human_capacity(m) for m in (0, 1, 16, 17, 40, 48, 49)] == [16, 16, 16, 32, 48, 48, 64]


def test_pad_state_masks_the_new_slots_and_keeps_the_real_ones():
    state = SegmentState.create([[0.0, 0.0], [3.0, 1.0], [-2.0, 4.0]], [[5.0, 0.0], [-5.0, 1.0], [0.0, -4.0]],
                                humans=np.ones((5, H, 2)), velocities=[[0.5, 0.0], [0.0, 0.5], [0.0, 0.0]])
    padded = segment.pad_state(state)
    assert padded.positions.shape == (4, 2) and padded.humans.shape == (16, H, 2) and padded.human_mask.shape == (16, H)
    assert np.asarray(padded.robot_mask).tolist() == [True, True, True, False]
    assert not np.asarray(padded.human_mask)[5:].any() and np.asarray(padded.human_mask)[:5].all()
    for field in ("positions", "velocities", "goals"):
        np.testing.assert_array_equal(np.asarray(getattr(padded, field))[:3], np.asarray(getattr(state, field)))
    np.testing.assert_array_equal(np.asarray(padded.humans)[:5], 1.0)
    assert segment.pad_state(state, robots=3, humans=5).positions.shape == (3, 2)  # already full: unchanged
    with pytest.raises(InputError, match="robots: capacity 2 is smaller than the state's 3 robot slots"):
        segment.pad_state(state, robots=2)
    with pytest.raises(InputError, match="humans: capacity 4 is smaller"):
        segment.pad_state(state, humans=4)


def test_counts_within_a_bucket_compile_nothing_new(tiny_planner):
    # 5-8 robots with 0-16 humans all run on the (8 robots, 16 humans) programs
    progs = segment._programs(tiny_planner.graphdef, tiny_planner.config, segment._search_config(CONFIG), None)
    fns = (progs.init, progs.step, progs.done, progs.finish)
    segment.warm_up(_crowded(50, n=6), tiny_planner, config=CONFIG)
    sizes = [f._cache_size() for f in fns]
    for i, (n, m) in enumerate([(5, 0), (7, 16), (8, 9)]):
        state = _crowded(51 + i, n=n)
        state = state.replace(humans=jnp.zeros((m, H, 2)), human_mask=jnp.ones((m, H), bool))
        plan = plan_segment(state, tiny_planner, key=jax.random.PRNGKey(i), config=CONFIG)
        assert plan.paths.shape == (n, H, 2)
    assert [f._cache_size() for f in fns] == sizes


def test_a_new_shape_compiles_once_even_if_its_first_plan_needs_no_expansion(tiny_planner):
    # 3 robots unpadded: a shape no other test plans. The first plan is conflict-free (root only),
    # yet it leaves the search step compiled, so the next plan, which expands, compiles nothing
    progs = segment._programs(tiny_planner.graphdef, tiny_planner.config, segment._search_config(CONFIG), None)
    fns = (progs.init, progs.step, progs.done, progs.finish)
    apart = SegmentState.create([[-8.0, -8.0], [8.0, 8.0], [8.0, -8.0]], [[-7.0, -8.0], [8.0, 7.0], [7.0, -8.0]],
                                humans=np.full((3, H, 2), 9.0))
    first = plan_segment(apart, tiny_planner, key=jax.random.PRNGKey(0), config=CONFIG, pad=False)
    assert int(first.expansions) == 0
    sizes = [f._cache_size() for f in fns]
    crowded = plan_segment(_crowded(60, n=3), tiny_planner, key=jax.random.PRNGKey(1), config=CONFIG, pad=False)
    assert int(crowded.expansions) >= 1
    assert [f._cache_size() for f in fns] == sizes


def test_allow_start_collisions_and_padding_robots():
    s = SegmentState.create([[0.0, 0.0], [0.2, 0.0]], [[5.0, 0.0], [-5.0, 0.0]], allow_start_collisions=True)
    assert s.positions.shape == (2, 2)
    # a padding robot may sit anywhere (even in an obstacle or on another robot)
    p = SegmentState.create([[0.0, 0.0], [-5.0, 0.0]], [[5.0, 3.0], [-5.0, 0.0]], map="simple", robot_mask=[True, False])
    assert np.asarray(p.robot_mask).tolist() == [True, False]


def test_plan_segment_rejects_bad_state_and_config(tiny_planner):
    short = SegmentState.create([[0.0, 0.0]], [[5.0, 0.0]], horizon=16)
    with pytest.raises(InputError, match=r"state.humans: horizon 16 differs from the planner's H = 32"):
        plan_segment(short, tiny_planner, config=CONFIG)
    with pytest.raises(InputError, match="state: expected a SegmentState"):
        plan_segment({"positions": [[0, 0]]}, tiny_planner, config=CONFIG)
    with pytest.raises(ConfigError, match="config: expected a PlanConfig"):
        plan_segment(short, tiny_planner, config=CBSConfig())
    with pytest.raises(ConfigError, match="PlanConfig.cbs"):
        PlanConfig(cbs=SAMPLER)


# ------------------------------------------------------------------ drivers (tiny random model)


def test_conflict_free_input_returns_root_paths_and_statuses(tiny_planner):
    # robots 0, 3-5 move, robot 1 is within the goal tolerance, robot 2 is padding; all far apart
    # (N = 6, M = 3 like every tiny-model test here, so the module compiles one set of programs)
    starts = [[-8.0, -8.0], [8.0, 8.0], [0.0, 8.0], [8.0, -8.0], [-8.0, 8.0], [0.0, -8.0]]
    goals = [[-4.0, -8.0], [8.1, 8.0], [0.0, 0.0], [8.0, -4.0], [-8.0, 4.0], [0.0, -4.0]]
    humans = np.broadcast_to(np.array([[-3.0, 0.0], [0.0, 0.0], [3.0, 0.0]])[:, None], (3, H, 2))  # standing
    state = SegmentState.create(starts, goals, humans=humans, robot_mask=[True, True, False, True, True, True])
    key = jax.random.PRNGKey(3)
    plan, tree = plan_segment(state, tiny_planner, key=key, config=CONFIG, return_tree=True)
    query, scene = state_inputs(state, SAMPLER.constraint_slots)
    gen = compiled_generate(tiny_planner.graphdef, tiny_planner.config, SAMPLER, WORLD)
    root_key = jax.random.fold_in(key, 0)
    root = gen(tiny_planner.params, root_key, query, scene)
    # robots of the untrained model without a feasible sample are redrawn (CBSConfig.rescue_rounds)
    root = rescue_infeasible(gen, tiny_planner.params, root_key, query, scene, root, CONFIG.cbs.rescue_rounds, WORLD)
    assert int(plan.expansions) == 0 and bool(plan.solved) and int(plan.best_node) == 0
    assert int(tree.n_used) == 1 and int(tree.solution) == 0
    np.testing.assert_allclose(np.asarray(plan.paths), np.asarray(root.path), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(plan.urgency), np.asarray(root.chosen_urgency))
    status = np.asarray(plan.status)
    assert status[1] == STATUS_AT_GOAL and status[2] == STATUS_INACTIVE
    np.testing.assert_array_equal(np.asarray(plan.paths[1]), np.tile([[8.0, 8.0]], (H, 1)))
    np.testing.assert_array_equal(np.asarray(plan.paths[2]), np.tile([[0.0, 8.0]], (H, 1)))


def test_search_is_bounded_and_fallback_is_safe(tiny_planner):
    state = _crowded(0)
    plan, tree = plan_segment(state, tiny_planner, key=jax.random.PRNGKey(0), config=CONFIG, return_tree=True)
    assert int(plan.expansions) > 0, "the crowded scene should need the search"
    assert int(plan.expansions) <= CONFIG.cbs.max_expansions and int(tree.n_used) <= CONFIG.cbs.node_capacity
    status = np.asarray(plan.status)
    assert set(status.tolist()) <= set(STATUS_NAMES)
    assert np.all(np.isfinite(np.asarray(plan.paths)))
    start = np.asarray(state.positions)
    paths = np.asarray(plan.paths)
    np.testing.assert_allclose(paths[:, 0], start, atol=1e-5)
    held = status == STATUS_HOLDING
    np.testing.assert_allclose(paths[held], np.broadcast_to(start[held, None], paths[held].shape), atol=0)
    assert bool(plan.solved) == (int(plan.search_conflicts) == 0) == (not held.any())
    assert int(plan.remaining_conflicts) == 0  # valid starts: holding always separates the robots
    assert _min_pair_distance(paths) >= WORLD.robot_robot_distance


def test_drivers_agree(tiny_planner, compiled_single):
    # also the padding check: the Python driver plans the state padded to its buckets (8 robots,
    # 16 humans) and crops, the compiled one plans the caller's 6 robots and 3 humans as given
    state = _crowded(1)
    key = jax.random.PRNGKey(7)
    py = plan_segment(state, tiny_planner, key=key, config=CONFIG)
    co = compiled_single(tiny_planner.params, key, state)
    assert py.paths.shape == co.paths.shape == (6, H, 2) and py.status.shape == (6,)
    assert int(py.expansions) > 0
    for name in ("expansions", "status", "urgency", "solved", "remaining_conflicts", "search_conflicts", "best_node"):
        np.testing.assert_array_equal(np.asarray(getattr(py, name)), np.asarray(getattr(co, name)), err_msg=name)
    np.testing.assert_allclose(np.asarray(py.paths), np.asarray(co.paths), atol=1e-5)


def test_vmap_over_states_matches_single_calls(tiny_planner, compiled_single):
    states = [_crowded(seed) for seed in range(8)]
    keys = jax.random.split(jax.random.PRNGKey(11), 8)
    batch = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
    fn = _compiled(tiny_planner)
    many = jax.jit(jax.vmap(fn, in_axes=(None, 0, 0)))(tiny_planner.params, keys, batch)
    for b in range(8):
        one = compiled_single(tiny_planner.params, keys[b], states[b])
        assert int(many.expansions[b]) == int(one.expansions)
        np.testing.assert_array_equal(np.asarray(many.status[b]), np.asarray(one.status))
        # the untrained tiny model draws paths hundreds of metres long: compare relative to size
        np.testing.assert_allclose(np.asarray(many.paths[b]), np.asarray(one.paths), rtol=2e-6, atol=1e-4)


def test_no_retracing_across_calls(tiny_planner):
    # after one call of a shape (N = 6 robots, M = 3 humans), new states of that shape and a time
    # budget reuse every compiled program (the cache is per process: other modules may have
    # traced other shapes with an equal model and config, so only growth is checked)
    progs = segment._programs(tiny_planner.graphdef, tiny_planner.config, segment._search_config(CONFIG), None)
    plan_segment(_crowded(19), tiny_planner, key=jax.random.PRNGKey(99), config=CONFIG)
    sizes = [f._cache_size() for f in (progs.init, progs.step, progs.done, progs.finish)]
    for seed in range(3):
        plan_segment(_crowded(seed + 20), tiny_planner, key=jax.random.PRNGKey(seed), config=CONFIG)
    # a time budget does not change the compiled code either
    budget = PlanConfig(sampler=SAMPLER, cbs=CBSConfig(max_expansions=3, node_capacity=7, time_budget_s=60.0))
    plan_segment(_crowded(30), tiny_planner, key=jax.random.PRNGKey(9), config=budget)
    assert [f._cache_size() for f in (progs.init, progs.step, progs.done, progs.finish)] == sizes
    assert progs.step._cache_size() >= 1  # the search expanded, so the step program exists


def test_deterministic_under_a_key(tiny_planner):
    state = _crowded(2)
    a, ta = plan_segment(state, tiny_planner, key=jax.random.PRNGKey(5), config=CONFIG, return_tree=True)
    b, tb = plan_segment(state, tiny_planner, key=jax.random.PRNGKey(5), config=CONFIG, return_tree=True)
    c, tc = plan_segment(state, tiny_planner, key=jax.random.PRNGKey(6), config=CONFIG, return_tree=True)
    np.testing.assert_array_equal(np.asarray(a.paths), np.asarray(b.paths))
    np.testing.assert_array_equal(np.asarray(ta.paths), np.asarray(tb.paths))
    # this crowded scene ends with every robot holding whatever the key, so compare the root node
    assert not np.array_equal(np.asarray(ta.paths[0]), np.asarray(tc.paths[0]))


def test_time_budget_stops_before_expanding(tiny_planner):
    cfg = PlanConfig(sampler=SAMPLER, cbs=CBSConfig(max_expansions=3, node_capacity=7, time_budget_s=1e-9))
    plan = plan_segment(_crowded(0), tiny_planner, key=jax.random.PRNGKey(0), config=cfg)
    assert int(plan.expansions) == 0 and not bool(plan.solved)
    assert int(plan.remaining_conflicts) == 0 and (np.asarray(plan.status) == STATUS_HOLDING).any()


# ------------------------------------------------------------------ quality (bundled model)

QUALITY = PlanConfig(sampler=SamplerConfig(samples=8, steps=5), cbs=CBSConfig(max_expansions=12, node_capacity=25))


def test_head_on_swap_is_resolved(model_planner):
    state = SegmentState.create([[-3.0, 0.0], [3.0, 0.0]], [[3.0, 0.0], [-3.0, 0.0]])
    plan, tree = plan_segment(state, model_planner, key=jax.random.PRNGKey(0), config=QUALITY, return_tree=True)
    assert bool(plan.solved) and int(plan.remaining_conflicts) == 0
    assert int(plan.expansions) <= QUALITY.cbs.max_expansions
    assert _min_pair_distance(plan.paths) >= WORLD.robot_robot_distance
    np.testing.assert_allclose(np.asarray(plan.paths[:, 0]), np.asarray(state.positions), atol=1e-5)
    assert np.all(np.asarray(plan.status) == segment.STATUS_OK)


def test_constraints_are_honoured_by_the_replanned_robot(model_planner):
    """A sphere constraint at the point the unconstrained robot reaches at step t pushes the
    replanned robot (same compiled sampler the search uses) out of the sphere around t."""
    from mrrd_jax.sampler import compiled_generate, make_query, make_scene

    gen = compiled_generate(model_planner.graphdef, model_planner.config, QUALITY.sampler, QUALITY.world)
    key = jax.random.PRNGKey(0)
    free = gen(model_planner.params, key, make_query([[-3.0, 0.0]], [[3.0, 0.0]]), make_scene())
    t = 16
    p = np.asarray(free.path)[0, t]
    q = make_query([[-3.0, 0.0]], [[3.0, 0.0]], constraints=[[(p[0], p[1], t)]])
    out = gen(model_planner.params, key, q, make_scene())
    r, t0 = QUALITY.sampler.constraint_radius, QUALITY.sampler.constraint_half_window
    window = np.asarray(out.path)[0, t - t0 : t + t0 + 1]
    d = np.linalg.norm(window - p, axis=-1).min()
    assert d > 0.7 * r, d  # the unconstrained path passes through p (d = 0)


def test_adversarial_crossing_stops_within_bounds(model_planner):
    n = 15
    angle = 2 * np.pi * np.arange(n) / n
    starts = 5.0 * np.stack([np.cos(angle), np.sin(angle)], 1)
    cfg = PlanConfig(sampler=SAMPLER, cbs=CBSConfig(max_expansions=6, node_capacity=13))
    state = SegmentState.create(starts, -starts)
    plan, tree = plan_segment(state, model_planner, key=jax.random.PRNGKey(0), config=cfg, return_tree=True)
    assert int(plan.expansions) <= 6 and int(tree.n_used) <= 13
    assert plan.paths.shape == (n, H, 2) and np.all(np.isfinite(np.asarray(plan.paths)))
    assert set(np.asarray(plan.status).tolist()) <= set(STATUS_NAMES)
    assert int(plan.remaining_conflicts) == 0
    query = state_inputs(state, SAMPLER.constraint_slots)[0]
    assert int(find_conflicts(plan.paths, query, WORLD).count) == 0


def test_sequential_root_matches_parallel_root():
    """The no-parallelization ablation builds the same root (same keys) robot by robot."""
    from mrrd_jax.config import CBSConfig, ModelConfig, TrainedModelConfig, SamplerConfig
    from mrrd_jax.planner import planner_from_params
    from mrrd_jax.segment import PlanConfig, SegmentState, plan_segment
    from mrrd_jax.train import init_state

    tiny = TrainedModelConfig(model=ModelConfig(base_channels=8, channel_mults=(1, 2), context_dim=16, groups=4))
    planner = planner_from_params(tiny, init_state(tiny).params)
    cfg = PlanConfig(sampler=SamplerConfig(samples=2, steps=2), cbs=CBSConfig(max_expansions=0, node_capacity=4))
    state = SegmentState.create([[-3.0, 1.0], [3.0, -1.0], [0.0, 4.0]], [[3.0, 1.0], [-3.0, -1.0], [0.0, -4.0]])
    key = jax.random.PRNGKey(5)
    par = plan_segment(state, planner, key=key, config=cfg)
    seq = plan_segment(state, planner, key=key, config=cfg, sequential_root=True)
    np.testing.assert_allclose(np.asarray(par.paths), np.asarray(seq.paths), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(par.status), np.asarray(seq.status))


def test_warm_up_compiles_the_step_before_any_timed_call(tiny_planner):
    # a shape no other test of the suite plans (5 robots, unpadded): warm_up compiles init, done,
    # step and finish, so the first plan that expands compiles nothing inside its timed call
    progs = segment._programs(tiny_planner.graphdef, tiny_planner.config, segment._search_config(CONFIG), None)
    fns = (progs.init, progs.step, progs.done, progs.finish)
    before = [f._cache_size() for f in fns]
    seconds = segment.warm_up(_crowded(40, n=5), tiny_planner, config=CONFIG, pad=False)
    warmed = [f._cache_size() for f in fns]
    assert seconds > 0 and all(w == b + 1 for w, b in zip(warmed, before))
    plan = plan_segment(_crowded(41, n=5), tiny_planner, key=jax.random.PRNGKey(3), config=CONFIG, pad=False)
    assert int(plan.expansions) >= 1
    assert [f._cache_size() for f in fns] == warmed
