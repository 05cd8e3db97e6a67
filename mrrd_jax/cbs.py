"""Conflict-based search over sphere constraints (paper Alg. 2, "Multi-Robot Coordination").

The constraint tree is a fixed-capacity pytree, :class:`CBSTree`: K node slots, each holding
one joint plan (N robots x H waypoints), its per-robot sphere constraints (C slots per robot)
and its robot-robot collisions. Nodes are never freed: a slot is ``used`` once written and
``open`` until it is expanded (or accepted as the solution), so the best node ever found stays
available to the fallback. Everything here is pure jnp; :func:`make_cbs_search` packages it as a
:class:`mrrd_jax.search.Search` for the drivers of :mod:`mrrd_jax.segment`.

One search:

* :func:`make_root` -- ONE sampler call for all N robots, no constraints -> node 0.
* :func:`cbs_step` -- pop the open node with the fewest collisions, split its first conflict
  (robots i < j, waypoint t, positions pos_i, pos_j) into two children and replan both children
  in ONE 2-row sampler call:

  - child A adds <i, p = pos_j, t> and replans robot i under all of i's constraints;
  - child B adds <j, p = pos_i, t> and replans robot j under all of j's constraints.

  Choice of p: the sphere is centred on the OTHER robot's waypoint at the conflict time. A
  replanned robot that honours the sphere (radius r = SamplerConfig.constraint_radius, 0.9 m by
  default, > the 0.30 m collision distance) clears the other robot's unchanged path around t,
  whereas a sphere on the robot's own waypoint only says "be elsewhere" without saying where
  the danger is (and the midpoint lies within 0.15 m of both robots, i.e. pushes them less).

  Child order: A (robot i, the lower index) is written to the lower slot, then B; ties in the
  priority are broken by the lowest slot, so the search is deterministic.

  Dropped children: a child is not written when (a) its robot has no free constraint slot left
  (C = SamplerConfig.constraint_slots), (b) its robot cannot move (inactive padding or already
  within the goal tolerance: the sampler holds it, so replanning changes nothing; with
  SamplerConfig.parked_yield (on by default) a parked robot's child is kept, and the sampler steps it aside), or (c) the
  node pool is full (K = CBSConfig.node_capacity; ``1 + 2 * max_expansions`` slots never drop).
  The expansion still counts; the parent is closed either way.

* Goal test: after the root and after every expansion, the best open node is peeked; if it has
  zero collisions the search is ``done`` with that ``solution``; with no open node left it is
  ``done`` with ``solution = -1`` (exhausted). :func:`best_node` and :func:`hold_conflicting`
  implement the fallback for an unsolved search.

Priority (lower pops first): ``collisions * (N + 1) + n_infeasible``, i.e. fewest colliding robot
pairs first, then fewest planned robots whose every sample hit a human or an obstacle (with
SamplerConfig.parked_yield, on by default: then the lowest total urgency, i.e. the faster robots), then the
lowest slot index.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
from flax import struct

from mrrd_jax.collisions import Conflicts, robot_robot_conflicts
from mrrd_jax.config import PlanConfig, WorldConfig
from mrrd_jax.sampler import RobotQuery, SampleBatch, SceneInputs
from mrrd_jax.search import Search, SegmentPlan
from mrrd_jax.status import STATUS_AT_GOAL, STATUS_HOLDING, STATUS_INACTIVE, STATUS_NO_FEASIBLE, STATUS_OK
from mrrd_jax.status import at_goal as within_goal

NO_NODE = -1  # sentinel node index: no solution / no parent
_NOT_OPEN = jnp.iinfo(jnp.int32).max  # priority of a slot that cannot be popped

# generate(params, key, query (N rows), scene) -> SampleBatch (N rows): compiled_generate's output
GenerateFn = Callable[..., SampleBatch]


@struct.dataclass
class CBSTree:
    """Fixed-capacity constraint tree: K node slots, N robots, H waypoints, C constraint slots."""

    paths: jax.Array  # (K, N, H, 2) m, each node's joint plan
    urgency: jax.Array  # (K, N) int32 waypoints, urgency of each robot's chosen sample
    feasible: jax.Array  # (K, N) bool, the robot's chosen sample avoids humans and obstacles (held robots: True)
    c_centres: jax.Array  # (K, N, C, 2) m, sphere-constraint centres per node and robot
    c_times: jax.Array  # (K, N, C) int32, waypoint index of each constraint
    c_mask: jax.Array  # (K, N, C) bool, constraint slot in use
    collisions: jax.Array  # (K,) int32, colliding robot pairs of the node's plan
    n_infeasible: jax.Array  # (K,) int32, planned robots whose chosen sample is infeasible
    conf_i: jax.Array  # (K,) int32, lower robot of the node's first conflict; -1 if none
    conf_j: jax.Array  # (K,) int32, higher robot of the first conflict; -1 if none
    conf_step: jax.Array  # (K,) int32, waypoint index of the first conflict; -1 if none
    conf_pos_i: jax.Array  # (K, 2) m, robot conf_i's waypoint at conf_step
    conf_pos_j: jax.Array  # (K, 2) m, robot conf_j's waypoint at conf_step
    parent: jax.Array  # (K,) int32, parent slot; -1 for the root and unused slots
    depth: jax.Array  # (K,) int32, constraints added since the root (0 for the root)
    open: jax.Array  # (K,) bool, written and not yet expanded
    used: jax.Array  # (K,) bool, slot holds a node
    n_used: jax.Array  # () int32, slots written so far (nodes occupy slots 0 .. n_used-1)
    expansions: jax.Array  # () int32, nodes expanded so far
    done: jax.Array  # () bool, the search has stopped (solved or exhausted)
    solution: jax.Array  # () int32, slot of the conflict-free node popped; -1 if none

    @property
    def capacity(self) -> int:
        return self.collisions.shape[0]


def movable_robots(query: RobotQuery, world: WorldConfig) -> jax.Array:
    """(N,) bool: robots the sampler actually plans (active and not yet within the goal tolerance)."""
    return query.active & ~within_goal(query.start, query.goal, world.goal_tolerance)


def find_conflicts(paths: jax.Array, query: RobotQuery, world: WorldConfig) -> Conflicts:
    """Robot-robot conflicts of one joint plan (N, H, 2) with the world's threshold and sub-steps."""
    return robot_robot_conflicts(paths, query.active, world.robot_robot_distance, world.substeps)


