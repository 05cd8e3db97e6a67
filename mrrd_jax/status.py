"""Shared definitions: the per-robot segment status codes and the at-goal predicate.

Every layer (sampler, search, segment, rollout, metrics, baselines) reads these from here, so
a code or the meaning of "arrived" is written once.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

STATUS_OK = 0  # planned, feasible, conflict-free
STATUS_AT_GOAL = 1  # within the goal tolerance at the start: holds position (the sampler holds it)
STATUS_NO_FEASIBLE = 2  # no sample avoided humans / obstacles: the least-bad one is returned
STATUS_HOLDING = 3  # safety fallback: still in conflict after the search, holds position
STATUS_INACTIVE = 4  # padding slot (robot_mask False): holds position, ignored by every check
STATUS_NAMES = {STATUS_OK: "ok", STATUS_AT_GOAL: "at_goal", STATUS_NO_FEASIBLE: "no_feasible",
                STATUS_HOLDING: "holding", STATUS_INACTIVE: "inactive"}


def at_goal(positions, goals, tolerance: float):
    """(...,) bool: position (..., 2) m strictly closer than ``tolerance`` m to its goal (..., 2).

    Pure and jittable on jax arrays; two numpy arrays are compared in numpy at their own
    precision (the host-side baselines). ``tolerance`` is ``WorldConfig.goal_tolerance``.
    """
    xp = np if isinstance(positions, np.ndarray) and isinstance(goals, np.ndarray) else jnp
    return xp.linalg.norm(goals - positions, axis=-1) < tolerance


__all__ = ["STATUS_AT_GOAL", "STATUS_HOLDING", "STATUS_INACTIVE", "STATUS_NAMES", "STATUS_NO_FEASIBLE",
           "STATUS_OK", "at_goal"]
