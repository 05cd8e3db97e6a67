"""Baseline planners run through the same evaluation harness as MRRD.

Every baseline module exposes one function

    run_trial(scenario, key, world, predictor) -> (Rollout, planning_times)

with ``scenario`` a single-trial :class:`mrrd_jax.world.scenarios.Scenario`, ``key`` a PRNG key,
``world`` a :class:`mrrd_jax.config.WorldConfig` and ``predictor`` the name of the human
predictor ("perfect" | "constant_velocity") that the baseline may use. It returns the same
:class:`mrrd_jax.rolling.Rollout` the rolling-horizon rollout returns (executed positions
every dt over ``world.max_iterations * world.execute`` steps, humans over the same steps) and
``planning_times`` (I,) float64 seconds per horizon block with NaN where nothing was planned,
so `mrrd_jax.evaluation.run_eval` computes every metric the same way for every planner.

Planners: ``cobl`` (fixed-time prioritized diffusion, CoBL-style) and ``orca`` (reciprocal
velocity obstacles through the optional ``pyrvo`` binding: ``pip install 'mrrd-jax[baselines]'``).
"""

from __future__ import annotations

import importlib
from typing import Callable

import jax.numpy as jnp
import numpy as np

from mrrd_jax.config import WorldConfig

BASELINES = {"cobl": "mrrd_jax.baselines.cobl", "orca": "mrrd_jax.baselines.orca"}


class MissingExtraError(ImportError):
    """A baseline needs an optional dependency that is not installed."""


def require(module: str, extra: str, planner: str):
    """Import ``module`` or raise MissingExtraError naming the pip extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise MissingExtraError(
            f"--planner {planner} needs the optional package {module!r}, which is not installed: "
            f"pip install 'mrrd-jax[{extra}]'  (or: pip install -e '.[{extra}]' in a checkout)") from err


def get_baseline(name: str) -> Callable:
    """The ``run_trial`` function of baseline ``name`` (KeyError-free: ValueError naming the choices)."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}")
    return importlib.import_module(BASELINES[name]).run_trial


def _hold_last(pos: np.ndarray, length: int) -> np.ndarray:
    """(N, T, 2) -> (N, max(T, length), 2): padded by holding the last position."""
    if pos.shape[1] >= length:
        return pos
    return np.concatenate([pos, np.repeat(pos[:, -1:], length - pos.shape[1], axis=1)], axis=1)


def rollout_from_positions(scenario, positions, world: WorldConfig = WorldConfig(), *, planned=None,
                           status=None, expansions=None, solved=None, planned_flag=None):
    """Assemble a :class:`Rollout` from executed robot positions.

    positions: (N, T, 2) m, executed positions every dt with index 0 the start; T is padded
    (holding the last position) or cut to ``world.max_iterations * world.execute + 1``.
    planned: (I, N, H, 2) m (default: the executed positions of each block, held at its end);
    status: (I, N) int32 segment status codes (default 0 = ok, 4 = inactive padding slot);
    expansions (I,) int32 (default 0); solved (I,) bool (default True); planned_flag (I,) bool
    (default True). arrival_step is the first step within ``world.goal_tolerance`` of the goal
    (-1 if never) and ``arrived`` whether the robot ends within it.
    """
    from mrrd_jax.metrics import arrival_steps
    from mrrd_jax.rolling import Rollout, _human_track
    from mrrd_jax.status import STATUS_INACTIVE, STATUS_OK, at_goal

    iters, k, h = world.max_iterations, world.execute, world.horizon
    length = iters * k + 1
    pos = np.asarray(positions, np.float32)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise ValueError(f"positions: expected shape (N, T, 2), got {pos.shape}")
    pos = _hold_last(pos, length)[:, :length]
    n = pos.shape[0]
    mask = np.asarray(scenario.robot_mask, bool)
    goals = np.asarray(scenario.goals, np.float32)
    arrival_step = np.asarray(arrival_steps(pos, goals, mask, None, world.goal_tolerance), np.int32)
    arrived = at_goal(pos[:, -1], goals, world.goal_tolerance) & mask
    if planned is None:
        held = _hold_last(pos, (iters - 1) * k + h)
        planned = np.stack([held[:, i * k: i * k + h] for i in range(iters)])
    if status is None:
        status = np.broadcast_to(np.where(mask, STATUS_OK, STATUS_INACTIVE).astype(np.int32), (iters, n))
    hpos, hpres = _human_track(scenario.crowd, length)
    return Rollout(
        positions=jnp.asarray(pos),
        arrived=jnp.asarray(arrived),
        arrival_step=jnp.asarray(arrival_step),
        planned=jnp.asarray(planned, jnp.float32),
        status=jnp.asarray(status, jnp.int32),
        expansions=jnp.asarray(np.zeros(iters, np.int32) if expansions is None else expansions, jnp.int32),
        solved=jnp.asarray(np.ones(iters, bool) if solved is None else solved, bool),
        planned_flag=jnp.asarray(np.ones(iters, bool) if planned_flag is None else planned_flag, bool),
        human_positions=hpos,
        human_present=hpres,
    )