def priority(tree: CBSTree, by_speed: bool = False) -> jax.Array:
    """(K,) pop order key; lower first, ties by slot (argmin picks the lowest index).

    int32 by default; with ``by_speed`` (SamplerConfig.parked_yield) float32, with each node's total
    urgency / (N * 1000 + 1) added: below 1, so it only orders nodes of equal key, the faster first.
    """
    n = tree.paths.shape[1]
    key = tree.collisions * (n + 1) + tree.n_infeasible
    if by_speed:
        tie = jnp.sum(tree.urgency, axis=1).astype(jnp.float32) / (n * 1000.0 + 1.0)
        return jnp.where(tree.open, key.astype(jnp.float32) + tie, jnp.float32(_NOT_OPEN))
    return jnp.where(tree.open, key, _NOT_OPEN)


def goal_test(tree: CBSTree, by_speed: bool = False) -> CBSTree:
    """Peek the best open node (:func:`priority`): stop with it if it is conflict-free, or stop if none is open."""
    best = jnp.argmin(priority(tree, by_speed)).astype(jnp.int32)
    any_open = jnp.any(tree.open)
    solved = any_open & (tree.collisions[best] == 0)
    return tree.replace(
        open=tree.open.at[best].set(jnp.where(solved, False, tree.open[best])),
        done=tree.done | solved | ~any_open,
        solution=jnp.where(solved & ~tree.done, best, tree.solution).astype(jnp.int32),
    )


