"""Constraint tree mechanics (mrrd_jax.cbs) with a cheap, deterministic stand-in sampler.

The stand-in replaces the diffusion model: robot r walks straight to its goal at SPEED m/s and,
for every sphere constraint it holds, bulges sideways by ``detour`` m (a sine bump, zero at both
ends). With detour 0 it ignores constraints, so the search can never resolve a conflict: that
exercises the bounds, dropped children and the holding fallback. Everything is hand-checkable.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrrd_jax.cbs import (
    NO_NODE,
    best_node,
    cbs_step,
    find_conflicts,
    hold_conflicting,
    make_root,
    priority,
)
from mrrd_jax.config import CBSConfig, ConfigError, WorldConfig
from mrrd_jax.sampler import SampleBatch, SceneInputs, make_query
from mrrd_jax.world.maps import get_map

H = 32
SPEED = 2.0  # m/s
WORLD = WorldConfig()


def straight_generate(detour: float):
    """generate(params, key, query, scene) -> SampleBatch with one straight sample per robot."""

    def generate(params, key, query, scene):
        n = query.start.shape[0]
        d = query.goal - query.start
        dist = jnp.linalg.norm(d, axis=-1, keepdims=True)
        unit = d / jnp.maximum(dist, 1e-9)
        travel = jnp.minimum(SPEED * WORLD.dt * jnp.arange(H)[None, :, None], dist[:, None, :])  # (N, H, 1)
        perp = jnp.stack([-unit[:, 1], unit[:, 0]], axis=-1)
        bump = jnp.sin(jnp.pi * jnp.arange(H) / (H - 1))[None, :, None]
        count = jnp.sum(query.c_mask, axis=1)[:, None, None]
        path = query.start[:, None, :] + unit[:, None, :] * travel + detour * count * perp[:, None, :] * bump
        at_goal = dist[:, 0] < WORLD.goal_tolerance
        hold = jnp.broadcast_to(query.start[:, None, :], path.shape)
        path = jnp.where((at_goal | ~query.active)[:, None, None], hold, path)
        ones = jnp.ones((n, 1), bool)
        known = dict(
            paths=path[:, None], urgency=jnp.full((n, 1), 40, jnp.int32), human_collision=~ones,
            obstacle_collision=~ones, constraint_violation=jnp.zeros((n, 1)), feasible=ones,
            choice=jnp.zeros((n,), jnp.int32), path=path, chosen_urgency=jnp.full((n,), 40, jnp.int32),
            any_feasible=ones[:, 0], at_goal=at_goal,
        )
        # per-sample diagnostics the search does not read (e.g. out_of_bounds): all False
        fields = {f.name: known.get(f.name, ~ones) for f in dataclasses.fields(SampleBatch)}
        return SampleBatch(**fields)

    return generate


def _scene():
    return SceneInputs(humans=jnp.zeros((0, H, 2)), human_mask=jnp.zeros((0, H), bool), world_map=get_map("empty"))


def _search(starts, goals, detour, capacity=16, max_expansions=8, slots=4):
    """Run root + steps with the stand-in sampler; returns (tree after root, final tree, query)."""
    gen = straight_generate(detour)
    query = make_query(starts, goals, slots=slots)
    scene = _scene()
    key = jax.random.PRNGKey(0)
    root = jax.jit(functools.partial(make_root, gen, capacity=capacity, world=WORLD))(None, key, query, scene)
    step = jax.jit(functools.partial(cbs_step, generate=gen, world=WORLD))
    tree = root
    while not bool(tree.done) and int(tree.expansions) < max_expansions:
        tree = step(tree, None, key, query, scene)
    return root, tree, query


SWAP = ([[-3.0, 0.0], [3.0, 0.0]], [[3.0, 0.0], [-3.0, 0.0]])


def test_root_is_node_zero_and_records_first_conflict():
    root, _, query = _search(*SWAP, detour=1.0)
    assert int(root.n_used) == 1 and bool(root.used[0]) and not bool(root.used[1:].any())
    assert int(root.collisions[0]) == 1 and bool(root.open[0]) and not bool(root.done)
    assert int(root.conf_i[0]) == 0 and int(root.conf_j[0]) == 1
    # both walk 0.2 m per step towards each other: 6 - 0.4 k < 0.30 m from k = 14.25 steps; the first
    # colliding sub-step is k = 14.4, rounded down to waypoint 14, where the robots are at -+0.2 m
    assert int(root.conf_step[0]) == 14
    np.testing.assert_allclose(np.asarray(root.conf_pos_i[0]), [-0.2, 0.0], atol=1e-5)
    np.testing.assert_allclose(np.asarray(root.conf_pos_j[0]), [0.2, 0.0], atol=1e-5)
    assert int(root.parent[0]) == NO_NODE and int(root.solution) == NO_NODE


def test_head_on_swap_children_and_constraints():
    root, tree, _ = _search(*SWAP, detour=1.0)
    assert bool(tree.done) and int(tree.expansions) == 1 and int(tree.n_used) == 3
    # child A (slot 1): robot 0 constrained at robot 1's waypoint, child B (slot 2): robot 1 at robot 0's
    for slot, robot, other_pos in ((1, 0, [0.2, 0.0]), (2, 1, [-0.2, 0.0])):
        assert int(tree.parent[slot]) == 0 and int(tree.depth[slot]) == 1
        mask = np.asarray(tree.c_mask[slot])
        assert mask[robot].tolist() == [True, False, False, False] and not mask[1 - robot].any()
        np.testing.assert_allclose(np.asarray(tree.c_centres[slot, robot, 0]), other_pos, atol=1e-5)
        assert int(tree.c_times[slot, robot, 0]) == 14
        # only the constrained robot was replanned
        np.testing.assert_array_equal(np.asarray(tree.paths[slot, 1 - robot]), np.asarray(root.paths[0, 1 - robot]))
        assert not np.allclose(np.asarray(tree.paths[slot, robot]), np.asarray(root.paths[0, robot]))
    # both children are conflict-free: the lower slot wins the tie and is the solution
    assert tree.collisions[:3].tolist() == [1, 0, 0]
    assert int(tree.solution) == 1 and int(best_node(tree)) == 1
    assert tree.open[:3].tolist() == [False, False, True]


def test_conflict_free_root_is_solution_without_expansion():
    root, tree, _ = _search([[-8.0, -8.0], [8.0, 8.0]], [[-4.0, -8.0], [4.0, 8.0]], detour=1.0)
    assert bool(root.done) and int(root.solution) == 0 and int(root.expansions) == 0
    assert int(tree.expansions) == 0


def test_unresolvable_search_stops_at_max_expansions():
    _, tree, _ = _search(*SWAP, detour=0.0, capacity=64, max_expansions=5, slots=8)
    assert int(tree.expansions) == 5 and not bool(tree.done) and int(tree.solution) == NO_NODE
    assert int(tree.n_used) == 11  # root + 2 children per expansion
    assert np.all(np.asarray(tree.collisions[:11]) == 1)


def test_full_pool_drops_children_and_exhausts():
    _, tree, _ = _search(*SWAP, detour=0.0, capacity=3, max_expansions=50, slots=8)
    # root fills slot 0, its children slots 1-2; expanding them drops every child; then nothing is open
    assert int(tree.n_used) == 3 and bool(tree.used.all())
    assert int(tree.expansions) == 3 and bool(tree.done) and int(tree.solution) == NO_NODE
    assert not bool(tree.open.any())


def test_full_constraint_slots_drop_children():
    _, tree, _ = _search(*SWAP, detour=0.0, capacity=64, max_expansions=50, slots=1)
    used = np.asarray(tree.used)
    assert np.all(np.asarray(tree.c_mask)[used].sum(axis=-1) <= 1)
    # root -> 2 children with one constraint each; their children would need a second slot for the
    # same robot: only the other robot's child survives, once; then every child is dropped
    assert int(tree.n_used) == 5 and bool(tree.done) and int(tree.solution) == NO_NODE
    assert int(tree.expansions) == 5


def test_fallback_holds_conflicting_robots():
    _, tree, query = _search(*SWAP, detour=0.0, capacity=8, max_expansions=2)
    paths, hold = hold_conflicting(tree.paths[best_node(tree)], query, WORLD)
    assert hold.tolist() == [True, True]
    np.testing.assert_array_equal(np.asarray(paths[0]), np.tile([[-3.0, 0.0]], (H, 1)))
    assert int(find_conflicts(paths, query, WORLD).count) == 0


def test_fallback_reaches_fixed_point():
    # robots 0 and 1 collide head-on; robot 2 crosses robot 0's START late (after robot 0 has left
    # in the plan), so it only conflicts once robot 0 holds there: it must be held as well.
    t = jnp.arange(H)[:, None] * WORLD.dt
    p0 = jnp.array([-3.0, 0.0]) + t * jnp.array([2.0, 0.0])
    p1 = jnp.array([3.0, 0.0]) - t * jnp.array([2.0, 0.0])
    p2 = jnp.array([-3.0, -3.0]) + t * jnp.array([0.0, 2.0])  # at (-3, 0) at step 15
    paths = jnp.stack([p0, p1, p2])
    query = make_query(paths[:, 0], paths[:, -1])
    assert find_conflicts(paths, query, WORLD).pair_colliding[2].tolist() == [False, False, False]
    held_paths, hold = hold_conflicting(paths, query, WORLD)
    assert hold.tolist() == [True, True, True]
    assert int(find_conflicts(held_paths, query, WORLD).count) == 0


def test_priority_fewest_collisions_then_infeasible_then_index():
    root, _, _ = _search(*SWAP, detour=1.0, capacity=5)
    tree = root.replace(
        collisions=jnp.array([3, 1, 1, 1, 0], jnp.int32),
        n_infeasible=jnp.array([0, 1, 0, 0, 0], jnp.int32),
        open=jnp.array([True, True, True, True, False]),
        used=jnp.ones((5,), bool),
    )
    assert int(jnp.argmin(priority(tree))) == 2  # slot 1 has an infeasible robot; 2 beats 3 by index
    assert int(best_node(tree)) == 4  # the fallback also considers closed nodes


def test_expansion_pops_the_open_node_with_fewest_collisions():
    # two open nodes with the same conflict: slot 0 claims 3 colliding pairs, slot 1 only 1
    root, _, query = _search(*SWAP, detour=1.0, max_expansions=0)
    assert int(root.n_used) == 1 and bool(root.open[0]) and int(root.conf_i[0]) >= 0
    two = jax.tree.map(lambda a: a.at[1].set(a[0]) if a.ndim and a.shape[0] == root.capacity else a, root)
    two = two.replace(collisions=two.collisions.at[0].set(3).at[1].set(1), n_used=jnp.asarray(2, jnp.int32))
    after = cbs_step(two, None, jax.random.PRNGKey(0), query, _scene(), generate=straight_generate(1.0), world=WORLD)
    children = np.arange(2, int(after.n_used))
    assert children.size >= 1
    np.testing.assert_array_equal(np.asarray(after.parent)[children], 1)
    assert not bool(after.open[1]) and bool(after.open[0])  # the popped parent is closed, the other stays open


def test_drivers_stop_when_the_search_is_done():
    # cbs_step has no cond guarding a finished tree: the search's `done` tells the drivers when to stop
    from mrrd_jax.cbs import make_cbs_search
    from mrrd_jax.config import PlanConfig
    from mrrd_jax.search import run_compiled

    gen = straight_generate(1.0)
    config = PlanConfig(cbs=CBSConfig(max_expansions=8, node_capacity=16, rescue_rounds=0))
    search = make_cbs_search(gen, config)
    query = make_query(*SWAP, slots=4)
    _, host_tree, _ = _search(*SWAP, detour=1.0)  # host loop: stops on tree.done
    assert bool(host_tree.done) and bool(search.done(host_tree))
    plan, tree = jax.jit(lambda key: run_compiled(search, None, key, query, _scene()))(jax.random.PRNGKey(0))
    assert int(tree.expansions) == int(host_tree.expansions) >= 1  # the while_loop did not step past done
    np.testing.assert_allclose(np.asarray(plan.paths), np.asarray(host_tree.paths[int(host_tree.solution)]), atol=1e-6)
    # the expansion bound also ends the search, solved or not
    capped = make_cbs_search(straight_generate(0.0), dataclasses.replace(config, cbs=CBSConfig(max_expansions=2)))
    _, unsolved = jax.jit(lambda key: run_compiled(capped, None, key, query, _scene()))(jax.random.PRNGKey(0))
    assert int(unsolved.expansions) == 2 and not bool(unsolved.done) and bool(capped.done(unsolved))


def test_cbs_config_validation():
    with pytest.raises(ConfigError, match="max_expansions"):
        CBSConfig(max_expansions=-1)
    with pytest.raises(ConfigError, match="node_capacity"):
        CBSConfig(node_capacity=0)
    with pytest.raises(ConfigError, match="time_budget_s"):
        CBSConfig(time_budget_s=0.0)


def _coin_generate(p_feasible: float):
    """Stand-in sampler whose per-robot feasibility is a coin flip of its key (path = key-tagged)."""
    base = straight_generate(0.0)

    def generate(params, key, query, scene):
        # rows independent, as the real sampler's: robot i's draw depends on fold_in(key, robot_id[i]) only
        batch = base(params, key, query, scene)
        robot_keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(query.robot_id)
        ok = jax.vmap(lambda k: jax.random.bernoulli(k, p_feasible))(robot_keys)
        tag = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, 1)))(robot_keys)[:, None, None]
        return batch.replace(any_feasible=ok, path=batch.path + tag)

    return generate


def test_rescue_redraws_only_robots_without_a_feasible_sample():
    from mrrd_jax.cbs import rescue_infeasible

    n = 12
    starts = np.stack([np.linspace(-8, 8, n), np.full(n, -3.0)], axis=1)
    goals = starts + np.array([0.0, 6.0])
    query = make_query(starts, goals)
    scene = _scene()
    gen = _coin_generate(0.5)
    key = jax.random.PRNGKey(7)  # 7 of 12 robots infeasible, 5 rescued in round 1
    first = gen(None, key, query, scene)
    assert not bool(jnp.all(first.any_feasible)), "the test needs some infeasible robots"
    same = rescue_infeasible(gen, None, key, query, scene, first, 0, WORLD)
    np.testing.assert_array_equal(np.asarray(same.path), np.asarray(first.path))
    out = rescue_infeasible(gen, None, key, query, scene, first, 1, WORLD)
    redraw = gen(None, jax.random.fold_in(key, 1), query, scene)
    took = ~np.asarray(first.any_feasible) & np.asarray(redraw.any_feasible)
    assert took.any()
    expect = np.where(took[:, None, None], np.asarray(redraw.path), np.asarray(first.path))
    np.testing.assert_allclose(np.asarray(out.path), expect)
    np.testing.assert_array_equal(np.asarray(out.any_feasible), np.asarray(first.any_feasible) | took)
    # more rounds never lose a feasible robot
    more = rescue_infeasible(gen, None, key, query, scene, first, 3, WORLD)
    assert np.all(np.asarray(more.any_feasible) >= np.asarray(out.any_feasible))
    # sampling only the needy robots, a few per call, draws exactly what the all-robot call drew
    for capacity in (1, 2, 5, None):
        for rounds in (1, 3):
            full = rescue_infeasible(gen, None, key, query, scene, first, rounds, WORLD)
            small = rescue_infeasible(gen, None, key, query, scene, first, rounds, WORLD, capacity)
            for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(small)):
                np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(rescue_infeasible(gen, None, key, query, scene, first, 1, WORLD, 1).path),
                               expect)


def test_rescue_samples_only_the_needy_robots():
    from mrrd_jax.cbs import rescue_infeasible

    n = 12
    starts = np.stack([np.linspace(-8, 8, n), np.full(n, -3.0)], axis=1)
    query, scene = make_query(starts, starts + np.array([0.0, 6.0])), _scene()
    gen = _coin_generate(0.5)
    key = jax.random.PRNGKey(7)  # 7 of 12 robots infeasible, 5 rescued in round 1
    first = gen(None, key, query, scene)
    calls = []

    def counting(params, key, rows, scene):
        calls.append(rows.start.shape[0])  # traced once per distinct call site
        return gen(params, key, rows, scene)

    rescue_infeasible(counting, None, key, query, scene, first, 2, WORLD, capacity=2)
    assert calls == [2]  # one compiled 2-robot call inside the loop, never an all-robot one


def test_rescue_rounds_validated():
    with pytest.raises(ConfigError, match="rescue_rounds"):
        CBSConfig(rescue_rounds=-1)
    with pytest.raises(ConfigError, match="rescue_capacity"):
        CBSConfig(rescue_capacity=0)


def test_by_speed_orders_equal_keys_by_total_urgency_only():
    """priority(by_speed=True) (SamplerConfig.parked_yield): among nodes with equal collisions and
    infeasible counts the one with the lower total urgency pops first; a lower key still wins over any
    urgency; without it ties go to the lowest slot."""
    root, _, _ = _search(*SWAP, detour=1.0, capacity=4)
    tree = root.replace(
        collisions=jnp.array([1, 1, 1, 0], jnp.int32), n_infeasible=jnp.zeros((4,), jnp.int32),
        urgency=jnp.array([[150, 40], [40, 40], [60, 60], [200, 200]], jnp.int32),
        open=jnp.array([True, True, True, False]), used=jnp.ones((4,), bool),
    )
    assert int(jnp.argmin(priority(tree))) == 0
    assert int(jnp.argmin(priority(tree, by_speed=True))) == 1
    tree = tree.replace(collisions=jnp.array([1, 2, 1, 0], jnp.int32))
    assert int(jnp.argmin(priority(tree, by_speed=True))) == 2  # fewer collisions beat the faster slot 1


def test_parked_yield_keeps_the_child_that_constrains_a_parked_robot():
    """Robot 0 walks through robot 1, parked on its goal: the child constraining robot 1 is dropped by
    default (a parked robot only holds) and kept with parked_yield, its sphere on robot 1."""
    starts, goals = [[-3.0, 0.0], [0.0, 0.0]], [[3.0, 0.0], [0.0, 0.0]]
    gen = straight_generate(1.0)
    query = make_query(starts, goals, slots=4)
    key = jax.random.PRNGKey(0)
    root = make_root(gen, None, key, query, _scene(), capacity=8, world=WORLD)
    assert int(root.collisions[0]) == 1 and int(root.conf_j[0]) == 1
    plain = cbs_step(root, None, key, query, _scene(), generate=gen, world=WORLD)
    yielding = cbs_step(root, None, key, query, _scene(), generate=gen, world=WORLD, parked_yield=True)
    assert int(plain.n_used) == 2 and int(yielding.n_used) == 3
    assert bool(yielding.c_mask[2, 1].any()) and not bool(yielding.c_mask[2, 0].any())
