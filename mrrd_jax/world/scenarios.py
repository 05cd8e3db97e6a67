"""Evaluation scenarios: robot starts and goals on a map among a crowd.

`sample_starts_goals` is edge code (numpy, Python control flow) that draws one trial's
starts and goals under the paper's constraints (starts and goals 7-12 m apart, starts more
than 1 m from every human); `make_scenarios` builds a batch of trials as one `Scenario`
pytree with a leading trial axis, deterministic in its seed.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Sequence

import flax
import jax
import jax.numpy as jnp
import numpy as np

from mrrd_jax.data.eth_ucy import EVAL_SCENES
from mrrd_jax.world.crowds import Crowd, ucy_catalogue
from mrrd_jax.world.maps import Map, get_map, sdf
from mrrd_jax.world.social_force import (ReactiveCrowd, SocialForceParams, init_social_force, reactive_params,
                                        simulate_social_force)

CROWD_KINDS = ("ucy", "social_force")
SOCIAL_FORCE_CAPACITY = 24  # human slots of a simulated crowd when none is asked for


class ScenarioError(ValueError):
    """Scenario constraints cannot be met, or a scenario argument is invalid."""


@flax.struct.dataclass
class Scenario:
    """One trial (or a batch of trials, with a leading axis T on every field).

    Padding robot slots (robot_mask False) start and end at the origin and must be masked.
    """

    starts: jax.Array  # (N, 2) float32, m, robot start positions
    goals: jax.Array  # (N, 2) float32, m, robot goal positions
    robot_mask: jax.Array  # (N,) bool, slot holds a real robot
    map: Map  # static obstacles (batched: every field gets the leading T axis)
    crowd: Crowd  # humans of this trial: positions (M, S, 2), present (M, S)
    reactive: ReactiveCrowd | None = None  # set: the crowd is simulated inside the rollout, reacting to the
    #                                        robots (``crowd`` is then its robot-free timeline, same first step)

    @property
    def num_robots(self) -> jax.Array:
        """Number of real robots (per trial when batched)."""
        return jnp.sum(self.robot_mask, axis=-1)


# --------------------------------------------------------------------------------------
# Start / goal sampling (numpy, edge code)
# --------------------------------------------------------------------------------------


def _pairwise_min(points: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(K,) distance from each of points (K, 2) to the nearest of others (J, 2); inf if J = 0."""
    if others.shape[0] == 0:
        return np.full(points.shape[0], np.inf)
    return np.min(np.linalg.norm(points[:, None, :] - others[None, :, :], axis=-1), axis=1)


def _describe_failure(checks: dict[str, np.ndarray], n_tries: int) -> str:
    parts = [f"{name}: {int(ok.sum())}/{n_tries}" for name, ok in checks.items()]
    worst = min(checks, key=lambda name: int(checks[name].sum()))
    return f"tightest constraint '{worst}' (candidates passing each: {', '.join(parts)})"