def best_node(tree: CBSTree) -> jax.Array:
    """() int32: the solution if found, else the used node with the lowest priority key, open or closed."""
    n = tree.paths.shape[1]
    key = jnp.where(tree.used, tree.collisions * (n + 1) + tree.n_infeasible, _NOT_OPEN)
    return jnp.where(tree.solution >= 0, tree.solution, jnp.argmin(key)).astype(jnp.int32)


def _empty_tree(capacity: int, n: int, horizon: int, slots: int, dtype) -> CBSTree:
    k = capacity
    minus = jnp.full((k,), NO_NODE, jnp.int32)
    return CBSTree(
        paths=jnp.zeros((k, n, horizon, 2), dtype),
        urgency=jnp.zeros((k, n), jnp.int32),
        feasible=jnp.zeros((k, n), bool),
        c_centres=jnp.zeros((k, n, slots, 2), dtype),
        c_times=jnp.zeros((k, n, slots), jnp.int32),
        c_mask=jnp.zeros((k, n, slots), bool),
        collisions=jnp.zeros((k,), jnp.int32),
        n_infeasible=jnp.zeros((k,), jnp.int32),
        conf_i=minus, conf_j=minus, conf_step=minus,
        conf_pos_i=jnp.zeros((k, 2), dtype),
        conf_pos_j=jnp.zeros((k, 2), dtype),
        parent=minus,
        depth=jnp.zeros((k,), jnp.int32),
        open=jnp.zeros((k,), bool),
        used=jnp.zeros((k,), bool),
        n_used=jnp.zeros((), jnp.int32),
        expansions=jnp.zeros((), jnp.int32),
        done=jnp.zeros((), bool),
        solution=jnp.asarray(NO_NODE, jnp.int32),
    )


def _write_nodes(tree: CBSTree, slots: jax.Array, nodes: dict) -> CBSTree:
    """Write node fields (each with a leading axis L) into ``slots`` (L,); slot == K is dropped.

    ``mode="drop"`` is explicit: an out-of-range slot marks a child that must not be stored.
    """
    updates = {name: getattr(tree, name).at[slots].set(value, mode="drop") for name, value in nodes.items()}
    return tree.replace(**updates)


def _node_fields(paths, urgency, feasible, centres, times, mask, conf: Conflicts, movable, parent, depth) -> dict:
    """The per-node fields of one node (unbatched) as a dict of arrays."""
    return dict(
        paths=paths, urgency=urgency, feasible=feasible, c_centres=centres, c_times=times, c_mask=mask,
        collisions=conf.count, n_infeasible=jnp.sum(movable & ~feasible, dtype=jnp.int32),
        conf_i=conf.first_i, conf_j=conf.first_j, conf_step=conf.first_step,
        conf_pos_i=conf.pos_i, conf_pos_j=conf.pos_j, parent=parent, depth=depth,
        open=jnp.asarray(True), used=jnp.asarray(True),
    )


def make_root(
    generate: GenerateFn, params, key: jax.Array, query: RobotQuery, scene: SceneInputs,
    capacity: int, world: WorldConfig, rescue_rounds: int = 0, rescue_capacity: int | None = None,
) -> CBSTree:
    """Root node from ONE sampler call for all N robots (no constraints), then the goal test.

    key: the search key; the root samples with fold_in(key, 0), expansion e with fold_in(key, e + 1).
    query: N robots; its constraint slots (C) fix the tree's C and are ignored (the root is unconstrained).
    rescue_rounds, rescue_capacity: see :func:`rescue_infeasible` (0 rounds: none).
    """
    free = query.replace(c_mask=jnp.zeros_like(query.c_mask))
    root_key = jax.random.fold_in(key, 0)
    batch = generate(params, root_key, free, scene)
    batch = rescue_infeasible(generate, params, root_key, free, scene, batch, rescue_rounds, world, rescue_capacity)
    return root_from_batch(batch, query, capacity, world)


