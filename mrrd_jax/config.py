"""Frozen configuration dataclasses, serialisable to and from JSON.

Every value has a unit in its comment. Defaults follow the paper's conventions (README, "Conventions");
where the paper is silent the default was chosen by measurement (see the docs of each
field and the benchmark files under ``eval/results``).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Type, TypeVar

T = TypeVar("T")


SOLVERS = ("ddpm", "ddim")  # reverse updates of the sampler over its kept steps (mrrd_jax.diffusion.reverse_step)

# Names the command line offers (kept here, in a module without JAX, so ``mrrd-jax --help`` is fast;
# mrrd_jax.evaluation uses the same tuples).
PLANNERS = ("mrrd", "mrrd_sequential", "cobl", "orca")  # --planner (baselines: mrrd_jax.baselines.BASELINES)
MRRD_PLANNERS = ("mrrd", "mrrd_sequential")  # the planners that run the diffusion model
CROWDS = ("ucy", "social_force")  # --crowd
# the predictors mrrd_jax.world.predictors ships (its registry may hold more: register_predictor)
# ("learned", "learned_samples", "learned_blend": the bundled ETH/UCY predictor of mrrd_jax.world.learned,
# its point prediction, its 6 hypotheses per human, and constant velocity plus the share
# mrrd_jax.world.learned.BLEND_WEIGHT of its correction; the weights are loaded on first use)
BUILTIN_PREDICTORS = ("perfect", "constant_velocity", "learned", "learned_samples", "learned_blend")
# --scene: the ETH/UCY recordings a --crowd ucy replay can use (registered in mrrd_jax.data.eth_ucy.SCENES;
# the default evaluation mix is its EVAL_SCENES: zara1, zara2, univ)
REPLAY_SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
# --replay-entry: how a replayed walker enters and leaves the scene. "recorded": present exactly while the
# recording tracked them (they appear and vanish where the annotation starts and stops, often 2-3 m
# inside the 20 m map); "walk": each track is extended at its entry (exit) velocity before (after) the
# recording, from (to) beyond the map's bounds or an obstacle, or until ReplayEntryConfig.lead runs out.
REPLAY_ENTRIES = ("recorded", "walk")


class ConfigError(ValueError):
    """A configuration value or file is invalid."""


@dataclasses.dataclass(frozen=True)
class ReplayEntryConfig:
    """The walk-in / walk-out of ``--replay-entry walk`` (mrrd_jax.world.crowds.walk_in_out)."""

    lead: float = 20.0  # s, longest extension before a track's first recorded position (and after its last)
    outside: float = 2.0  # m, walkers come in from (and go out to) at most this far beyond the map's bounds
    velocity_window: float = 0.4  # s, entry (exit) velocity: mean over the first (last) this long of the track
    max_speed: float = 2.0  # m/s, entry and exit speeds are clipped to this (noisy track ends)

    def __post_init__(self):
        for name in ("lead", "outside", "velocity_window", "max_speed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0.0:
                raise ConfigError(f"replay_entry.{name} must be a number >= 0, got {value!r}")


def _check_fields(cls: Type[Any], data: dict, where: str) -> None:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown} for {cls.__name__}")


def _from_dict(cls: Type[T], data: dict, where: str) -> T:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected an object for {cls.__name__}, got {type(data).__name__}")
    _check_fields(cls, data, where)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        if isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def _sections_from_dict(cls: Type[T], data: dict, where: str) -> T:
    """A config made of config sections (each field a dataclass with a default factory) from a dict."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a JSON object for {cls.__name__}")
    _check_fields(cls, data, where)
    return cls(**{f.name: _from_dict(type(f.default_factory()), data.get(f.name, {}), f"{where}.{f.name}")
                  for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Physical conventions shared by every module: radii, horizons, dt, workspace (the paper's)."""

    dt: float = 0.1  # s, time between waypoints
    horizon: int = 32  # H, waypoints per planned segment (includes the start)
    execute: int = 16  # K, steps executed per segment
    max_iterations: int = 11  # rolling-horizon iterations per trial
    goal_tolerance: float = 0.2  # m, delta: a robot this close to its goal has arrived
    robot_radius: float = 0.15  # m
    human_radius: float = 0.30  # m
    substeps: int = 5  # linear sub-steps between waypoints in every collision check
    workspace: tuple = (-10.0, -10.0, 10.0, 10.0)  # m, (xmin, ymin, xmax, ymax)
    join_blend: int = 0  # steps; a new segment's first waypoints are executed along the cubic Hermite curve
    #                      from the robot's position and velocity to the plan's waypoint join_blend, so the
    #                      join's velocity jump is spread out (:func:`mrrd_jax.rolling.blend_join`). 0: off, the
    #                      plan executed as it is (every run before it; an old plan_config.json reads 0).
    #                      1 would rewrite no waypoint (the curve replaces waypoints 1 .. join_blend - 1), so
    #                      it is refused. The blended steps are not the plan the search checked: PlanConfig
    #                      refuses the blend without the safety layer, which checks every executed step

    def __post_init__(self):
        blend, most = self.join_blend, min(self.execute, self.horizon - 2)  # the curve ends on a planned waypoint
        if isinstance(blend, bool) or not isinstance(blend, int) or not (blend == 0 or 2 <= blend <= most):
            raise ConfigError("world.join_blend must be 0 (off) or an int in 2 .. min(execute, horizon - 2) = "
                              f"{most} steps (1 rewrites no waypoint), got {blend!r}")

    @property
    def robot_robot_distance(self) -> float:
        """m, centre distance below which two robots collide."""
        return 2.0 * self.robot_radius

    @property
    def robot_human_distance(self) -> float:
        """m, centre distance below which a robot and a human collide."""
        return self.robot_radius + self.human_radius


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Temporal U-net over (H, 2) paths, conditioned on step, goal and urgency."""

    horizon: int = 32  # H, path length in waypoints
    base_channels: int = 16  # channels at the finest resolution (measured: ~0.46M params)
    channel_mults: tuple = (1, 2, 4)  # one resolution level per entry; H halves per level
    kernel_size: int = 5  # 1-D convolution width (waypoints)
    groups: int = 8  # GroupNorm groups
    context_dim: int = 64  # width of the context vector injected into every block
    u_min: int = 32  # smallest urgency in the embedding table (waypoints); = H
    u_max: int = 200  # one past the largest urgency (waypoints); = T
    position_scale: float = 4.0  # m; path offsets from the start are divided by this
    goal_scale: float = 10.0  # m; goal offsets from the start are divided by this
    velocity_context: bool = False  # the pinned velocity (waypoint 1 - waypoint 0 of the pinned input) also enters
    #                                 the context vector, not only the inpainted waypoint (issue 14's join; False:
    #                                 the architecture of every model trained before, whose directories say nothing)
    velocity_context_gain: float = 25.0  # the normalised pin displacement x this enters the context (~1 at 1.6 m/s
    #                                      with position_scale 4 m and dt 0.1 s)

    @property
    def num_urgencies(self) -> int:
        return self.u_max - self.u_min


@dataclasses.dataclass(frozen=True)
class DiffusionConfig:
    """DDPM noise schedule and conditioning by inpainting."""

    steps: int = 25  # S, training diffusion steps
    schedule: str = "cosine"  # "cosine" (Nichol & Dhariwal) or "linear"
    beta_start: float = 1e-4  # linear schedule only
    beta_end: float = 0.02  # linear schedule only
    pinned: int = 2  # most leading waypoints fixed to known values (1: start; 2: start + velocity)
    p_velocity: float = 0.5  # training: probability that a window pins 2 waypoints (velocity known)
    clip_denoised: float = 0.0  # clip predicted x0 to +-this (normalised units); 0 disables
    pin_goal: bool = False  # fixed-time models: the LAST waypoint is pinned to the goal too (training
    #                         windows then end exactly at their goal; it is excluded from the loss)
    early_loss_weight: float = 0.0  # training: extra loss weight on the first free waypoints after the pins,
    #                                 1 + this at the first, falling linearly to 1 over early_loss_span (0: the
    #                                 plain loss, bit for bit); what a segment's join is sampled from
    early_loss_span: int = 4  # waypoints over which that extra weight falls to 0
    p_velocity_context: float = 0.5  # training, models with model.velocity_context: share of the velocity-pinned
    #                                  windows whose velocity also enters the context (n_pins 3; the others 2)

    def __post_init__(self):
        if not 0.0 <= self.p_velocity <= 1.0:
            raise ConfigError(f"diffusion.p_velocity must be in [0, 1], got {self.p_velocity!r}")
        if not 0.0 <= self.p_velocity_context <= 1.0:
            raise ConfigError(f"diffusion.p_velocity_context must be in [0, 1], got {self.p_velocity_context!r}")
        if not self.early_loss_weight >= 0.0:
            raise ConfigError(f"diffusion.early_loss_weight must be >= 0, got {self.early_loss_weight!r}")
        if isinstance(self.early_loss_span, bool) or not isinstance(self.early_loss_span, int) or self.early_loss_span < 1:
            raise ConfigError(f"diffusion.early_loss_span must be an int >= 1, got {self.early_loss_span!r}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings for `mrrd_jax.train`."""

    steps: int = 16000
    batch_size: int = 128  # measured: more windows/s on 2 CPU cores than 256
    learning_rate: float = 2e-4
    warmup_steps: int = 500
    weight_decay: float = 1e-4
    grad_clip: float = 1.0  # global gradient-norm clip
    ema_decay: float = 0.999
    seed: int = 0
    log_every: int = 100  # steps between progress-bar / history updates
    val_every: int = 1000  # steps between validation-loss evaluations
    val_batches: int = 8  # batches of held-out windows per validation
    checkpoint_every: int = 1000  # steps between orbax checkpoints
    max_to_keep: int = 2  # checkpoints kept on disk
    max_turn_deg: float = 180.0  # deg, random rotation range for augmentation (+-)
    balance_urgency: bool = True  # draw u uniformly first, then a window that reaches it


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Guided sampling over robots x urgencies (paper "Denoising and Guidance", "Model Inference").

    Guidance rule (documented deviation from the printed Eq. 2, which *adds* the gradient of a
    cost): at each guided step the posterior mean moves *down* the cost gradient,
    ``mean -= step_m * clip(grad_world J)``, with the gradient taken of J on the path in metres
    and clipped per waypoint to norm 1, so ``guidance_step`` is the largest move of one waypoint
    in metres per inner step. With ``scale_by_variance`` the step is also multiplied by the
    posterior variance, as printed in the paper.
    """

    samples: int = 16  # B, urgencies per robot: B = 8 is 2x faster with the same per-sample feasibility
    #                    (eval/results/bench_sampler_sweep.json), but in 9-robot UCY rollouts (20 trials,
    #                    tuning seed 1000) B = 16 cut R-H from 0.35 to 0.10: safety wins the default
    steps: int = 4  # S at sampling time (respaced from the training steps). 4 with x0_clip = 1.5: per-sample
    #                 infeasibility 14 % vs 19 % at the former S = 10 unclipped (tuning seed 500), and on the
    #                 15-robot tuning cell (seed 1000, 30 trials) R-H 0.00 / SR 1.00 vs 0.10 / 0.90, at ~40 % of
    #                 the time (eval/results/bench_sampler.json sweep, eval/results/tune_steps.json)
    solver: str = "ddpm"  # reverse update over the S kept steps: "ddpm" (ancestral) or "ddim" (mrrd_jax.diffusion);
    #                       DDIM measured no better than DDPM once x0 is clipped (same sweep)
    ddim_eta: float = 0.0  # DDIM only: 0 deterministic, 1 the DDPM variance
    x0_clip: float | None = 1.5  # clip of the predicted x0 to +-this (normalised units: 1.5 x position_scale = 6 m
    #                              from the start per axis; the fastest urgency asks for ~4 m, 1.3 m/s x 3.1 s);
    #                              None: the model's diffusion.clip_denoised; 0: no clip. The last training step has alpha_bar = 4e-6, so the unclipped x0 estimate of a
    #                              respaced first step amplifies the model's error ~500x: at S = 4 unclipped, 71 %
    #                              of samples were infeasible, clipped 14 %
    guidance_step: float = 0.1  # m per inner guidance step and waypoint (after clipping)
    guidance_inner_steps: int = 2  # gradient steps per guided denoising step
    guide_fraction: float = 0.5  # guide only the last fraction of the denoising steps
    final_guidance_steps: int = 4  # gradient-only steps on the finished sample (no model call)
    scale_by_variance: bool = False  # multiply the step by the posterior variance (paper's Eq. 2)
    smoothing: float = 50.0  # lambda of the second-difference (Whittaker) smoother applied to every
    #                          sample before the feasibility check; 0 disables. Raw samples carry
    #                          ~1 cm of waypoint jitter (mean |acc| ~3.8 m/s^2 vs 0.46 in the data);
    #                          10 gives ~0.24 m/s^2 (measured; see the sampler docs). 50 since December
    #                          2026 (the smooth motion; 10 in ``sharp_motion``): on the walk-in tuning cells
    #                          (seeds 1000, 1002, 1003; eval/results/tune_smooth_walk.json), with the other
    #                          smooth settings, executed Acc 0.63 / 0.62 / 0.59 at 30 -> 0.60 / 0.59 / 0.57
    #                          at 50, all arrived the same; 80 lost 0.15 of all-arrived on seed 1000
    smoothing_start_boost: float = 0.0  # extra smoothing weight on the second differences next to the pinned
    #                                     start, w_i = 1 + boost * exp(-i / decay) (denoiser.smoothing_matrices)
    smoothing_start_decay: float = 3.0  # waypoints, decay of that extra weight
    warm_start_weight: float = 3.0  # warm start from the previous plan (soft inpainting in the smoother): the
    #                                 free waypoint t of every sample is also pulled toward the previous plan's
    #                                 unexecuted remainder, shifted to the robot's position, with data weight
    #                                 c_t = weight * exp(-(t - 2) / warm_start_decay), 0 past the remainder;
    #                                 0 disables (``sharp_motion``). Applies where the segment has a prior
    #                                 (SegmentState.prior_path). 3 since December 2026: with smoothing 30 on the
    #                                 walk-in tuning cells (eval/results/tune_smooth_walk.json) Acc -3 to -5 %
    warm_start_decay: float = 3.0  # waypoints, decay of that pull. On the recorded-entry tuning cells (seeds
    #                                1000-1002, eval/results/tune_smooth.json) weight 3 alone cut Acc by ~8 % but
    #                                lowered all-arrived, and a longer pull (decay 8) made the joins worse
    start_acceleration: float = 2.0  # m/s^2; every sample that starts faster than the robot moves (from rest, in
    #                                  the first horizon or after a hold, or after the safety layer slowed it)
    #                                  is retimed so its speed grows from the robot's to its own at about this
    #                                  rate (max_speed / this seconds from rest), instead of jumping at the first
    #                                  free waypoint (:func:`mrrd_jax.sampler.retime_start`); 0: off
    #                                  (``sharp_motion``, the planner before December 2026)
    join_weight: float = 0.0  # waypoints of urgency per m/s^2: the selection also ranks feasible samples by their
    #                           acceleration at the join, the mean |second difference| / dt^2 centred at the
    #                           first three waypoints after the start (the pinned velocity against the sample's
    #                           own), as if that many waypoints slower (:func:`mrrd_jax.sampler.choose_samples`):
    #                           plans that continue the executed motion instead of kinking at the join.
    #                           0: off (the fastest feasible sample, the paper's rule), the default: on the
    #                           walk-in tuning cell (seed 1000, 15 robots, constant velocity; eval/results/
    #                           tune_smooth_walk.json) weight 5 / 15 cut Acc by only 1 / 4 % and lowered all
    #                           arrived by 0.05 / 0.25 (the smoother joins belong to slower samples)
    finish_speed: float | None = None  # m/s; a sample that reaches the goal within the segment (urgency H) is also
    #                            tried driven faster along its own route: from the robot's speed up to this,
    #                            braking to finish_arrival_speed at the goal tolerance (:func:`mrrd_jax.sampler.
    #                            retime_finish`), and that copy is taken where it is feasible too. Without it
    #                            the last metres are slow: urgency cannot go below H, so such a sample takes the
    #                            whole 3.1 s segment and the robot covers half the remaining distance per
    #                            executed 1.6 s (0.3 m/s at 1 m). None (default): max_speed; 0: off (the
    #                            planner before December 2026)
    finish_acceleration: float = 1.0  # m/s^2, the speed-up and the braking of that faster reading
    finish_smoothing: bool = True  # the faster reading is smoothed again like every sample (the route's small
    #                                wiggles cost an acceleration that grows with the square of the pace)
    finish_reach: float = 0.0  # m; a sample that ends outside the goal tolerance but within this of the goal is also
    #                            tried bent onto it (every free waypoint shifted toward the goal by a weight growing
    #                            linearly from 0 at the pinned waypoint 1 to 1 at the end, :func:`mrrd_jax.sampler.
    #                            bend_to_goal`) and then given the final approach; taken where that copy is
    #                            feasible. The model's end lands 0.1-0.3 m from the goal it is conditioned on, and a
    #                            robot whose samples all end just outside the 0.2 m tolerance creeps half of what is
    #                            left per plan and can end a trial 0.22 m away. 0: off (the default)
    context_urgency: float | None = None  # models with model.velocity_context: a sample of urgency above this (waypoints)
    #                                     is drawn with the pinned velocity in the model's context (n_pins 3), so it
    #                                     continues the robot's motion; one at or below it, which should reach the
    #                                     goal within the segment, without (n_pins 2: such a model walks on past a
    #                                     goal at the speed it is given, as people do). None: the model's horizon H
    finish_pass: bool = False  # finish_reach also takes a sample whose route passes within finish_reach of the goal
    #                          and goes on (its closest waypoint, not only its end): cut there, held, bent onto the
    #                          goal and given the final approach (:func:`mrrd_jax.sampler.cut_at_closest`). A model
    #                          that continues the pinned velocity (ModelConfig.velocity_context) walks on past a
    #                          goal as people do; False: only the end counts (the default)
    finish_arrival_speed: float = 0.3  # m/s, its speed over the last goal-tolerance metres of route (the execution
    #                                    stops a robot where it comes within the tolerance: a stop from this speed)
    weight_constraint: float = 1.0  # lambda for the CBS sphere constraints
    weight_human: float = 3.0  # lambda for the human distance cost
    weight_obstacle: float = 3.0  # lambda for the obstacle cost
    human_r_in: float = 0.1  # m, human core radius of the guidance cost (squared penalty below it)
    human_r_out: float = 0.7  # m, human close radius of the guidance cost (linear penalty below it)
    human_top_m: int = 3  # humans counted per step in the guidance cost, weighted top_m .. 1
    obstacle_kappa: float = 1.0  # 1/m^2, 1 / sigma_coll^2 of the obstacle cost (sigma_coll = 1 m)
    obstacle_margin: float = 0.2  # m, M_coll: the obstacle cost starts at SDF < robot radius + this (paper: 0.02;
    #                               0.2 measured better: eval/bench_sampler.py, guidance tuning seeds 900+)
    constraint_radius: float = 0.9  # m, r of a sphere constraint
    constraint_half_window: int = 4  # steps, t0 of a sphere constraint
    constraint_slots: int = 8  # C, sphere constraints a robot can hold in one search
    speed_limit: float = 2.5  # m/s; a sample with any step faster than this is infeasible (a robot
    #                           limit; the soak run saw rare 3.3 m/s steps without it)
    plan_speed_limit: float | None = None  # m/s; a sample with a free step faster than this is infeasible
    #                                        (None: ``speed_limit``). Below the robot's limit it keeps the
    #                                        plans at a walking pace and leaves the safety layer the rest
    urgency_lambda: float = 10.0  # waypoints per metre for u_min near the goal
    delta_close: float = 4.0  # m; u_min = lambda * min(|s - g|, delta_close)
    max_speed: float = 1.3  # m/s; u_min is raised to |s - g| / (max_speed * dt) so the fastest sample
    #                         never asks for more than a brisk walk (None-equivalent: a large value).
    #                         The paper's rule alone asks for 2.5 m/s toward a 10 m goal (u = 40),
    #                         faster than any walker in the training data.
    prediction_margin_rate: float = 0.0  # m/s; feasibility asks for the robot-human distance plus this rate times
    #                                      the look-ahead time (an uncertain prediction: constant_velocity)
    human_hypotheses: int = 1  # K: the predicted humans are K hypotheses per human, rows sample-major (row s * M + i,
    #                            the "learned" predictor's layout); used by human_collision_share only
    human_collision_share: float = 0.0  # with K > 1: a sample collides with a human when MORE than this share of
    #                                     its K hypotheses come within the collision distance (0: any one, the
    #                                     union of the hypotheses; 0.5: a majority). Guidance costs every row.
    escape_distance: float = 1.0  # m; a robot at its goal that a predicted human would walk into samples
    #                               toward a point this far aside of the human's line (0: sample toward the goal)
    goal_relief: float | None = 0.1  # m (0.1 by default since 2026-12-25; None: off). A human near a robot's goal stops
    #                                   repelling the samples of that robot from the goal itself: at each step human
    #                                   j's close radius for it becomes |human_j - goal|, kept within [collision
    #                                   distance + this value, human_r_out] (:func:`mrrd_jax.costs.
    #                                   goal_relieved_radius`), so the goal costs no guidance penalty from any human
    #                                   at least that far from it. Without it a goal within human_r_out - tolerance
    #                                   (0.5 m) of a standing human is unreachable: the guidance pushes every sample's
    #                                   end out of the arrival disc and the robot waits beside him to the end of the
    #                                   trial. 0.1 gives the safety layer's clearance (0.55 m, SafetyConfig.human_margin);
    #                                   None is the planner before 2026-12-25 (FORMER_ARRIVAL)
    parked_yield: bool = True  # True (the default since 2026-12-25): the search may constrain a robot parked at its goal
    #                             (without it that child is dropped: a parked robot only holds), and a parked robot
    #                             whose holding breaks one of its sphere constraints steps aside, sampling toward a
    #                             point escape_distance m to the side of the robot that needs its place
    #                             (sampler.yield_points), and is pulled back by its goal next segment; among nodes
    #                             with equally many collisions the search pops the one with the lower total urgency
    #                             (the faster robots) first, so a robot that would crawl behind a parked one is let
    #                             through instead. False is the planner before 2026-12-25 (FORMER_ARRIVAL)

    @property
    def finish_pace(self) -> float:
        """m/s, the cruise speed of the final approach (finish_speed, None: max_speed; 0: off)."""
        return self.max_speed if self.finish_speed is None else float(self.finish_speed)

    def __post_init__(self):
        if not (self.smoothing_start_boost >= 0.0 and self.smoothing_start_decay > 0.0):
            raise ConfigError("sampler.smoothing_start_boost must be >= 0 and smoothing_start_decay > 0, got "
                              f"{self.smoothing_start_boost}, {self.smoothing_start_decay}")
        if not (self.warm_start_weight >= 0.0 and self.warm_start_decay > 0.0):
            raise ConfigError("sampler.warm_start_weight must be >= 0 and warm_start_decay > 0, got "
                              f"{self.warm_start_weight}, {self.warm_start_decay}")
        if self.plan_speed_limit is not None and not self.plan_speed_limit > 0.0:
            raise ConfigError(f"sampler.plan_speed_limit must be None or > 0 m/s, got {self.plan_speed_limit}")
        if self.finish_speed is not None and not self.finish_speed >= 0.0:
            raise ConfigError(f"sampler.finish_speed must be None or >= 0 m/s, got {self.finish_speed}")
        if not self.finish_arrival_speed > 0.0:
            raise ConfigError(f"sampler.finish_arrival_speed must be > 0 m/s, got {self.finish_arrival_speed}")
        if self.context_urgency is not None and (isinstance(self.context_urgency, bool)
                                                 or not isinstance(self.context_urgency, (int, float))
                                                 or not self.context_urgency >= 0):
            raise ConfigError(f"sampler.context_urgency must be None or a number of waypoints >= 0, "
                              f"got {self.context_urgency!r}")
        if not self.finish_reach >= 0.0:
            raise ConfigError(f"sampler.finish_reach must be >= 0 m, got {self.finish_reach!r}")
        if self.finish_pass and not self.finish_reach > 0.0:
            raise ConfigError("sampler.finish_pass takes samples that pass within finish_reach of the goal: set "
                              f"finish_reach > 0 m too (got {self.finish_reach!r})")
        if not self.finish_acceleration > 0.0:
            raise ConfigError(f"sampler.finish_acceleration must be > 0 m/s^2, got {self.finish_acceleration}")
        if isinstance(self.join_weight, bool) or not self.join_weight >= 0.0:
            raise ConfigError(f"sampler.join_weight must be >= 0 (urgency waypoints per m/s^2), got {self.join_weight!r}")
        if not self.start_acceleration >= 0.0:
            raise ConfigError(f"sampler.start_acceleration must be >= 0 m/s^2, got {self.start_acceleration}")
        if not self.prediction_margin_rate >= 0.0:
            raise ConfigError(f"sampler.prediction_margin_rate must be >= 0 m/s, got {self.prediction_margin_rate}")
        if not self.escape_distance >= 0.0:
            raise ConfigError(f"sampler.escape_distance must be >= 0 m, got {self.escape_distance}")
        if not isinstance(self.parked_yield, bool):
            raise ConfigError(f"sampler.parked_yield must be True or False, got {self.parked_yield!r}")
        if self.goal_relief is not None and (isinstance(self.goal_relief, bool) or not self.goal_relief >= 0.0):
            raise ConfigError(f"sampler.goal_relief must be None (off) or >= 0 m above the collision distance, "
                              f"got {self.goal_relief!r}")
        if isinstance(self.human_hypotheses, bool) or not isinstance(self.human_hypotheses, int) or self.human_hypotheses < 1:
            raise ConfigError(f"sampler.human_hypotheses must be an int >= 1, got {self.human_hypotheses!r}")
        if not 0.0 <= self.human_collision_share < 1.0:
            raise ConfigError(f"sampler.human_collision_share must be in [0, 1), got {self.human_collision_share!r}")
        if self.samples < 1:
            raise ConfigError(f"sampler.samples must be >= 1, got {self.samples}")
        if self.steps < 1:
            raise ConfigError(f"sampler.steps must be >= 1, got {self.steps}")
        if self.solver not in SOLVERS:
            raise ConfigError(f"sampler.solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.x0_clip is not None and not self.x0_clip >= 0.0:
            raise ConfigError(f"sampler.x0_clip must be None or >= 0, got {self.x0_clip}")
        if not 0.0 <= self.ddim_eta <= 1.0:
            raise ConfigError(f"sampler.ddim_eta must be in [0, 1], got {self.ddim_eta}")
        if not 0.0 <= self.guide_fraction <= 1.0:
            raise ConfigError(f"sampler.guide_fraction must be in [0, 1], got {self.guide_fraction}")
        if self.constraint_slots < 1:
            raise ConfigError(f"sampler.constraint_slots must be >= 1, got {self.constraint_slots}")
        if self.human_top_m < 1:
            raise ConfigError(f"sampler.human_top_m must be >= 1, got {self.human_top_m}")


class _JsonSections:
    """to_dict / to_json / from_dict / from_json of a config made of config sections (each field a
    dataclass with a default factory): what is stored as JSON beside trained weights."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config"):
        return _sections_from_dict(cls, data, where)

    @classmethod
    def from_json(cls, text: str, where: str = "config"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{where}: not valid JSON ({exc})") from exc
        return cls.from_dict(data, where)


@dataclasses.dataclass(frozen=True)
class TrainedModelConfig(_JsonSections):
    """Everything needed to rebuild a trained model: stored as JSON next to every checkpoint.

    (Not to be confused with :class:`PlanConfig`, the settings of one planning call.)
    """

    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = dataclasses.field(default_factory=DiffusionConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)


def replace(cfg: T, **changes: Any) -> T:
    """`dataclasses.replace` re-exported for convenience."""
    return dataclasses.replace(cfg, **changes)


@dataclasses.dataclass(frozen=True)
class CBSConfig:
    """Bounds of the conflict-based search over sphere constraints (paper Alg. 2, `mrrd_jax.cbs`).

    The search stops at the first node with zero robot-robot collisions, when no open node is
    left, after ``max_expansions`` expansions, or (Python driver only) when ``time_budget_s``
    has elapsed. It never raises and never loops forever: an unsolved search falls back to the
    best node found, where robots still in conflict hold their position.
    """

    max_expansions: int = 24  # most nodes expanded (each expansion = one 2-row diffusion call)
    node_capacity: int = 64  # K, node slots in the tree; >= 1 + 2 * max_expansions never drops a child
    time_budget_s: float | None = None  # s, wall-clock cap of the Python driver (None: no cap); ignored when compiled
    rescue_rounds: int = 2  # root: redraws of the samples of robots with no feasible sample (cbs.rescue_infeasible)
    rescue_capacity: int = 2  # robots redrawn per rescue sampler call (only the needy robots are sampled; under vmap a
    #                           rescue then costs 2 robots' samples per trial, not N's)

    def __post_init__(self):
        if isinstance(self.max_expansions, bool) or not isinstance(self.max_expansions, int) or self.max_expansions < 0:
            raise ConfigError(f"cbs.max_expansions must be an int >= 0, got {self.max_expansions!r}")
        if isinstance(self.node_capacity, bool) or not isinstance(self.node_capacity, int) or self.node_capacity < 1:
            raise ConfigError(f"cbs.node_capacity must be an int >= 1, got {self.node_capacity!r}")
        if self.time_budget_s is not None and not (float(self.time_budget_s) > 0.0):
            raise ConfigError(f"cbs.time_budget_s must be > 0 or None, got {self.time_budget_s!r}")
        if isinstance(self.rescue_rounds, bool) or not isinstance(self.rescue_rounds, int) or self.rescue_rounds < 0:
            raise ConfigError(f"cbs.rescue_rounds must be an int >= 0, got {self.rescue_rounds!r}")
        if (isinstance(self.rescue_capacity, bool) or not isinstance(self.rescue_capacity, int)
                or self.rescue_capacity < 1):
            raise ConfigError(f"cbs.rescue_capacity must be an int >= 1, got {self.rescue_capacity!r}")


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """The reactive safety layer run at every executed step (:mod:`mrrd_jax.safety`).

    It keeps each robot's next step as close to its plan as the humans it OBSERVES now (no
    prediction), the other robots and the obstacles allow. ``enabled=False`` executes the plans
    exactly as before the layer existed (bit for bit).
    """

    enabled: bool = True  # run the layer at every executed step
    look_ahead: float = 1.0  # s, tau: velocities that would meet a human / robot within this are avoided
    human_margin: float = 0.1  # m, added to the robot-human collision distance (0.45 m)
    robot_margin: float = 0.05  # m, added to the robot-robot collision distance (0.30 m)
    obstacle_margin: float = 0.05  # m, added to the robot radius for the obstacle clearance
    obstacle_time: float = 0.3  # s, the SDF may approach its clearance at most at (sdf - clearance) / this
    max_acceleration: float = 8.0  # m/s^2, |v_next - v_now| / dt. Tuning seed 1000 (15 robots, UCY, constant-velocity
    #                                prediction, 20 trials; eval/results/tune_safety.json): R-H 0.70 without the layer,
    #                                0.40 at 5 m/s^2, 0.30 at 8; collisions with a human seen for more than 0.2 s
    #                                (rh_seen) 0.65 -> 0.05 -> 0.00. The plans themselves reach ~4 m/s^2 at their joins
    gentle_acceleration: float | None = None  # m/s^2 (None: off). Each step is first solved with this acceleration
    #                                           limit instead of max_acceleration; that answer is taken where every
    #                                           constraint holds within it, else the one with max_acceleration.
    #                                           A reaction then uses the hard limit only where the gentle one cannot
    #                                           keep the robot safe, and a plan step that kinks harder (a join) is
    #                                           eased in over a few steps
    max_speed: float | None = 1.8  # m/s, the fastest the layer moves a robot (the plans keep to a walking
    #                                1.3, SamplerConfig.max_speed; the layer's side step and return are what
    #                                went faster, up to the robot's 2.5 m/s). None: SamplerConfig.speed_limit
    #                                (``sharp_motion``)
    human_neighbours: int = 8  # nearest observed humans given a constraint
    robot_neighbours: int = 4  # nearest other robots given a constraint
    obstacle_neighbours: int = 2  # nearest obstacles given a constraint
    side_step_speed: float = 1.0  # m/s; where the plan's next step runs against an observed walker's constraint
    #                               while he comes at the robot, the nominal becomes the robot's motion along
    #                               his heading plus this much out of his path (:func:`mrrd_jax.safety.side_step`),
    #                               so the robot slips out of his way instead of being pushed ahead of him
    #                               (ORCA alone backs it off at his speed, step after step). 1.0 on tuning seeds
    #                               1000-1002 (12-15 robots, walk-in UCY, constant velocity, 70 trials;
    #                               eval/results/tune_side_step.json): R-H 0.10/0.05/0.03 -> 0.00 in all three,
    #                               all arrived 0.75/0.85/0.67 -> 0.80/0.75/0.60. 0: off (--side-step off)
    inertia: float = 0.0  # weight of the velocity change in the layer's objective (dimensionless): where the
    #                       plan's step is not admissible, the layer minimises |v - v_nom|^2 + inertia |v - v_now|^2
    #                       (the admissible velocity nearest (v_nom + inertia v_now) / (1 + inertia)) instead of
    #                       |v - v_nom|^2 alone, so a constraint that switches on does not swing the robot to
    #                       the far edge of what it allows in one step. An admissible step is still taken as it
    #                       is, and every constraint is the same. 0: off, the default: on the walk-in tuning
    #                       cell (seed 1000, 15 robots, constant velocity; eval/results/tune_smooth_walk.json)
    #                       1 / 3 cut Acc by under 1.5 % and lowered all arrived by 0.10 / 0.15
    return_speed: float = 0.5  # m/s, once every robot has arrived (nothing is planned) a robot the layer moved
    #                            walks back to its goal at this speed
    return_time: float | None = 0.5  # s; once the layer has put a robot off its plan, each later step asks
    #                                   for the plan's own step plus the offset divided by this time (a
    #                                   proportional return with the plan as feed-forward); None
    #                                   (``sharp_motion``): the whole offset at the next step (the plan's next
    #                                   position itself), which makes robots dash back at up to 2.5 m/s

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"safety.enabled must be a bool, got {self.enabled!r}")
        for name in ("look_ahead", "obstacle_time", "max_acceleration", "return_speed"):
            if not float(getattr(self, name)) > 0.0:
                raise ConfigError(f"safety.{name} must be > 0, got {getattr(self, name)!r}")
        if self.gentle_acceleration is not None and (isinstance(self.gentle_acceleration, bool) or not (
                0.0 < self.gentle_acceleration <= self.max_acceleration)):
            raise ConfigError(f"safety.gentle_acceleration must be None (off) or in (0, max_acceleration = "
                              f"{self.max_acceleration}] m/s^2, got {self.gentle_acceleration!r}")
        for name in ("human_margin", "robot_margin", "obstacle_margin"):
            if not float(getattr(self, name)) >= 0.0:
                raise ConfigError(f"safety.{name} must be >= 0 m, got {getattr(self, name)!r}")
        if isinstance(self.inertia, bool) or not float(self.inertia) >= 0.0:
            raise ConfigError(f"safety.inertia must be >= 0 (a weight, no unit), got {self.inertia!r}")
        if not float(self.side_step_speed) >= 0.0:
            raise ConfigError(f"safety.side_step_speed must be >= 0 m/s, got {self.side_step_speed!r}")
        if self.return_time is not None and not float(self.return_time) > 0.0:
            raise ConfigError(f"safety.return_time must be None or > 0 s, got {self.return_time!r}")
        if self.max_speed is not None and not float(self.max_speed) > 0.0:
            raise ConfigError(f"safety.max_speed must be None or > 0 m/s, got {self.max_speed!r}")
        for name in ("human_neighbours", "robot_neighbours", "obstacle_neighbours"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"safety.{name} must be an int >= 1, got {value!r}")


@dataclasses.dataclass(frozen=True)
class PlanConfig:
    """Everything ``plan_segment`` needs besides the model: sampler, search bounds, world conventions.

    ``safety`` is the execution's reactive layer (used by the rollouts, not by ``plan_segment``).
    """

    sampler: SamplerConfig = dataclasses.field(default_factory=SamplerConfig)
    cbs: CBSConfig = dataclasses.field(default_factory=CBSConfig)
    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)
    safety: SafetyConfig = dataclasses.field(default_factory=SafetyConfig)

    def __post_init__(self):
        for name, cls in (("sampler", SamplerConfig), ("cbs", CBSConfig), ("world", WorldConfig),
                          ("safety", SafetyConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"PlanConfig.{name}: expected a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.world.join_blend and not self.safety.enabled:
            # the curve leaves the checked plan (0.23 m on a reversal at 1 m/s with 8 steps) and can pass
            # its speed: only the layer, which checks every executed step, keeps it clear of anyone
            raise ConfigError(f"world.join_blend = {self.world.join_blend} needs the safety layer (safety.enabled): "
                              "the blended steps are not the plan the search checked")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config") -> "PlanConfig":
        """Inverse of :meth:`to_dict`; missing sections and fields take their defaults."""
        return _sections_from_dict(cls, data, where)


PREDICTOR_DECODERS = ("latent", "multihead")  # PredictorModelConfig.decoder


@dataclasses.dataclass(frozen=True)
class PredictorModelConfig:
    """The learned human motion predictor's network (``mrrd_jax.world.learned``)."""

    obs_steps: int = 10  # observed positions per human (the current one included)
    pred_steps: int = 32  # predicted positions after the current one
    dt: float = 0.1  # s, spacing of observed and predicted positions
    neighbours: int = 8  # nearest other humans (present now, within neighbour_radius) fed to the encoder
    neighbour_radius: float = 4.0  # m
    hidden: int = 128  # width of every hidden layer
    latent: int = 16  # size of the latent z of the "latent" decoder
    decoder: str = "latent"  # "latent": z ~ N(0, I) decoded with the history (best-of-K loss); "multihead": `heads` fixed hypotheses
    heads: int = 20  # hypotheses of the "multihead" decoder
    position_scale: float = 2.0  # m, network inputs and outputs are divided by this
    heading_speed: float = 0.2  # m/s, below it a human's frame is not rotated to its heading

    def __post_init__(self):
        for name in ("obs_steps", "pred_steps", "neighbours", "hidden", "latent", "heads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"predictor.model.{name} must be an int >= 1, got {value!r}")
        if self.obs_steps < 2:
            raise ConfigError(f"predictor.model.obs_steps must be >= 2 (a velocity needs two), got {self.obs_steps}")
        for name in ("dt", "neighbour_radius", "position_scale"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
                raise ConfigError(f"predictor.model.{name} must be > 0, got {value!r}")
        if self.decoder not in PREDICTOR_DECODERS:
            raise ConfigError(f"predictor.model.decoder must be one of {PREDICTOR_DECODERS}, got {self.decoder!r}")


@dataclasses.dataclass(frozen=True)
class PredictorTrainConfig:
    """Optimisation settings of ``mrrd_jax.predictor_train``."""

    steps: int = 6000
    batch_size: int = 256
    learning_rate: float = 1e-3
    warmup_steps: int = 200
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    samples: int = 20  # K of the best-of-K (variety) loss of the latent decoder
    point_weight: float = 1.0  # weight of the point prediction's displacement loss
    short_history: float = 0.2  # probability that an example's history is cut to 1 .. obs_steps - 1 steps
    flip: bool = True  # mirror half of the examples (left-right): walking has no handedness to learn
    seed: int = 0
    log_every: int = 100
    val_every: int = 500
    checkpoint_every: int = 1000
    max_to_keep: int = 2

    def __post_init__(self):
        for name in ("steps", "batch_size", "samples", "log_every", "val_every", "checkpoint_every", "max_to_keep"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"predictor.train.{name} must be an int >= 1, got {value!r}")
        if not 0.0 <= self.short_history <= 1.0:
            raise ConfigError(f"predictor.train.short_history must be in [0, 1], got {self.short_history!r}")


@dataclasses.dataclass(frozen=True)
class PredictorConfig(_JsonSections):
    """Everything needed to rebuild a trained predictor: stored as JSON next to its weights."""

    model: PredictorModelConfig = dataclasses.field(default_factory=PredictorModelConfig)
    train: PredictorTrainConfig = dataclasses.field(default_factory=PredictorTrainConfig)


# the execution presets of ``mrrd-jax eval --motion``: "smooth" is the default configuration itself,
# "sharp" the motion before December 2026 (:func:`sharp_motion`), "continuous" the smooth motion planned
# with the bundled velocity-context model (:func:`continuous_motion`, mrrd_jax.planner.VELOCITY_MODEL)
MOTIONS = ("smooth", "sharp", "continuous")
# What the continuous motion changes in the sampler besides the model: a sample that passes within 0.5 m
# of the goal and walks on is cut there and given the final approach (the velocity-context model keeps its
# pace past a goal, as people do). Measured on the walk-in tuning cells, seeds 1000 / 1002 / 1003
# (eval/results/tune_join_model.json).
CONTINUOUS_MOTION = {"sampler": {"finish_reach": 0.5, "finish_pass": True}}
# The arrival aids' values before they became the default (2026-12-25): no goal relief and no
# parked yield. A saved plan configuration without these fields ran so (evaluation.upgraded_plan_config);
# `mrrd-jax eval --goal-relief off --parked-yield off` runs so. Chosen on the tuning seeds
# (eval/results/tune_arrival.json, rows "reliefyield"); the seed-0 tables: README, "Arrival aids".
FORMER_ARRIVAL = {"sampler": {"goal_relief": None, "parked_yield": False}}

# What the sharp motion gives back, section -> field -> value: every default that the smooth motion changed.
# A plan configuration saved before a field existed ran with this value (mrrd_jax.evaluation reads it so).
SHARP_MOTION = {"sampler": {"smoothing": 10.0, "warm_start_weight": 0.0, "start_acceleration": 0.0},
                "safety": {"return_time": None, "max_speed": None}}


def sharp_motion(config: "PlanConfig") -> "PlanConfig":
    """``config`` with the motion of the planner before December 2026 (``--motion sharp``): the
    settings of :data:`SHARP_MOTION` (Whittaker smoothing 10, no warm start, no retimed start, the
    fastest feasible sample whatever its join, and a safety layer that snaps a moved robot back to
    its plan at up to the robot's 2.5 m/s with 8 m/s^2). Every other field is kept. Executed paths
    then reach about 1.0 m/s^2 of mean |acceleration|, 8 m/s^2 at the 99th percentile and 2.5 m/s
    (eval/results/tables/COMPARISON_smooth.md); it reproduces the tables made before the change.
    """
    return dataclasses.replace(
        config, sampler=dataclasses.replace(config.sampler, **SHARP_MOTION["sampler"]),
        safety=dataclasses.replace(config.safety, **SHARP_MOTION["safety"]))


def without_arrival_aids(config: "PlanConfig") -> "PlanConfig":
    """``config`` with the values of :data:`FORMER_ARRIVAL` (no goal relief, no parked yield: ``mrrd-jax
    eval --goal-relief off --parked-yield off``), the planner of every table made before 2026-12-25. Every
    other field is kept."""
    return dataclasses.replace(config, sampler=dataclasses.replace(config.sampler, **FORMER_ARRIVAL["sampler"]))


def continuous_motion(config: "PlanConfig") -> "PlanConfig":
    """``config`` with the sampler settings of :data:`CONTINUOUS_MOTION`, for planning with a model
    trained with ``ModelConfig.velocity_context`` (``--motion continuous``; the bundled one is
    ``mrrd_jax.planner.VELOCITY_MODEL``, load it with ``load_planner(VELOCITY_MODEL)``). Every other
    field is kept: it is the smooth motion otherwise.
    """
    return dataclasses.replace(config, sampler=dataclasses.replace(config.sampler, **CONTINUOUS_MOTION["sampler"]))