def sample_starts_goals(
    rng: np.random.Generator,
    n_robots: int,
    m: Map,
    human_positions,
    human_present,
    *,
    min_dist: float = 7.0,
    max_dist: float = 12.0,
    human_clearance: float = 1.0,
    obstacle_clearance: float = 0.4,
    robot_spacing: float = 1.0,
    bounds_margin: float = 0.5,
    max_tries: int = 2000,
    map_name: str = "map",
) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals for `n_robots` robots, placed one robot after another.

    For each robot, `max_tries` candidates are drawn: a start uniform in the map bounds
    shrunk by `bounds_margin`, and a goal at a uniform distance in [min_dist, max_dist] m in
    a uniform direction. The first candidate meeting every constraint is kept:
      * start and goal inside the shrunk bounds, SDF >= obstacle_clearance (m) at both;
      * start >= human_clearance (m) from every human present (`human_present`); goals are
        not checked against humans, who will have moved by then;
      * start >= robot_spacing (m) from the starts placed so far, goal >= robot_spacing
        from the goals placed so far.

    Args:
      rng: numpy Generator (the only source of randomness).
      n_robots: N >= 1.
      m: map.
      human_positions: (M, 2) m, human positions at the trial's first step.
      human_present: (M,) bool.
      map_name: used in error messages only.

    Returns:
      starts (N, 2), goals (N, 2) float32 numpy arrays.

    Raises:
      ScenarioError: a bad argument, a distance range that cannot fit in the bounds, or a
        robot for which no candidate met every constraint (the message names the robot,
        how many were placed and the tightest constraint).
    """
    if not isinstance(n_robots, (int, np.integer)) or n_robots < 1:
        raise ScenarioError(f"n_robots must be a positive int, got {n_robots!r}")
    if not 0.0 < min_dist <= max_dist:
        raise ScenarioError(f"need 0 < min_dist <= max_dist, got min_dist={min_dist}, max_dist={max_dist}")
    if not isinstance(max_tries, (int, np.integer)) or max_tries < 1:
        raise ScenarioError(f"max_tries must be a positive int, got {max_tries!r}")
    xmin, ymin, xmax, ymax = (float(v) for v in np.asarray(m.bounds))
    lo = np.array([xmin + bounds_margin, ymin + bounds_margin])
    hi = np.array([xmax - bounds_margin, ymax - bounds_margin])
    if np.any(hi <= lo):
        raise ScenarioError(f"bounds_margin={bounds_margin} m leaves no room inside the bounds of map '{map_name}'")
    diagonal = float(np.linalg.norm(hi - lo))
    if min_dist > diagonal:
        raise ScenarioError(
            f"start-goal distance >= {min_dist:g} m cannot fit on map '{map_name}': the largest "
            f"possible distance inside its bounds (margin {bounds_margin:g} m) is {diagonal:.2f} m"
        )
    humans = np.asarray(human_positions, np.float64).reshape(-1, 2)
    present = np.asarray(human_present, bool).reshape(-1)
    if present.shape[0] != humans.shape[0]:
        raise ScenarioError(f"human_present has {present.shape[0]} entries for {humans.shape[0]} human positions")
    humans = humans[present]

    n_tries = int(max_tries)
    cand_start = rng.uniform(lo, hi, size=(n_robots, n_tries, 2))
    angle = rng.uniform(0.0, 2.0 * math.pi, size=(n_robots, n_tries))
    dist = rng.uniform(min_dist, max_dist, size=(n_robots, n_tries))
    cand_goal = cand_start + dist[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    clear_start = np.asarray(sdf(m, jnp.asarray(cand_start, jnp.float32)))
    clear_goal = np.asarray(sdf(m, jnp.asarray(cand_goal, jnp.float32)))

    starts = np.zeros((0, 2))
    goals = np.zeros((0, 2))
    for i in range(n_robots):
        s, g = cand_start[i], cand_goal[i]
        checks = {
            "goal inside bounds": np.all((g >= lo) & (g <= hi), axis=1),
            f"start obstacle clearance >= {obstacle_clearance:g} m": clear_start[i] >= obstacle_clearance,
            f"goal obstacle clearance >= {obstacle_clearance:g} m": clear_goal[i] >= obstacle_clearance,
            f"start >= {human_clearance:g} m from humans": _pairwise_min(s, humans) >= human_clearance,
            f"start spacing >= {robot_spacing:g} m": _pairwise_min(s, starts) >= robot_spacing,
            f"goal spacing >= {robot_spacing:g} m": _pairwise_min(g, goals) >= robot_spacing,
        }
        ok = np.logical_and.reduce(list(checks.values()))
        if not ok.any():
            raise ScenarioError(
                f"{n_robots} robots with {min_dist:g}-{max_dist:g} m separation on map '{map_name}': "
                f"could only place {i} after {n_tries} tries for robot {i}; {_describe_failure(checks, n_tries)}"
            )
        k = int(np.argmax(ok))
        starts = np.concatenate([starts, s[k][None]], axis=0)
        goals = np.concatenate([goals, g[k][None]], axis=0)
    return starts.astype(np.float32), goals.astype(np.float32)


# --------------------------------------------------------------------------------------
# Batches of trials
# --------------------------------------------------------------------------------------


def _tile(tree, n: int):
    """Give every array of a pytree a leading axis of size n."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), tree)


