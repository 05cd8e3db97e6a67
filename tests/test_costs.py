"""Tests for mrrd_jax.costs: hand-computed guidance costs, finite gradients, jit/vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.costs import (
    CostParams,
    CostTerms,
    GuidanceWeights,
    constraint_cost,
    cost_terms,
    human_cost,
    obstacle_cost,
    safe_norm,
    total_cost,
)
from mrrd_jax.config import SamplerConfig, WorldConfig
from mrrd_jax.world.maps import get_map, make_map

ATOL = 1e-5
# the shape parameters the hand-computed values below assume (the paper's / reference code's)
HUMAN = dict(r_in=0.1, r_out=0.7)
OBSTACLE = dict(robot_radius=0.15, margin=0.02)
PARAMS = CostParams(constraint_radius=0.9, constraint_half_window=7, r_in=0.1, r_out=0.7, robot_radius=0.15,
                    obstacle_margin=0.02, kappa=1.0, top_m=3)
UNIT = GuidanceWeights(constraint=1.0, human=1.0, obstacle=1.0)


def _line_path(horizon=10):
    """(H, 2): waypoint u at (u, 0) m."""
    return jnp.stack([jnp.arange(horizon, dtype=jnp.float32), jnp.zeros(horizon)], axis=-1)


def _finite(tree):
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


# ------------------------------------------------------------------ constraint cost


def _one(path, centre, time, radius, half_window):
    return float(
        constraint_cost(path, jnp.asarray([centre], jnp.float32), jnp.asarray([time], jnp.int32),
                        jnp.asarray([True]), radius, half_window)
    )


def test_constraint_window_clipped_at_start_and_end():
    path = _line_path(10)
    # window [-2, 2] ∩ [0, 9] = {0, 1, 2}: distances 0, 1, 2 -> 2.5 + 1.5 + 0.5
    assert _one(path, (0.0, 0.0), 0, 2.5, 2) == pytest.approx(4.5, abs=ATOL)
    # window [7, 11] ∩ [0, 9] = {7, 8, 9}: distances 2, 1, 0
    assert _one(path, (9.0, 0.0), 9, 2.5, 2) == pytest.approx(4.5, abs=ATOL)
    # time beyond the horizon: window [9, 15] -> only u = 9 at distance 0
    assert _one(path, (9.0, 0.0), 12, 1.0, 3) == pytest.approx(1.0, abs=ATOL)
    # time far outside: nothing
    assert _one(path, (9.0, 0.0), 40, 1.0, 3) == 0.0


def test_constraint_window_excludes_steps_outside():
    path = _line_path(10)
    # t0 = 0: only u = 5 counts although the sphere (r = 5) covers most of the path
    assert _one(path, (5.0, 0.0), 5, 5.0, 0) == pytest.approx(5.0, abs=ATOL)
    # interior window {4, 5, 6}: distances 1, 0, 1 -> 0.5 + 1.5 + 0.5
    assert _one(path, (5.0, 0.0), 5, 1.5, 1) == pytest.approx(2.5, abs=ATOL)


def test_constraint_sum_mask_and_per_constraint_radius():
    path = _line_path(10)
    centres = jnp.asarray([[0.0, 0.0], [9.0, 0.0], [5.0, 0.0]])
    times = jnp.asarray([0, 9, 5], jnp.int32)
    mask = jnp.asarray([True, True, False])
    got = constraint_cost(path, centres, times, mask, 2.5, 2)
    assert float(got) == pytest.approx(9.0, abs=ATOL)  # masked third adds nothing
    radii = jnp.asarray([2.5, 1.5, 9.0])  # (C,): second -> u 7, 8, 9 at 2, 1, 0 -> 0 + 0.5 + 1.5
    got = constraint_cost(path, centres, times, mask, radii, 2)
    assert float(got) == pytest.approx(6.5, abs=ATOL)
    empty = constraint_cost(path, jnp.zeros((0, 2)), jnp.zeros((0,), jnp.int32), jnp.zeros((0,), bool), 0.9, 7)
    assert float(empty) == 0.0


def test_constraint_grad_finite_at_centre():
    path = _line_path(10)
    centres = jnp.asarray([[3.0, 0.0]])  # waypoint 3 sits exactly on the centre
    fn = lambda p: constraint_cost(p, centres, jnp.asarray([3]), jnp.asarray([True]), 0.9, 7)
    g = jax.grad(fn)(path)
    assert _finite(g)
    # waypoint 3 (d = 0): zero gradient; waypoints 4 (d = 1 > r) none; none elsewhere beyond r
    np.testing.assert_array_equal(g[3], [0.0, 0.0])
    assert float(jnp.abs(g).sum()) == 0.0
    # a waypoint inside the sphere is pushed outward (descending the cost moves away)
    g2 = jax.grad(fn)(path.at[3].set(jnp.asarray([3.5, 0.0])))
    assert float(g2[3, 0]) < 0.0


# ------------------------------------------------------------------ human cost


def _humans_at(points, horizon=1):
    """(M, H, 2) humans standing still at the given points."""
    pts = jnp.asarray(points, jnp.float32)
    return jnp.broadcast_to(pts[:, None, :], (pts.shape[0], horizon, 2))


def test_human_penalty_top_m_rank_weights():
    path = jnp.zeros((1, 2))
    # distances 0.4, 0.05, 0.65, 0.2, 0.6 (shuffled); P = 0.3, 0.6525, 0.05, 0.5, 0.1
    humans = _humans_at([[0.4, 0.0], [0.0, 0.05], [-0.65, 0.0], [0.0, -0.2], [0.6, 0.0]])
    mask = jnp.ones((5, 1), bool)
    got = float(human_cost(path, humans, mask, **HUMAN, top_m=3))
    assert got == pytest.approx(3 * 0.6525 + 2 * 0.5 + 1 * 0.3, abs=ATOL)
    # top_m = 1 keeps only the largest, weight 1
    assert float(human_cost(path, humans, mask, **HUMAN, top_m=1)) == pytest.approx(0.6525, abs=ATOL)
    # top_m = 5: weights 5..1 over all
    expected5 = 5 * 0.6525 + 4 * 0.5 + 3 * 0.3 + 2 * 0.1 + 1 * 0.05
    assert float(human_cost(path, humans, mask, **HUMAN, top_m=5)) == pytest.approx(expected5, abs=ATOL)


def test_human_masked_cost_nothing():
    path = jnp.zeros((1, 2))
    humans = _humans_at([[0.4, 0.0], [0.0, 0.05], [-0.65, 0.0], [0.0, -0.2], [0.6, 0.0]])
    mask = jnp.asarray([[True], [False], [True], [True], [True]])
    got = float(human_cost(path, humans, mask, **HUMAN, top_m=3))
    assert got == pytest.approx(3 * 0.5 + 2 * 0.3 + 1 * 0.1, abs=ATOL)
    assert float(human_cost(path, humans, jnp.zeros((5, 1), bool), **HUMAN, top_m=3)) == 0.0


def test_human_fewer_than_top_m_and_none():
    path = jnp.zeros((1, 2))
    two = _humans_at([[0.4, 0.0], [0.2, 0.0]])
    assert float(human_cost(path, two, jnp.ones((2, 1), bool), **HUMAN, top_m=3)) == pytest.approx(3 * 0.5 + 2 * 0.3, abs=ATOL)
    none = float(human_cost(path, jnp.zeros((0, 1, 2)), jnp.zeros((0, 1), bool), **HUMAN, top_m=3))
    assert none == 0.0
    far = _humans_at([[5.0, 0.0]])
    assert float(human_cost(path, far, jnp.ones((1, 1), bool), **HUMAN, top_m=3)) == 0.0


def test_human_cost_sums_over_steps_with_per_step_presence():
    path = jnp.zeros((3, 2))
    humans = _humans_at([[0.2, 0.0], [0.4, 0.0]], horizon=3)
    mask = jnp.asarray([[True, False, True], [True, True, False]])
    # step 0: both -> 3*0.5 + 2*0.3; step 1: only the far -> 3*0.3; step 2: only the near -> 3*0.5
    expected = (1.5 + 0.6) + 0.9 + 1.5
    assert float(human_cost(path, humans, mask, **HUMAN, top_m=3)) == pytest.approx(expected, abs=ATOL)


def test_human_grad_finite_at_zero_distance():
    path = jnp.zeros((2, 2))
    humans = _humans_at([[0.0, 0.0], [0.05, 0.0], [0.0, 0.0], [3.0, 0.0]], horizon=2)
    g = jax.grad(human_cost)(path, humans, jnp.ones((4, 2), bool), 0.1, 0.7, 3)
    assert _finite(g)
    g_h = jax.grad(human_cost, argnums=1)(path, humans, jnp.ones((4, 2), bool), 0.1, 0.7, 3)
    assert _finite(g_h)


# ------------------------------------------------------------------ obstacle cost


def test_obstacle_cost_values():
    m = get_map("simple")
    far = jnp.asarray([[0.0, 0.0], [0.0, 5.0], [-5.0, 1.2]])  # sdf 4.1, >4, 0.3: all beyond 0.17
    assert float(obstacle_cost(far, m, **OBSTACLE)) == 0.0
    path = jnp.asarray([[-5.0, 0.0], [-5.0, 1.0], [0.0, 0.0]])  # sdf -0.9, 0.1, 4.1
    expected = (0.02 + 0.15 + 0.9) + (0.02 + 0.15 - 0.1)
    assert float(obstacle_cost(path, m, **OBSTACLE)) == pytest.approx(expected, abs=ATOL)
    assert float(obstacle_cost(path, m, **OBSTACLE, kappa=2.0)) == pytest.approx(2 * expected, abs=ATOL)
    assert float(obstacle_cost(path, get_map("empty"), **OBSTACLE)) == 0.0


def test_obstacle_grad_finite_and_pushes_out():
    m = make_map(circles=[[0.0, 0.0, 1.0]], boxes=[[4.0, 0.0, 1.0, 1.0]])
    path = jnp.asarray([[0.0, 0.0], [0.5, 0.0], [4.0, 0.0], [5.0, 1.0]])  # centre, inside, box centre, corner
    g = jax.grad(obstacle_cost, argnums=0)(path, m, 0.15, 0.02)
    assert _finite(g)
    assert float(g[1, 0]) < 0.0  # descending moves the inside point outward (+x)


# ------------------------------------------------------------------ total cost


def _scene():
    path = _line_path(8) * 0.5 - jnp.asarray([5.0, 0.0])  # x from -5 to -1.5: crosses a circle of "simple"
    centres = jnp.asarray([[-4.0, 0.0], [0.0, 0.0]])
    times = jnp.asarray([2, 0], jnp.int32)
    cmask = jnp.asarray([True, False])
    humans = jnp.stack([path + jnp.asarray([0.0, 0.3]), path + jnp.asarray([0.0, -0.5]), path])
    hmask = jnp.ones((3, 8), bool)
    return dict(path=path, centres=centres, times=times, constraint_mask=cmask, humans=humans,
                human_mask=hmask, world_map=get_map("simple"))


def test_total_cost_is_weighted_sum_of_terms():
    s = _scene()
    path = s.pop("path")
    params = PARAMS
    terms = cost_terms(path, params=params, **s)
    assert isinstance(terms, CostTerms)
    assert all(float(t) > 0.0 for t in terms)
    expected_c = constraint_cost(path, s["centres"], s["times"], s["constraint_mask"], 0.9, 7)
    np.testing.assert_allclose(terms.constraint, expected_c, rtol=1e-6)
    w = GuidanceWeights(constraint=2.0, human=0.5, obstacle=3.0)
    got = total_cost(path, weights=w, params=params, **s)
    np.testing.assert_allclose(got, 2.0 * terms.constraint + 0.5 * terms.human + 3.0 * terms.obstacle, rtol=1e-6)
    unit = total_cost(path, weights=UNIT, params=params, **s)
    np.testing.assert_allclose(unit, sum(terms), rtol=1e-6)


def test_total_cost_grad_finite_with_degenerate_distances():
    s = _scene()
    path = s.pop("path")
    g = jax.grad(lambda p: total_cost(p, weights=UNIT, params=PARAMS, **s))(path)  # human 2 sits exactly on the path; waypoint 0 at circle centre
    assert g.shape == path.shape and _finite(g)
    assert float(jnp.abs(g).sum()) > 0.0


def test_total_cost_jit_and_vmap_over_paths_and_weights():
    s = _scene()
    path = s.pop("path")
    paths = jnp.stack([path, path + 1.0, path - 1.0])

    @jax.jit
    def batched(paths, w):
        return jax.vmap(jax.grad(lambda p: total_cost(p, weights=w, params=PARAMS, **s)))(paths)

    g = batched(paths, GuidanceWeights(1.0, 1.0, 1.0))
    assert g.shape == (3, 8, 2) and _finite(g)
    ws = GuidanceWeights(jnp.asarray([1.0, 0.0]), jnp.asarray([1.0, 0.0]), jnp.asarray([1.0, 0.0]))
    vals = jax.vmap(lambda w: total_cost(path, weights=w, params=PARAMS, **s))(ws)
    assert float(vals[1]) == 0.0 and float(vals[0]) > 0.0
    np.testing.assert_allclose(g[0], jax.grad(lambda p: total_cost(p, weights=UNIT, params=PARAMS, **s))(path), rtol=1e-5, atol=1e-6)


def test_safe_norm_reexported_and_safe():
    assert float(safe_norm(jnp.asarray([[3.0, 4.0]]))[0]) == pytest.approx(5.0)
    assert _finite(jax.grad(lambda x: safe_norm(x).sum())(jnp.zeros((3, 2))))


def test_human_cost_rejects_bad_top_m():
    with pytest.raises(ValueError, match="top_m must be >= 1"):
        human_cost(jnp.zeros((1, 2)), jnp.zeros((1, 1, 2)), jnp.ones((1, 1), bool), **HUMAN, top_m=0)


def test_cost_parameters_come_from_the_sampler_and_world_configs():
    sampler = SamplerConfig(obstacle_margin=0.3, constraint_half_window=5, weight_human=2.5, human_r_out=0.8)
    world = WorldConfig(robot_radius=0.2)
    p = CostParams.from_config(sampler, world)
    assert (p.obstacle_margin, p.constraint_half_window, p.r_out, p.robot_radius) == (0.3, 5, 0.8, 0.2)
    assert (p.constraint_radius, p.r_in, p.kappa, p.top_m) == (sampler.constraint_radius, sampler.human_r_in,
                                                                sampler.obstacle_kappa, sampler.human_top_m)
    w = GuidanceWeights.from_config(sampler)
    assert (w.constraint, w.human, w.obstacle) == (sampler.weight_constraint, 2.5, sampler.weight_obstacle)
    # the defaults the sampler runs with (no second set of defaults to disagree with)
    d = CostParams.from_config(SamplerConfig(), WorldConfig())
    assert (d.obstacle_margin, d.constraint_half_window) == (SamplerConfig().obstacle_margin,
                                                             SamplerConfig().constraint_half_window)


# ------------------------------------------------------------------ the batched form of the guidance loop


def _batched_case(n_humans: int, seed: int, world_map):
    """R = 24 paths near humans, obstacles and constraints, with absent humans and unused slots."""
    from mrrd_jax.costs import constraint_windows, prepare_scene

    keys = jax.random.split(jax.random.PRNGKey(seed), 6)
    r, h, c = 24, 12, 4
    paths = 2.0 * jax.random.normal(keys[0], (r, h, 2))
    humans = 2.0 * jax.random.normal(keys[1], (n_humans, h, 2))
    present = jax.random.uniform(keys[2], (n_humans, h)) < 0.7
    centres = 2.0 * jax.random.normal(keys[3], (r, c, 2))
    times = jax.random.randint(keys[4], (r, c), -3, h + 3)
    cmask = jax.random.uniform(keys[5], (r, c)) < 0.6
    scene = prepare_scene(humans, present, world_map)
    window = constraint_windows(times, cmask, h, PARAMS)
    return paths, humans, present, centres, times, cmask, scene, window


@pytest.mark.parametrize("n_humans", [0, 2, 7])
@pytest.mark.parametrize("map_name", ["empty", "spheres", "boxes"])
def test_batched_cost_equals_the_per_path_cost_and_its_gradient(n_humans, map_name):
    from mrrd_jax.costs import batched_cost_terms, batched_total_cost

    world_map = (make_map(circles=[[0.5, 0.0, 0.8]], boxes=[[-1.0, 1.0, 0.6, 0.4], [1.5, -1.5, 0.3, 0.9]])
                 if map_name == "boxes" else get_map(map_name))
    paths, humans, present, centres, times, cmask, scene, window = _batched_case(n_humans, n_humans + 3, world_map)
    weights = GuidanceWeights(constraint=1.0, human=3.0, obstacle=2.0)

    def reference(p, c, t, m):
        return total_cost(p, centres=c, times=t, constraint_mask=m, humans=humans, human_mask=present,
                          world_map=world_map, weights=weights, params=PARAMS)

    want = jax.vmap(reference)(paths, centres, times, cmask)
    got = batched_total_cost(paths, centres, window, scene, weights, PARAMS)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    terms = batched_cost_terms(paths, centres, window, scene, PARAMS)
    ref_terms = jax.vmap(lambda p, c, t, m: cost_terms(
        p, centres=c, times=t, constraint_mask=m, humans=humans, human_mask=present, world_map=world_map,
        params=PARAMS))(paths, centres, times, cmask)
    for name in CostTerms._fields:
        np.testing.assert_allclose(getattr(terms, name), getattr(ref_terms, name), rtol=1e-5, atol=1e-5)
    assert float(jnp.sum(want)) > 0.0  # some path is near something: the comparison is not of zeros
    grad_want = jax.vmap(jax.grad(reference))(paths, centres, times, cmask)
    grad_got = jax.grad(lambda p: jnp.sum(batched_total_cost(p, centres, window, scene, weights, PARAMS)))(paths)
    np.testing.assert_allclose(grad_got, grad_want, rtol=1e-5, atol=1e-5)
    assert float(jnp.max(jnp.abs(grad_want))) > 0.1


def test_prepared_scene_moves_absent_humans_and_empty_slots_out_of_reach():
    from mrrd_jax.costs import FAR, prepare_scene

    humans = jnp.zeros((2, 3, 2))
    present = jnp.array([[True, False, True], [False, False, False]])
    scene = prepare_scene(humans, present, get_map("simple"))
    assert np.all(np.asarray(scene.human_x)[~np.asarray(present)] == FAR)
    assert np.all(np.asarray(scene.human_x)[np.asarray(present)] == 0.0)
    assert int(np.sum(np.asarray(scene.circle_x) < FAR)) == 2  # the two circles of "simple"
    assert np.all(np.asarray(scene.box_half_w) == 0.0)


# ------------------------------------------------------------------ goal relief (SamplerConfig.goal_relief)


def test_goal_relieved_radius_shrinks_only_near_the_goal_and_never_below_its_floor():
    from mrrd_jax.costs import goal_relieved_radius, prepare_scene

    # three humans at 0.3 m, 0.45 m and 3 m from the goal (0, 0) of row 0, and one absent
    humans = np.array([[0.3, 0.0], [0.0, 0.45], [3.0, 0.0], [0.1, 0.0]], np.float32)[:, None, :].repeat(2, axis=1)
    present = np.array([[True, True], [True, True], [True, True], [False, False]])
    scene = prepare_scene(jnp.asarray(humans), jnp.asarray(present), get_map("empty"))
    goals = jnp.asarray([[0.0, 0.0], [10.0, 10.0]])
    r = np.asarray(goal_relieved_radius(scene, goals, r_out=0.7, floor=0.4))
    assert r.shape == (2, 4, 2)
    np.testing.assert_allclose(r[0, :, 0], [0.4, 0.45, 0.7, 0.7], atol=1e-5)  # floor, |h - g|, r_out, absent
    np.testing.assert_allclose(r[1], 0.7, atol=1e-6)  # a goal far from every human: no relief


def test_relieved_cost_with_the_full_radius_everywhere_is_the_plain_cost():
    from mrrd_jax.costs import batched_total_cost

    paths, humans, present, centres, times, cmask, scene, window = _batched_case(5, 11, get_map("empty"))
    weights = GuidanceWeights(constraint=1.0, human=3.0, obstacle=2.0)
    full = jnp.full((paths.shape[0], humans.shape[0], humans.shape[1]), PARAMS.r_out)
    plain = batched_total_cost(paths, centres, window, scene, weights, PARAMS)
    np.testing.assert_allclose(batched_total_cost(paths, centres, window, scene, weights, PARAMS, full), plain,
                               rtol=1e-6)
    smaller = batched_total_cost(paths, centres, window, scene, weights, PARAMS, full - 0.2)
    assert bool(jnp.all(smaller <= plain + 1e-6)) and float(jnp.sum(plain - smaller)) > 0.0


def test_goal_relief_is_validated():
    from mrrd_jax.config import ConfigError

    with pytest.raises(ConfigError, match="goal_relief"):
        SamplerConfig(goal_relief=-0.1)
    with pytest.raises(ConfigError, match="goal_relief"):
        SamplerConfig(goal_relief=True)
    assert SamplerConfig().goal_relief == 0.1  # on by default, at the safety layer's clearance (0.45 + 0.1 m)
    assert SamplerConfig(goal_relief=0.0).goal_relief == 0.0  # relief down to the collision distance itself