def rescue_infeasible(generate: GenerateFn, params, root_key: jax.Array, query: RobotQuery, scene: SceneInputs,
                      batch, rounds: int, world: WorldConfig, capacity: int | None = None):
    """Redraw the samples of robots with no feasible sample, up to ``rounds`` times.

    Round r draws, for each robot that is movable and still has no feasible sample at the start
    of the round, B fresh samples with the key ``fold_in(root_key, r + 1)``; the robot takes the
    new draw if it holds a feasible sample. Robots that had a feasible sample keep theirs, so
    the result only changes for robots that would otherwise execute their least-bad (colliding)
    sample or hold. A fresh draw of B samples is a cheaper way to B' = 2B samples for the few
    robots that need them (measured: 2-3 % of horizons).

    Only the needy robots are sampled: ``capacity`` of them per sampler call (None: all N, one
    call per round), gathered into a small query and scattered back, so a rescue costs
    ``capacity`` robots' samples instead of N's. The sampler's rows are independent (robot i's
    samples depend only on ``fold_in(key, robot_id[i])`` and its own inputs), so the draw of a
    robot is the same whichever robots share its call. The calls run in one ``lax.while_loop``
    that stops as soon as no needy robot is left, not under a ``lax.cond``: under ``vmap`` a
    cond becomes a select that always runs the redraw and broadcasts the closed-over weights
    to the batch, and a while_loop over all trials runs a call only while some trial needs it.
    """
    if rounds <= 0:
        return batch
    n = query.start.shape[0]
    cap = n if capacity is None else max(1, min(int(capacity), n))
    movable = movable_robots(query, world)

    def needy(b):
        return movable & ~b.any_feasible

    def cond(carry):
        r, _, pending = carry
        return (r < rounds) & jnp.any(pending)

    def redraw(carry):
        r, b, pending = carry
        # the first `cap` pending robots (stable order); slots past the pending count are not written
        order = jnp.argsort(~pending, stable=True)[:cap]
        valid = pending[order]
        rows = jax.tree.map(lambda a: a[order], query)
        alt = generate(params, jax.random.fold_in(root_key, r + 1), rows, scene)
        take = valid & alt.any_feasible
        target = jnp.where(take, order, n)  # n: dropped

        def scatter(old, new):
            return old.at[target].set(new, mode="drop")

        b = jax.tree.map(scatter, b, alt)
        pending = pending.at[jnp.where(valid, order, n)].set(False, mode="drop")
        round_over = ~jnp.any(pending)
        next_r = jnp.where(round_over, r + 1, r)
        pending = jnp.where(round_over, needy(b), pending)
        return next_r, b, pending

    init = (jnp.zeros((), jnp.int32), batch, needy(batch))
    return jax.lax.while_loop(cond, redraw, init)[1]


def root_from_batch(batch, query: RobotQuery, capacity: int, world: WorldConfig) -> CBSTree:
    """Root node from an already generated SampleBatch of all N robots (unconstrained).

    Split from :func:`make_root` so the sequential ablation can generate robot by robot
    (one compiled 1-robot call each, from Python) and build the same root.
    """
    n, slots = query.start.shape[0], query.c_mask.shape[1]
    free = query.replace(c_mask=jnp.zeros_like(query.c_mask))
    horizon = batch.path.shape[1]
    movable = movable_robots(query, world)
    feasible = batch.any_feasible | ~movable
    conf = find_conflicts(batch.path, query, world)
    tree = _empty_tree(capacity, n, horizon, slots, batch.path.dtype)
    fields = _node_fields(batch.path, batch.chosen_urgency, feasible, free.c_centres, free.c_times, free.c_mask,
                          conf, movable, jnp.asarray(NO_NODE, jnp.int32), jnp.asarray(0, jnp.int32))
    fields = jax.tree.map(lambda a: a[None], fields)
    tree = _write_nodes(tree, jnp.zeros((1,), jnp.int32), fields)
    return goal_test(tree.replace(n_used=jnp.asarray(1, jnp.int32)))


