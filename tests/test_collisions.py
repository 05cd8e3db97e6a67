"""Tests for mrrd_jax.collisions: sub-stepped checks, masks, earliest-conflict tie-breaking, jit/vmap."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.collisions import (
    Conflicts,
    densify,
    densify_mask,
    pairwise_min_distance,
    robot_human_collision,
    robot_human_min_distance,
    robot_obstacle_collision,
    robot_obstacle_min_clearance,
    robot_robot_conflicts,
)
from mrrd_jax.world.maps import NO_OBSTACLE_DISTANCE, get_map, make_map

ATOL = 1e-5


def _hold(point, horizon):
    """(H, 2) path standing still at point."""
    return jnp.broadcast_to(jnp.asarray(point, jnp.float32), (horizon, 2))


def _jump(before, after, at, horizon):
    """(H, 2) path at `before` for steps < at, at `after` from step `at` on."""
    steps = jnp.arange(horizon)[:, None]
    return jnp.where(steps < at, jnp.asarray(before, jnp.float32), jnp.asarray(after, jnp.float32))


# ------------------------------------------------------------------ densify


def test_densify_values_and_shapes():
    path = jnp.asarray([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    dense = densify(path, 5)
    assert dense.shape == (11, 2)
    np.testing.assert_allclose(dense[:6, 0], [0.0, 0.2, 0.4, 0.6, 0.8, 1.0], atol=ATOL)
    np.testing.assert_allclose(dense[5:, 1], [0.0, 0.4, 0.8, 1.2, 1.6, 2.0], atol=ATOL)
    np.testing.assert_array_equal(dense[::5], path)  # waypoints are kept exactly
    np.testing.assert_array_equal(densify(path, 1), path)
    assert densify(jnp.zeros((3, 4, 32, 2)), 5).shape == (3, 4, 156, 2)
    assert densify(jnp.zeros((1, 2)), 5).shape == (1, 2)
    with pytest.raises(ValueError, match="substeps must be a static int >= 1"):
        densify(path, 0)


def test_densify_mask_rule():
    mask = jnp.asarray([True, True, False, True])
    got = densify_mask(mask, 2)
    # k: 0 (w0) 1 (w0-w1) 2 (w1) 3 (w1-w2) 4 (w2) 5 (w2-w3) 6 (w3)
    np.testing.assert_array_equal(got, [True, True, True, False, False, False, True])
    assert densify_mask(jnp.ones((5, 32), bool), 5).shape == (5, 156)


# ------------------------------------------------------------------ robot - robot


def test_swap_within_one_step_caught_only_by_substeps():
    a = jnp.asarray([[-0.5, 0.0], [0.5, 0.0]])
    paths = jnp.stack([a, a[::-1]])  # they pass through each other between waypoints
    mask = jnp.ones(2, bool)
    coarse = robot_robot_conflicts(paths, mask, substeps=1)
    assert not bool(coarse.any) and int(coarse.count) == 0
    fine = robot_robot_conflicts(paths, mask, substeps=5)
    assert isinstance(fine, Conflicts)
    assert bool(fine.any) and int(fine.count) == 1
    assert (int(fine.first_i), int(fine.first_j), int(fine.first_step)) == (0, 1, 0)  # rounded down
    np.testing.assert_allclose(fine.pos_i, [-0.5, 0.0])
    np.testing.assert_allclose(fine.pos_j, [0.5, 0.0])
    np.testing.assert_array_equal(fine.pair_colliding, [[False, True], [True, False]])
    assert float(pairwise_min_distance(paths, mask, 5)[0, 1]) == pytest.approx(0.2, abs=ATOL)
    assert float(pairwise_min_distance(paths, mask, 1)[0, 1]) == pytest.approx(1.0, abs=ATOL)


def test_earliest_conflict_wins_over_lower_indices():
    h = 10
    paths = jnp.stack([
        _hold((-5.0, 0.0), h),
        _jump((-5.0, 3.0), (-5.0, 0.1), 5, h),  # pair (0, 1) from step 5
        _hold((5.0, 0.0), h),
        _jump((5.0, 3.0), (5.0, 0.2), 2, h),  # pair (2, 3) from step 2
    ])
    c = robot_robot_conflicts(paths, jnp.ones(4, bool))
    assert int(c.count) == 2
    assert (int(c.first_i), int(c.first_j), int(c.first_step)) == (2, 3, 2)
    np.testing.assert_allclose(c.pos_i, [5.0, 0.0])
    np.testing.assert_allclose(c.pos_j, [5.0, 0.2])
    expected = np.zeros((4, 4), bool)
    expected[0, 1] = expected[1, 0] = expected[2, 3] = expected[3, 2] = True
    np.testing.assert_array_equal(c.pair_colliding, expected)


def test_simultaneous_conflicts_break_ties_by_lowest_pair():
    h = 6
    paths = jnp.stack([
        _hold((-5.0, 0.0), h),
        _hold((5.0, 0.0), h),
        _jump((5.0, 3.0), (5.0, 0.1), 3, h),  # (1, 2) from step 3
        _jump((-5.0, 3.0), (-5.0, 0.1), 3, h),  # (0, 3) from step 3
    ])
    results = [robot_robot_conflicts(paths, jnp.ones(4, bool)) for _ in range(2)]
    for c in results:
        assert (int(c.first_i), int(c.first_j), int(c.first_step)) == (0, 3, 3)
        np.testing.assert_allclose(c.pos_j, [-5.0, 0.1])
    # mask robot 0 out: now (1, 2) is the first
    c = robot_robot_conflicts(paths, jnp.asarray([False, True, True, True]))
    assert (int(c.first_i), int(c.first_j), int(c.count)) == (1, 2, 1)
    assert not bool(c.pair_colliding[0].any())


def test_conflict_only_at_final_waypoint_has_valid_step():
    h = 4
    paths = jnp.stack([_hold((0.0, 0.0), h), _jump((0.0, 5.0), (0.0, 0.1), h - 1, h)])
    c = robot_robot_conflicts(paths, jnp.ones(2, bool), substeps=5)
    # the jump from y = 5 to 0.1 between steps 2 and 3 first gets within 0.3 m at the final waypoint
    assert bool(c.any) and int(c.first_step) == h - 1


def test_no_conflict_sentinels_and_masked_robots():
    h = 5
    paths = jnp.stack([_hold((0.0, 0.0), h), _hold((0.0, 0.0), h), _hold((3.0, 0.0), h)])
    c = robot_robot_conflicts(paths, jnp.asarray([True, False, True]))
    assert not bool(c.any) and int(c.count) == 0
    assert (int(c.first_i), int(c.first_j), int(c.first_step)) == (-1, -1, -1)
    np.testing.assert_array_equal(c.pos_i, [0.0, 0.0])
    assert not bool(c.pair_colliding.any())
    # the same robots unmasked collide (identical positions, d = 0)
    c2 = robot_robot_conflicts(paths, jnp.ones(3, bool))
    assert (int(c2.first_i), int(c2.first_j), int(c2.first_step), int(c2.count)) == (0, 1, 0, 1)
    # the threshold is strict: exactly threshold apart is not a conflict (0.5 is exact in float32)
    apart = jnp.stack([_hold((0.0, 0.0), h), _hold((0.5, 0.0), h)])
    assert not bool(robot_robot_conflicts(apart, jnp.ones(2, bool), threshold=0.5).any)
    assert bool(robot_robot_conflicts(apart, jnp.ones(2, bool), threshold=0.51).any)


def test_pairwise_min_distance_diagonal_and_masks():
    h = 3
    paths = jnp.stack([_hold((0.0, 0.0), h), _hold((3.0, 4.0), h), _hold((0.0, 1.0), h)])
    d = pairwise_min_distance(paths, jnp.asarray([True, True, False]))
    assert d.shape == (3, 3)
    assert np.all(np.isinf(np.diag(d)))
    assert float(d[0, 1]) == pytest.approx(5.0, abs=ATOL) and float(d[1, 0]) == pytest.approx(5.0, abs=ATOL)
    assert np.all(np.isinf(d[2])) and np.all(np.isinf(d[:, 2]))


def test_robot_robot_jit_and_vmap():
    a = jnp.asarray([[-0.5, 0.0], [0.5, 0.0]])
    swap = jnp.stack([a, a[::-1]])
    apart = jnp.stack([a, a + jnp.asarray([0.0, 2.0])])
    batch = jnp.stack([swap, apart, swap])
    fn = jax.jit(jax.vmap(functools.partial(robot_robot_conflicts, substeps=5)))
    c = fn(batch, jnp.ones((3, 2), bool))
    np.testing.assert_array_equal(c.any, [True, False, True])
    np.testing.assert_array_equal(c.first_i, [0, -1, 0])
    assert c.pair_colliding.shape == (3, 2, 2) and c.pos_i.shape == (3, 2)
    assert c.count.dtype == jnp.int32 and c.first_step.dtype == jnp.int32


# ------------------------------------------------------------------ robot - human


def test_human_crossing_between_steps_and_masks():
    robot = jnp.asarray([[-0.5, 0.0], [0.5, 0.0]])
    humans = robot[::-1][None]  # one human walking the other way
    mask = jnp.ones((1, 2), bool)
    assert not bool(robot_human_collision(robot, humans, mask, substeps=1))
    assert bool(robot_human_collision(robot, humans, mask, substeps=5))
    assert float(robot_human_min_distance(robot, humans, mask, 5)) == pytest.approx(0.2, abs=ATOL)
    # present only at step 0: the waypoint itself counts (1.0 m), the sub-steps do not
    half = jnp.asarray([[True, False]])
    assert float(robot_human_min_distance(robot, humans, half, 5)) == pytest.approx(1.0, abs=ATOL)
    assert not bool(robot_human_collision(robot, humans, half))
    nobody = jnp.zeros((1, 2), bool)
    assert np.isinf(float(robot_human_min_distance(robot, humans, nobody, 5)))
    assert not bool(robot_human_collision(robot, humans, nobody))


def test_human_threshold_and_nearest_of_many():
    h = 4
    robot = _hold((0.0, 0.0), h)
    humans = jnp.stack([_hold((0.0, 0.5), h), _hold((0.4, 0.0), h), _hold((3.0, 3.0), h)])
    mask = jnp.ones((3, h), bool)
    assert float(robot_human_min_distance(robot, humans, mask)) == pytest.approx(0.4, abs=ATOL)
    assert bool(robot_human_collision(robot, humans, mask))  # 0.4 < 0.45
    mask = mask.at[1].set(False)
    assert float(robot_human_min_distance(robot, humans, mask)) == pytest.approx(0.5, abs=ATOL)
    assert not bool(robot_human_collision(robot, humans, mask))
    assert robot_human_collision(robot, jnp.zeros((0, h, 2)), jnp.zeros((0, h), bool)).shape == ()


def test_robot_human_vmap_over_robots():
    h = 3
    robots = jnp.stack([_hold((0.0, 0.0), h), _hold((5.0, 0.0), h)])
    humans = jnp.stack([_hold((0.1, 0.0), h)])
    mask = jnp.ones((1, h), bool)
    hit = jax.jit(jax.vmap(robot_human_collision, in_axes=(0, None, None)))(robots, humans, mask)
    np.testing.assert_array_equal(hit, [True, False])


# ------------------------------------------------------------------ robot - obstacle


def test_obstacle_between_waypoints_caught_by_substeps():
    m = make_map(circles=[[0.0, 0.0, 0.1]])
    path = jnp.asarray([[-1.0, 0.0], [1.0, 0.0]])  # waypoints 0.9 m clear; dense points at +-0.2 are 0.1 m clear
    assert not bool(robot_obstacle_collision(path, m, substeps=1))
    assert bool(robot_obstacle_collision(path, m, substeps=5))
    assert float(robot_obstacle_min_clearance(path, m, substeps=5)) == pytest.approx(0.1, abs=ATOL)
    assert float(robot_obstacle_min_clearance(path, m, substeps=1)) == pytest.approx(0.9, abs=ATOL)


def test_obstacle_named_maps():
    spheres = get_map("spheres")
    inside = jnp.asarray([[8.0, -1.0], [8.0, -2.4]])  # ends 0.1 m from the (8,-3) r 0.5 circle's surface
    assert bool(robot_obstacle_collision(inside, spheres))
    clear = jnp.asarray([[0.0, 2.0], [1.0, 2.0]])
    assert not bool(robot_obstacle_collision(clear, spheres))
    empty_clearance = robot_obstacle_min_clearance(clear, get_map("empty"))
    assert float(empty_clearance) == NO_OBSTACLE_DISTANCE
    batch = jnp.stack([inside, clear])
    hit = jax.jit(jax.vmap(robot_obstacle_collision, in_axes=(0, None)))(batch, spheres)
    np.testing.assert_array_equal(hit, [True, False])


def test_growing_prediction_margin_counts_look_ahead():
    """A robot standing 1 m from a standing human: clear at growth 0; with a margin of 0.05 m per
    step the distance at the last of 12 steps is 1.0 - 11 * 0.05 = 0.45 m, and at 16 steps 0.25 m."""
    from mrrd_jax.collisions import robot_human_collision, robot_human_min_distance

    for h, expect in ((12, 0.45), (16, 0.25)):
        path = jnp.zeros((h, 2))
        humans = jnp.broadcast_to(jnp.asarray([1.0, 0.0]), (1, h, 2))
        mask = jnp.ones((1, h), bool)
        assert not bool(robot_human_collision(path, humans, mask, 0.45, 5))
        np.testing.assert_allclose(float(robot_human_min_distance(path, humans, mask, 5, 0.05)), expect, atol=1e-5)
    assert bool(robot_human_collision(path, humans, mask, 0.45, 5, growth=0.05))
