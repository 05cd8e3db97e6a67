"""The search protocol: what a segment search provides so that both drivers can run it.

A search is four pure functions over its own tree pytree (:class:`Search`):

* ``init(params, key, query, scene) -> tree``: the root (one sampler call for every robot);
* ``step(tree, params, key, query, scene) -> tree``: one expansion; the drivers call it only
  while ``done(tree)`` is False;
* ``done(tree) -> () bool``: stop (solved, exhausted, or a bound such as the expansion cap hit);
* ``finish(tree, query) -> SegmentPlan``: the plan, with whatever fallback the search uses.

A *search factory* ``make(generate, config) -> Search`` builds one from the jittable sampler
``generate(params, key, query, scene) -> SampleBatch`` and a :class:`mrrd_jax.config.PlanConfig`.
The conflict-based search of :mod:`mrrd_jax.cbs` (:func:`mrrd_jax.cbs.make_cbs_search`) is
the default; another search plugs in by passing its factory to
:func:`mrrd_jax.segment.plan_segment` or :func:`mrrd_jax.segment.make_compiled_planner`
(``search=...``), without touching the drivers:

* the Python driver (:func:`mrrd_jax.segment.plan_segment`) jits each function once and loops
  on the host, so it can stop on a wall-clock budget;
* the compiled driver (:func:`run_compiled`) is ``init`` + ``lax.while_loop(~done, step)`` +
  ``finish``: pure, jittable and vmappable.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
from flax import struct


@struct.dataclass
class SegmentPlan:
    """The planned segment: N robots, H waypoints."""

    paths: jax.Array  # (N, H, 2) m, one path per robot, waypoint 0 = its position
    urgency: jax.Array  # (N,) int32 waypoints, urgency of each robot's chosen sample
    status: jax.Array  # (N,) int32, mrrd_jax.status.STATUS_* per robot
    expansions: jax.Array  # () int32, search nodes expanded
    solved: jax.Array  # () bool, the search found a plan with no robot-robot collision (no fallback)
    remaining_conflicts: jax.Array  # () int32, colliding robot pairs in the returned paths (after the fallback)
    search_conflicts: jax.Array  # () int32, colliding pairs of the best node before the fallback
    best_node: jax.Array  # () int32, tree slot the paths come from


class Search(NamedTuple):
    """A segment search as four pure functions (see the module docstring)."""

    init: Callable  # (params, key, query, scene) -> tree
    step: Callable  # (tree, params, key, query, scene) -> tree
    done: Callable  # (tree) -> () bool
    finish: Callable  # (tree, query) -> SegmentPlan


# make(generate, config: PlanConfig) -> Search
SearchFactory = Callable[..., Search]


def run_compiled(search: Search, params, key: jax.Array, query, scene):
    """``(plan, tree)`` of a whole search in one pure program: init, while_loop(~done, step), finish."""
    tree = search.init(params, key, query, scene)
    tree = jax.lax.while_loop(lambda tr: ~search.done(tr), lambda tr: search.step(tr, params, key, query, scene), tree)
    return search.finish(tree, query), tree


__all__ = ["Search", "SearchFactory", "SegmentPlan", "run_compiled"]
