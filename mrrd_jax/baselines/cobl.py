"""CoBL-style fixed-time diffusion baseline (``--planner cobl``).

In the spirit of CoBL-Diffusion as the MRRD paper adapts it: every robot gets ONE whole path of
fixed duration (H = 80 waypoints = 7.9 s at dt = 0.1 s after the start) with both ends pinned,
waypoint 0 at its start and waypoint H-1 at its goal, planned once at t0 = 0 (no rolling
horizon). The model is the project's temporal U-net trained by the same trainer in a
fixed-time variant (``train/train_cobl.py``; bundled in ``mrrd_jax/assets/cobl_model``).

Guidance (a control-barrier-function penalty, as in CoBL): with h_t = |p_t - q_t|^2 - r^2 for the
robot at p_t and another agent at q_t, and dh/dt by forward differences at dt, the cost is

    J_cbf = sum_t sum_{rank k < 3} w_k * relu(-(dh_t/dt + alpha * h_t)),   w = (3, 2, 1),

the top-3 agents per step ranked by violation. J = w_h J_cbf(humans' known future paths)
+ w_r J_cbf(higher-priority robots' chosen paths) + w_o J_obstacle (the project's obstacle
penetration cost, :func:`mrrd_jax.costs.obstacle_cost`). Robots are planned in priority order
0..N-1 (padding slots skipped); each robot avoids the paths of the robots before it only
through guidance and selection; lower-priority robots are invisible to it.

Per robot ONE compiled function samples B candidates, guides them (posterior-mean shifts down
the per-waypoint clipped gradient of J in metres, as the MRRD sampler does), smooths them with
both ends kept (Whittaker smoother), checks collisions at steps and 5 linear sub-steps
(robot-human < 0.45 m, robot-robot < 0.30 m against the higher-priority paths, SDF < 0.15 m,
plus the workspace bounds) and selects the collision-free candidate of lowest cost, else the
lowest-cost one. The function is compiled once per shape (humans M, robot slots N) and reused
for every robot and trial.

Execution: the 80-waypoint path, then the robot holds at its goal until the trial's
``world.max_iterations * world.execute`` steps end. A fixed-time plan cannot react to what
happens after t0: humans that walk into a parked robot after step 79, or a prediction that
turns out wrong (``constant_velocity``), are not corrected. Nor can it guarantee a solution:
the prioritised order gives robot 0 no knowledge of the others, and a lower-priority robot
with no collision-free candidate executes its lowest-cost one (status ``no_feasible``).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx, struct

from mrrd_jax.baselines import rollout_from_positions
from mrrd_jax.collisions import robot_human_collision, robot_human_min_distance, robot_obstacle_collision
from mrrd_jax.config import ConfigError, TrainedModelConfig, WorldConfig
from mrrd_jax.costs import obstacle_cost
from mrrd_jax.denoiser import GuidanceSettings, end_pinned_smoother, guided_sample, make_guidance, movable_mask
from mrrd_jax.diffusion import make_schedule
from mrrd_jax.status import STATUS_INACTIVE, STATUS_NO_FEASIBLE, STATUS_OK
from mrrd_jax.world.maps import Map, inside_bounds
from mrrd_jax.world.predictors import get_predictor

BUNDLED_COBL_MODEL = Path(__file__).resolve().parents[1] / "assets" / "cobl_model"
HORIZON = 80  # waypoints of a fixed-time path (8 s at dt = 0.1 s, start included)

# status codes of mrrd_jax.status: OK = collision-free candidate chosen, NO_FEASIBLE = none was
# collision-free (the lowest-cost one is executed), INACTIVE = padding slot


class CoblModelError(ValueError):
    """A checkpoint is not a fixed-time, goal-pinned model of the expected horizon."""


@dataclasses.dataclass(frozen=True)
class CoblConfig:
    """Sampling, guidance and selection settings of the fixed-time baseline."""

    horizon: int = HORIZON  # waypoints per path, start and goal included (the model must match: checked)
    samples: int = 16  # B, candidate paths per robot
    steps: int = 10  # denoising steps at sampling time (respaced from the model's training steps)
    guidance_step: float = 0.1  # m, largest move of one waypoint per inner guidance step (per-waypoint clip)
    guidance_inner_steps: int = 2  # gradient steps per guided denoising step
    guide_fraction: float = 0.5  # guide only the last fraction of the denoising steps
    final_guidance_steps: int = 4  # gradient-only steps on the finished sample (no model call)
    weight_human: float = 1.0  # w_h, weight of the CBF cost against the humans' paths
    weight_robot: float = 1.0  # w_r, weight of the CBF cost against higher-priority robots' paths
    weight_obstacle: float = 3.0  # w_o, weight of the obstacle penetration cost
    alpha: float = 2.0  # 1/s, CBF gain: penalise dh/dt + alpha * h < 0 (larger = closer approach allowed)
    top_m: int = 3  # agents counted per step, weighted top_m, ..., 1
    human_margin: float = 0.1  # m, CBF radius to humans r = robot_radius + human_radius + this
    robot_margin: float = 0.1  # m, CBF radius to robots r = 2 * robot_radius + this
    obstacle_margin: float = 0.2  # m, obstacle cost starts at SDF < robot_radius + this
    smoothing: float = 10.0  # lambda of the second-difference smoother (both ends kept); 0 disables

    def __post_init__(self):
        for name in ("horizon", "samples", "steps", "top_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"cobl.{name} must be an int >= 1, got {value!r}")
        if self.horizon < 3:
            raise ConfigError(f"cobl.horizon must be >= 3, got {self.horizon}")
        for name in ("guidance_inner_steps", "final_guidance_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"cobl.{name} must be an int >= 0, got {value!r}")
        if not 0.0 <= self.guide_fraction <= 1.0:
            raise ConfigError(f"cobl.guide_fraction must be in [0, 1], got {self.guide_fraction}")
        for name in ("guidance_step", "weight_human", "weight_robot", "weight_obstacle", "alpha",
                     "human_margin", "robot_margin", "obstacle_margin", "smoothing"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"cobl.{name} must be finite and >= 0, got {value!r}")


@struct.dataclass
class RobotPlan:
    """The B candidates of one robot and the selection among them."""

    paths: jax.Array  # (B, H, 2) m, every candidate (after guidance and smoothing)
    cost: jax.Array  # (B,) float, J of each candidate (weighted CBF + obstacle cost)
    human_collision: jax.Array  # (B,) bool, robot-human centre distance < 0.45 m (steps + sub-steps)
    robot_collision: jax.Array  # (B,) bool, < 0.30 m from a higher-priority robot's path
    obstacle_collision: jax.Array  # (B,) bool, SDF < robot radius somewhere
    out_of_bounds: jax.Array  # (B,) bool, some waypoint leaves the workspace
    feasible: jax.Array  # (B,) bool, none of the four above
    choice: jax.Array  # () int32, selected candidate: feasible and lowest cost, else lowest cost
    path: jax.Array  # (H, 2) m, the selected candidate
    any_feasible: jax.Array  # () bool


# ----------------------------------------------------------------------------------------------
# Model loading and validation
# ----------------------------------------------------------------------------------------------


def check_fixed_time_model(cfg: TrainedModelConfig, horizon: int = HORIZON, where: str = "planner") -> None:
    """Raise CoblModelError naming the problem unless ``cfg`` is a fixed-time goal-pinned model."""
    problems = []
    if not cfg.diffusion.pin_goal:
        problems.append("diffusion.pin_goal is False (the last waypoint is not pinned to the goal: a "
                        "rolling-horizon model such as the bundled MRRD one)")
    if cfg.model.horizon != horizon:
        problems.append(f"model.horizon is {cfg.model.horizon}, the fixed-time planner needs {horizon}")
    if cfg.diffusion.pinned != 1:
        problems.append(f"diffusion.pinned is {cfg.diffusion.pinned}, expected 1 (start only; paths are planned from rest)")
    if problems:
        raise CoblModelError(f"{where}: not a fixed-time {horizon}-step goal-pinned model: " + "; ".join(problems))


@functools.lru_cache(maxsize=1)
def default_cobl_planner():
    """The bundled fixed-time planner (mrrd_jax/assets/cobl_model), loaded once per process."""
    return load_cobl_planner()


def load_cobl_planner(path: str | Path | None = None, horizon: int = HORIZON):
    """A :class:`mrrd_jax.planner.Planner` for a fixed-time model (bundled when ``path`` is None).

    Raises CheckpointError for unreadable checkpoints and CoblModelError for a model that is
    not fixed-time, goal-pinned and ``horizon`` waypoints long.
    """
    from mrrd_jax.checkpoint import CheckpointError
    from mrrd_jax.planner import load_planner

    path = BUNDLED_COBL_MODEL if path is None else Path(path)
    if path == BUNDLED_COBL_MODEL and not (path / "config.json").exists():
        raise CheckpointError(f"the bundled fixed-time model is missing from {path}; run python train/train_cobl.py")
    planner = load_planner(path)
    check_fixed_time_model(planner.config, horizon, where=str(path))
    return planner


# ----------------------------------------------------------------------------------------------
# Costs (pure jnp, one path)
# ----------------------------------------------------------------------------------------------


def cbf_cost(path: jax.Array, others: jax.Array, mask: jax.Array, radius, alpha, dt: float, top_m: int = 3) -> jax.Array:
    """CBF violation cost of one path against moving agents -> () float (m^2/s).

    h_t = |path_t - others_t|^2 - radius^2 (m^2); a step t in [0, H-2] violates the barrier
    condition dh/dt + alpha h >= 0 by v_t = relu(-((h_{t+1} - h_t) / dt + alpha h_t)). Per step the
    top_m largest violations are weighted top_m, ..., 1 and summed, then summed over steps.
    A step counts for an agent only if it is present at t and t + 1.

    Args:
      path: (H, 2) m; others: (K, H, 2) m; mask: (K, H) bool presence; radius: m; alpha: 1/s;
      dt: s; top_m: static int >= 1.
    """
    h = jnp.sum(jnp.square(path[None] - others), axis=-1) - jnp.square(radius)  # (K, H)
    dh = (h[:, 1:] - h[:, :-1]) / dt  # (K, H-1) m^2/s
    violation = jax.nn.relu(-(dh + alpha * h[:, :-1]))
    violation = jnp.where(mask[:, 1:] & mask[:, :-1], violation, 0.0)
    per_step = violation.T  # (H-1, K)
    if per_step.shape[1] < top_m:
        per_step = jnp.pad(per_step, ((0, 0), (0, top_m - per_step.shape[1])))
    largest, _ = jax.lax.top_k(per_step, top_m)
    weights = jnp.arange(top_m, 0, -1, dtype=largest.dtype)
    return jnp.sum(largest * weights)


def robot_cost(path, humans, human_mask, others, others_mask, world_map: Map, cfg: CoblConfig, world: WorldConfig):
    """J of one path (H, 2) m -> () float: w_h CBF(humans) + w_r CBF(robots) + w_o obstacle cost.

    humans (M, H, 2) / human_mask (M, H); others (N, H, 2) / others_mask (N, H) (higher-priority
    robots' paths, masked where not yet planned).
    """
    r_h = world.robot_radius + world.human_radius + cfg.human_margin
    r_r = 2.0 * world.robot_radius + cfg.robot_margin
    j_h = cbf_cost(path, humans, human_mask, r_h, cfg.alpha, world.dt, cfg.top_m)
    j_r = cbf_cost(path, others, others_mask, r_r, cfg.alpha, world.dt, cfg.top_m)
    j_o = obstacle_cost(path, world_map, world.robot_radius, cfg.obstacle_margin)
    return cfg.weight_human * j_h + cfg.weight_robot * j_r + cfg.weight_obstacle * j_o


# ----------------------------------------------------------------------------------------------
# Sampling
# ----------------------------------------------------------------------------------------------


def build_plan_robot(graphdef, pcfg: TrainedModelConfig, cfg: CoblConfig, world: WorldConfig):
    """Pure ``plan_robot(params, key, start, goal, humans, human_mask, others, others_mask, world_map)``.

    start, goal (2,) m; humans (M, H, 2), human_mask (M, H); others (N, H, 2) m, others_mask (N,)
    bool (higher-priority robots already planned); returns a :class:`RobotPlan`. Not jitted.
    """
    check_fixed_time_model(pcfg, cfg.horizon)
    mc = pcfg.model
    horizon, scale = mc.horizon, mc.position_scale
    sched = make_schedule(pcfg.diffusion, fixed_time_steps(cfg, pcfg))
    settings = GuidanceSettings.of(cfg)
    movable = movable_mask(horizon, 1, pinned_end=True)
    smoother = end_pinned_smoother(horizon, cfg.smoothing) if cfg.smoothing > 0 else None

    def plan_robot(params, key, start, goal, humans, human_mask, others, others_mask, world_map) -> RobotPlan:
        model = nnx.merge(graphdef, params)
        b = cfg.samples
        other_steps = jnp.broadcast_to(others_mask[:, None], others.shape[:2])  # (N, H)

        def cost(path):
            return robot_cost(path, humans, human_mask, others, other_steps, world_map, cfg, world)

        grad_rows = jax.vmap(jax.grad(lambda x: cost(start + scale * x)))
        guidance = make_guidance(grad_rows, movable, scale, sched, settings)
        x = _sample(model, pcfg, sched, jax.random.split(key, b), start, goal, guidance, smoother)
        paths = start + scale * x
        paths = paths.at[:, 0].set(start).at[:, -1].set(goal)  # exact ends (no rounding in the map back)

        costs = jax.vmap(cost)(paths)
        hum = jax.vmap(lambda p: robot_human_collision(
            p, humans, human_mask, world.robot_human_distance, world.substeps))(paths)
        rob = jax.vmap(lambda p: robot_human_min_distance(p, others, other_steps, world.substeps))(paths) \
            < world.robot_robot_distance
        obs = jax.vmap(lambda p: robot_obstacle_collision(p, world_map, world.robot_radius, world.substeps))(paths)
        oob = ~jnp.all(inside_bounds(world_map, paths), axis=-1)
        feasible = ~hum & ~rob & ~obs & ~oob
        any_ok = jnp.any(feasible)
        ranked = jnp.where(feasible | ~any_ok, costs, jnp.inf)
        choice = jnp.argmin(ranked).astype(jnp.int32)
        return RobotPlan(paths=paths, cost=costs, human_collision=hum, robot_collision=rob, obstacle_collision=obs,
                         out_of_bounds=oob, feasible=feasible, choice=choice, path=paths[choice], any_feasible=any_ok)

    return plan_robot


class CompiledRobotPlanner:
    """``plan_robot`` jitted once; the first call for each new input shape is a warm-up (compile)."""

    def __init__(self, fn):
        self.fn = jax.jit(fn)
        self._warm: set = set()

    def __call__(self, *args) -> RobotPlan:
        return self.fn(*args)

    def warm_up(self, *args) -> float:
        """Compile for the shapes of ``args`` if not done yet; returns the seconds spent (0 if warm)."""
        sig = tuple((tuple(np.shape(a)), str(jnp.asarray(a).dtype)) for a in jax.tree.leaves(args[1:]))
        if sig in self._warm:
            return 0.0
        t0 = time.perf_counter()
        jax.block_until_ready(self.fn(*args))
        self._warm.add(sig)
        return time.perf_counter() - t0


@functools.lru_cache(maxsize=16)
def compiled_plan_robot(graphdef, pcfg: TrainedModelConfig, cfg: CoblConfig, world: WorldConfig) -> CompiledRobotPlanner:
    """The compiled per-robot planner for one (model, config, world): built once, reused."""
    return CompiledRobotPlanner(build_plan_robot(graphdef, pcfg, cfg, world))


def sample_fixed_time(planner, key: jax.Array, start, goal, n: int, steps: int | None = None) -> np.ndarray:
    """Unguided samples of a fixed-time model: (n, H, 2) m, waypoint 0 = start, H-1 = goal (to ~1e-6 m)."""
    check_fixed_time_model(planner.config, planner.horizon)
    start = np.asarray(start, np.float32)
    goal = np.asarray(goal, np.float32)
    if start.shape != (2,) or goal.shape != (2,) or not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
        raise ValueError(f"start and goal must be finite (2,) positions in m, got {start.tolist()} and {goal.tolist()}")
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    x = _sample_unguided(planner.graphdef, planner.config, planner.params, planner.schedule(steps),
                         jax.random.split(key, n), jnp.asarray(start), jnp.asarray(goal))
    return np.asarray(x)  # ends as the chain left them (pinned in normalised units; float rounding only)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _sample_unguided(graphdef, pcfg: TrainedModelConfig, params, sched, keys, start, goal):
    x = _sample(nnx.merge(graphdef, params), pcfg, sched, keys, start, goal)
    return start + pcfg.model.position_scale * x


def _sample(model, pcfg: TrainedModelConfig, sched, keys, start, goal, guidance=None, smoother=None):
    """(B, H, 2) normalised fixed-time samples from ``start`` to ``goal`` (2,) m, both ends pinned."""
    mc = pcfg.model
    b = keys.shape[0]
    end = jnp.broadcast_to((goal - start) / mc.position_scale, (b, 2))
    goal_n = jnp.broadcast_to((goal - start) / mc.goal_scale, (b, 2))
    urgency = jnp.full((b,), mc.horizon - 1, jnp.int32)
    pins = jnp.zeros((b, 1, 2), jnp.float32)
    n_pins = jnp.ones((b,), jnp.int32)
    return guided_sample(model, sched, keys, pins=pins, n_pins=n_pins, goal=goal_n, urgency=urgency,
                         horizon=mc.horizon, guidance=guidance, smoother=smoother, clip=pcfg.diffusion.clip_denoised,
                         end_pin=end)


def fixed_time_steps(cfg: CoblConfig, pcfg: TrainedModelConfig) -> int:
    """Denoising steps of the fixed-time sampler; ConfigError when more than the model's training steps."""
    if cfg.steps > pcfg.diffusion.steps:
        raise ConfigError(f"cobl.steps = {cfg.steps} exceeds the model's {pcfg.diffusion.steps} training diffusion steps")
    return cfg.steps


# ----------------------------------------------------------------------------------------------
# One trial
# ----------------------------------------------------------------------------------------------


def plan_paths(scenario, key: jax.Array, world: WorldConfig = WorldConfig(), predictor: str = "perfect", *,
               planner=None, config: CoblConfig | None = None) -> dict:
    """Plan every robot of ONE trial in priority order 0..N-1.

    Returns a dict with "paths" (N, H, 2) m (padding slots hold their start), "status" (N,) int32,
    "any_feasible" (N,) bool, "plans" (list of RobotPlan or None per slot), "planning_s" (total
    wall time of the robot calls, compile excluded) and "compile_s".
    """
    cfg = CoblConfig() if config is None else config
    if not isinstance(cfg, CoblConfig):
        raise ConfigError(f"config: expected a CoblConfig, got {type(cfg).__name__}")
    planner = default_cobl_planner() if planner is None else planner
    check_fixed_time_model(planner.config, cfg.horizon, where=str(getattr(planner, "path", None) or "planner"))
    h = cfg.horizon
    starts = np.asarray(scenario.starts, np.float32)
    goals = np.asarray(scenario.goals, np.float32)
    mask = np.asarray(scenario.robot_mask, bool)
    if starts.ndim != 2 or starts.shape[-1] != 2:
        raise ValueError(f"scenario.starts: expected one trial with shape (N, 2), got {starts.shape}")
    if not (np.all(np.isfinite(starts)) and np.all(np.isfinite(goals))):
        raise ValueError("scenario.starts / scenario.goals contain NaN or infinite values")
    n = starts.shape[0]
    humans, present = get_predictor(predictor)(scenario.crowd, 0, h)
    humans = jnp.asarray(humans, jnp.float32)
    present = jnp.asarray(present, bool)
    fn = compiled_plan_robot(planner.graphdef, planner.config, cfg, world)

    paths = np.repeat(starts[:, None], h, axis=1)  # (N, H, 2)
    status = np.full(n, STATUS_INACTIVE, np.int32)
    any_ok = np.zeros(n, bool)
    done = np.zeros(n, bool)  # higher-priority robots already planned
    plans: list = [None] * n
    total = 0.0
    compile_s = 0.0
    for i in range(n):
        if not mask[i]:
            continue
        args = (planner.params, jax.random.fold_in(key, i), jnp.asarray(starts[i]), jnp.asarray(goals[i]),
                humans, present, jnp.asarray(paths), jnp.asarray(done), scenario.map)
        compile_s += fn.warm_up(*args)
        t0 = time.perf_counter()
        plan = jax.block_until_ready(fn(*args))
        total += time.perf_counter() - t0
        plans[i] = plan
        paths[i] = np.asarray(plan.path)
        any_ok[i] = bool(plan.any_feasible)
        status[i] = STATUS_OK if any_ok[i] else STATUS_NO_FEASIBLE
        done[i] = True
    return {"paths": paths, "status": status, "any_feasible": any_ok, "plans": plans,
            "planning_s": total, "compile_s": compile_s}


def run_trial(scenario, key: jax.Array, world: WorldConfig = WorldConfig(), predictor: str = "perfect", *,
              planner=None, config: CoblConfig | None = None):
    """Plan once with the fixed-time planner and execute: ``(Rollout, planning_times (I,))``.

    The robots follow their 80-waypoint paths, then hold at their goals until step
    ``world.max_iterations * world.execute``. planning_times[0] is the total wall time of all
    robot calls (s, compile excluded), NaN elsewhere (nothing else is planned).
    """
    out = plan_paths(scenario, key, world, predictor, planner=planner, config=config)
    iters = world.max_iterations
    status = np.broadcast_to(out["status"], (iters, out["status"].shape[0])).copy()
    planned_flag = np.zeros(iters, bool)
    planned_flag[0] = True
    rollout = rollout_from_positions(scenario, out["paths"], world, status=status, planned_flag=planned_flag,
                                     solved=np.full(iters, bool(np.all(out["any_feasible"] | ~np.asarray(scenario.robot_mask)))))
    times = np.full(iters, np.nan)
    times[0] = out["planning_s"]
    return rollout, times


DEFAULT_CONFIG = CoblConfig()  # what `--planner cobl` runs (recorded in the evaluation summary)
run_trial.model_path = str(BUNDLED_COBL_MODEL)  # read by mrrd_jax.evaluation for the summary's "model"

__all__ = [
    "DEFAULT_CONFIG",
    "BUNDLED_COBL_MODEL", "CoblConfig", "CoblModelError", "RobotPlan", "build_plan_robot", "cbf_cost",
    "check_fixed_time_model", "compiled_plan_robot", "default_cobl_planner", "fixed_time_steps", "load_cobl_planner", "plan_paths", "robot_cost", "run_trial", "sample_fixed_time",
]