def _add_constraint(centres, times, mask, centre, t):
    """Put <centre, t> in the first free slot of one robot's constraints (C, 2), (C,), (C,).

    Returns (centres, times, mask, ok); ok is False (nothing written) when every slot is taken.
    """
    ok = ~jnp.all(mask)
    slot = jnp.argmin(mask)  # first False
    sel = (jnp.arange(mask.shape[0]) == slot) & ok
    return (
        jnp.where(sel[:, None], centre[None, :], centres),
        jnp.where(sel, t, times),
        mask | sel,
        ok,
    )


def _expand(tree: CBSTree, generate: GenerateFn, params, key, query: RobotQuery, scene: SceneInputs,
            world: WorldConfig, parked_yield: bool = False) -> CBSTree:
    parent = jnp.argmin(priority(tree, parked_yield)).astype(jnp.int32)
    i, j, t = tree.conf_i[parent], tree.conf_j[parent], tree.conf_step[parent]
    robots = jnp.stack([i, j])  # (2,) child A replans i, child B replans j
    centres_new = jnp.stack([tree.conf_pos_j[parent], tree.conf_pos_i[parent]])  # (2, 2): the other robot's waypoint

    par_c, par_t, par_m = tree.c_centres[parent], tree.c_times[parent], tree.c_mask[parent]  # (N, C, ...)
    rows_c, rows_t, rows_m, has_slot = jax.vmap(_add_constraint, in_axes=(0, 0, 0, 0, None))(
        par_c[robots], par_t[robots], par_m[robots], centres_new, t)

    rows = jax.tree.map(lambda a: a[robots], query)
    rows = rows.replace(c_centres=rows_c, c_times=rows_t, c_mask=rows_m)
    batch = generate(params, jax.random.fold_in(key, tree.expansions + 1), rows, scene)  # ONE call, 2 rows

    movable = movable_robots(query, world)
    row_feasible = batch.any_feasible | ~movable[robots]

    def child(r, path, urg, feas, cen, tim, msk):
        paths = tree.paths[parent].at[r].set(path)
        conf = find_conflicts(paths, query, world)
        return _node_fields(
            paths, tree.urgency[parent].at[r].set(urg), tree.feasible[parent].at[r].set(feas),
            par_c.at[r].set(cen), par_t.at[r].set(tim), par_m.at[r].set(msk),
            conf, movable, parent, tree.depth[parent] + 1,
        )

    children = jax.vmap(child)(robots, batch.path, batch.chosen_urgency, row_feasible, rows_c, rows_t, rows_m)

    k = tree.capacity
    valid = has_slot & (query.active[robots] if parked_yield else movable[robots])  # a parked robot may yield
    target = tree.n_used + jnp.cumsum(valid) - 1
    kept = valid & (target < k)
    slots = jnp.where(kept, target, k).astype(jnp.int32)  # k: dropped
    tree = tree.replace(open=tree.open.at[parent].set(False))
    tree = _write_nodes(tree, slots, children)
    tree = tree.replace(
        n_used=tree.n_used + jnp.sum(kept, dtype=jnp.int32),
        expansions=tree.expansions + 1,
    )
    return goal_test(tree, parked_yield)


def cbs_step(
    tree: CBSTree, params, key: jax.Array, query: RobotQuery, scene: SceneInputs, *,
    generate: GenerateFn, world: WorldConfig, parked_yield: bool = False,
) -> CBSTree:
    """One expansion of the constraint tree; call it only while the search is not done.

    tree: from :func:`make_root` / a previous step; params, key, query, scene: exactly those
    given to :func:`make_root` (key is folded with the expansion count, so children differ
    across expansions). generate: the sampler (``compiled_generate`` or ``build_generate``).
    No ``lax.cond`` guards a finished tree: both drivers stop on ``done`` (the host loop before
    calling, ``lax.while_loop`` in its condition), and under ``vmap`` a cond would run the
    expansion anyway and copy the weights per trial. ``parked_yield``: SamplerConfig.parked_yield
    (children that constrain a parked robot are kept, and equal keys pop the faster node first).
    """
    return _expand(tree, generate, params, key, query, scene, world, parked_yield)