def _check_n_humans(n_humans) -> tuple[int, int]:
    try:
        lo, hi = (int(v) for v in n_humans)
    except (TypeError, ValueError):
        raise ScenarioError(f"n_humans must be a (min, max) pair of ints, got {n_humans!r}") from None
    if not 0 <= lo <= hi:
        raise ScenarioError(f"n_humans must satisfy 0 <= min <= max, got {n_humans!r}")
    return lo, hi


@functools.partial(jax.jit, static_argnames=("steps", "capacity"))
def social_force_crowds(
    key: jax.Array,
    n_humans: jax.Array,
    steps: int,
    m: Map,
    params: SocialForceParams,
    capacity: int,
) -> Crowd:
    """One simulated crowd per entry of n_humans (T,) int: positions (T, capacity, steps, 2)."""
    keys = jax.random.split(key, n_humans.shape[0])
    simulate = lambda k, n: simulate_social_force(k, n, steps, m, params, capacity)  # noqa: E731
    return jax.vmap(simulate)(keys, n_humans)


def make_scenarios(
    seed: int,
    n_trials: int,
    n_robots: int,
    map_name: str | os.PathLike | Map,
    crowd_kind: str,
    data_root: str | Path | None = None,
    n_humans: Sequence[int] = (10, 20),
    *,
    steps: int = 208,
    capacity: int | None = None,
    robot_capacity: int | None = None,
    social_force_params: SocialForceParams | None = None,
    min_dist: float = 7.0,
    max_dist: float = 12.0,
    human_clearance: float = 1.0,
    obstacle_clearance: float = 0.4,
    robot_spacing: float = 1.0,
    bounds_margin: float = 0.5,
    max_tries: int = 2000,
    reactive: bool = False,
    scenes: Sequence[str] | None = None,
    replay_entry: str = "recorded",
) -> Scenario:
    """A batch of `n_trials` trials, deterministic in `seed`.

    Crowds: "ucy" takes `n_trials` replay windows from `ucy_catalogue` (humans present at a
    window's first step in [n_humans[0], n_humans[1]], humans crossing the map's obstacles
    dropped); "social_force" simulates, per trial, a crowd of a number of humans drawn
    uniformly from [n_humans[0], n_humans[1]] (vmapped over keys). Starts and goals come
    from `sample_starts_goals` against the humans present at the trial's first step.

    Args:
      seed: controls the window choice, the simulation and the start/goal draws.
      n_trials: T.
      n_robots: robots per trial; robot_capacity (default n_robots) >= n_robots sets the
        number of slots N, padding slots have robot_mask False.
      map_name: a built-in map name, a JSON map file or a Map.
      crowd_kind: "ucy" or "social_force".
      data_root: ETH/UCY folder for "ucy" (None: the default locations).
      n_humans: (min, max) humans per trial.
      steps: S, crowd timeline length (default 11 x 16 + 32 = 208).
      reactive: "social_force" only: the rollouts simulate the crowd step by step, the humans
        pushed by the robots' actual positions (``Scenario.reactive``; robot repulsion
        REACTIVE_ROBOT_STRENGTH unless ``social_force_params`` sets one). The same humans start
        in the same places as the non-reactive crowd of the same seed.
      replay_entry: "ucy" only: "recorded" (walkers appear and vanish where the recording tracked
        them) or "walk" (they walk in and out at their entry and exit velocities; see
        ``crowds.ucy_catalogue``). The same windows either way.
      scenes: "ucy" only: the ETH/UCY recordings the windows are cut from (names of
        ``mrrd_jax.data.eth_ucy.SCENES``; None: EVAL_SCENES, zara1, zara2, univ).
      capacity: M, human slots. None: for "ucy", sized to hold every walker of the picked windows
        (a multiple of 16, see `ucy_catalogue`; an explicit value too small for them raises);
        for "social_force", SOCIAL_FORCE_CAPACITY (24) or n_humans max if larger.

    Returns:
      Scenario with starts/goals (T, N, 2), robot_mask (T, N), map fields with a leading T
      axis, crowd positions (T, M, S, 2) and present (T, M, S).

    Raises:
      ScenarioError for bad arguments or unsatisfiable start/goal constraints, MapError for
      an unknown map or bad map file, CrowdError for a missing or malformed data folder.
    """
    if crowd_kind not in CROWD_KINDS:
        raise ScenarioError(f"unknown crowd_kind {crowd_kind!r}; choose one of {list(CROWD_KINDS)}")
    if reactive and crowd_kind != "social_force":
        raise ScenarioError(f"reactive=True needs crowd_kind 'social_force' (a replay cannot react), got {crowd_kind!r}")
    if replay_entry != "recorded" and crowd_kind != "ucy":
        raise ScenarioError(f"replay_entry={replay_entry!r} sets how a UCY replay's walkers enter; crowd_kind "
                            f"{crowd_kind!r} replays none")
    if scenes is not None and crowd_kind != "ucy":
        raise ScenarioError(f"scenes={list(scenes)} picks the recordings of crowd_kind 'ucy', got {crowd_kind!r}")
    if not isinstance(n_trials, (int, np.integer)) or n_trials < 1:
        raise ScenarioError(f"n_trials must be a positive int, got {n_trials!r}")
    if not isinstance(n_robots, (int, np.integer)) or n_robots < 1:
        raise ScenarioError(f"n_robots must be a positive int, got {n_robots!r}")
    slots = n_robots if robot_capacity is None else robot_capacity
    if not isinstance(slots, (int, np.integer)) or slots < n_robots:
        raise ScenarioError(f"robot_capacity={robot_capacity!r} must be an int >= n_robots={n_robots}")
    lo_h, hi_h = _check_n_humans(n_humans)
    if capacity is None and crowd_kind == "social_force":
        capacity = max(SOCIAL_FORCE_CAPACITY, hi_h)
    if capacity is not None and hi_h > capacity:
        raise ScenarioError(f"n_humans max {hi_h} exceeds the human capacity {capacity}")
    m = get_map(map_name)
    label = "custom map" if isinstance(map_name, Map) else str(map_name)
    rng = np.random.default_rng(seed)

    if crowd_kind == "ucy":
        crowd = ucy_catalogue(
            data_root,
            n_trials,
            steps=steps,
            capacity=capacity,
            min_humans=lo_h,
            max_humans=hi_h,
            m=m,
            seed=seed,
            scenes=EVAL_SCENES if scenes is None else tuple(scenes),
            entry=replay_entry,
        )
    else:
        params = SocialForceParams() if social_force_params is None else social_force_params
        counts = rng.integers(lo_h, hi_h + 1, size=n_trials)
        crowd = social_force_crowds(jax.random.PRNGKey(seed), jnp.asarray(counts, jnp.int32), steps, m, params, capacity)
        if reactive:  # the same initial humans (same keys as social_force_crowds), simulated in the rollout
            keys = jax.random.split(jax.random.PRNGKey(seed), n_trials)
            state = jax.vmap(lambda k, n: init_social_force(k, n, capacity, m, params))(keys, jnp.asarray(counts, jnp.int32))
            live = reactive_params(params)
            reactive_crowd = ReactiveCrowd(state=state, params=jax.tree.map(lambda x: jnp.broadcast_to(x, (n_trials,) + jnp.shape(x)), live))

    first_pos = np.asarray(crowd.positions[:, :, 0])  # (T, M, 2)
    first_present = np.asarray(crowd.present[:, :, 0])  # (T, M)
    starts = np.zeros((n_trials, slots, 2), np.float32)
    goals = np.zeros((n_trials, slots, 2), np.float32)
    for trial in range(n_trials):
        try:
            s, g = sample_starts_goals(
                rng,
                n_robots,
                m,
                first_pos[trial],
                first_present[trial],
                min_dist=min_dist,
                max_dist=max_dist,
                human_clearance=human_clearance,
                obstacle_clearance=obstacle_clearance,
                robot_spacing=robot_spacing,
                bounds_margin=bounds_margin,
                max_tries=max_tries,
                map_name=str(label),
            )
        except ScenarioError as exc:
            raise ScenarioError(f"trial {trial}: {exc}") from exc
        starts[trial, :n_robots] = s
        goals[trial, :n_robots] = g
    mask = np.zeros((n_trials, slots), bool)
    mask[:, :n_robots] = True
    return Scenario(
        starts=jnp.asarray(starts),
        goals=jnp.asarray(goals),
        robot_mask=jnp.asarray(mask),
        map=_tile(m, n_trials),
        crowd=crowd,
        reactive=reactive_crowd if reactive else None,
    )