def hold_conflicting(paths: jax.Array, query: RobotQuery, world: WorldConfig) -> tuple[jax.Array, jax.Array]:
    """Safety fallback: robots in a conflict hold their start position, until no moving robot conflicts.

    paths: (N, H, 2) m. Returns (paths (N, H, 2) with held robots at start repeated,
    hold (N,) bool). Holding a robot can put it in the way of a robot that was clear of its old
    path, so the rule is applied to a fixed point (at most N + 1 rounds). Held robots sit at their
    starts, which are conflict-free unless the caller allowed colliding starts.
    """
    n, horizon = paths.shape[0], paths.shape[1]
    still = jnp.broadcast_to(query.start[:, None, :], (n, horizon, 2))

    def apply(hold):
        return jnp.where(hold[:, None, None], still, paths)

    def body(carry):
        hold, _, it = carry
        conf = find_conflicts(apply(hold), query, world)
        new = hold | jnp.any(conf.pair_colliding, axis=1)
        return new, jnp.any(new != hold), it + 1

    def cond(carry):
        _, changed, it = carry
        return changed & (it <= n)

    hold, _, _ = jax.lax.while_loop(cond, body, (jnp.zeros((n,), bool), jnp.asarray(True), jnp.asarray(0)))
    return apply(hold), hold


def finish(tree: CBSTree, query: RobotQuery, world: WorldConfig) -> SegmentPlan:
    """Best node -> SegmentPlan, with the holding fallback and per-robot statuses (pure)."""
    best = best_node(tree)
    paths, hold = hold_conflicting(tree.paths[best], query, world)
    arrived = within_goal(query.start, query.goal, world.goal_tolerance)
    status = jnp.where(tree.feasible[best], STATUS_OK, STATUS_NO_FEASIBLE)
    status = jnp.where(hold, STATUS_HOLDING, status)
    status = jnp.where(arrived, STATUS_AT_GOAL, status)
    status = jnp.where(query.active, status, STATUS_INACTIVE).astype(jnp.int32)
    return SegmentPlan(
        paths=paths,
        urgency=tree.urgency[best],
        status=status,
        expansions=tree.expansions,
        solved=tree.collisions[best] == 0,
        remaining_conflicts=find_conflicts(paths, query, world).count,
        search_conflicts=tree.collisions[best],
        best_node=best,
    )


def make_cbs_search(generate: GenerateFn, config: PlanConfig) -> Search:
    """Conflict-based search as a :class:`mrrd_jax.search.Search` (the default search factory).

    Stops at the first conflict-free node, when no node is open, or after
    ``config.cbs.max_expansions`` expansions; the root takes ``config.cbs.rescue_rounds``
    redraws for robots with no feasible sample, ``config.cbs.rescue_capacity`` robots per
    sampler call; the tree holds ``config.cbs.node_capacity`` nodes.
    """
    world, cbs = config.world, config.cbs

    def init(params, key, query, scene):
        return make_root(generate, params, key, query, scene, cbs.node_capacity, world, cbs.rescue_rounds,
                         cbs.rescue_capacity)

    def step(tree, params, key, query, scene):
        return cbs_step(tree, params, key, query, scene, generate=generate, world=world,
                        parked_yield=config.sampler.parked_yield)

    def done(tree):
        return tree.done | (tree.expansions >= cbs.max_expansions)

    return Search(init=init, step=step, done=done, finish=lambda tree, query: finish(tree, query, world))


__all__ = [
    "CBSTree",
    "NO_NODE",
    "best_node",
    "cbs_step",
    "find_conflicts",
    "finish",
    "goal_test",
    "hold_conflicting",
    "make_cbs_search",
    "make_root",
    "rescue_infeasible",
    "root_from_batch",
    "movable_robots",
    "priority",
]
