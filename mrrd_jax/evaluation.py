"""``mrrd-jax eval`` / :func:`evaluate`: many trials of one setting, metrics from executed trajectories, result files.

Every trial runs the rolling-horizon loop from Python (``rollout_host``) so each horizon's
planning call is timed (compile excluded: all programs are warmed up on the first scenario
before timing). Trials are written as they finish (``DIR/trials/NNNN.npz`` + one line of
``DIR/trials.jsonl``), so an interrupted run keeps them and a rerun with the same options
resumes after the last finished trial. At the end ``DIR/summary.json``, ``DIR/trials.npz`` (all
trials stacked: robot trajectories, starts, goals, humans with masks, obstacles, per-horizon
times) and ``DIR/table.md`` are written; :func:`recompute_summary` recomputes the metrics from
``trials.npz`` and the world recorded in ``summary.json``.

The plan configuration is an argument (``config=``; default :func:`eval_plan_config` of the
options); it is written to ``DIR/plan_config.json`` and a resume with another one is refused.
:func:`trial_runner` exposes the per-trial function the loop uses (the reproduction check
``eval/check_reproduction.py`` reruns chosen trials with it).

Surviving a kill (SIGKILL, OOM, full disk): each trial's ``NNNN.npz`` is written to a temporary
file and renamed into place, then its record is appended to ``trials.jsonl`` as one whole line,
flushed and fsynced; only a line that ends in a newline counts. A kill therefore leaves at most a
torn LAST line: the next run drops it with a warning naming the file and the trial, cuts the file
back to its last complete record and runs that trial again. A damaged line before the last one is
not a kill's doing and is refused (EvalError). ``options.json`` / ``plan_config.json`` are written
once the scenarios were built, and they lock the folder (a rerun with other options is refused)
only once it holds a trial record: a start that failed leaves the folder free for any options.
``summary.json``, ``trials.npz`` and ``table.md`` are written whole or not at all.

The folder records the configuration, and each trial record the code that computed it
(``"code"``, :func:`mrrd_jax.machine.code_revision`: the git commit, ``+modified`` where the
package's files differ from it). A resume under other code is allowed, since the options and the
plan configuration still match, but warned of, and ``summary.json``'s ``"code"`` counts the trials
each revision computed (``"unrecorded"``: trials written before records carried it).

The JSON files are strict JSON (``allow_nan=False``): a metric with no value (NaN or infinite in
Python) is ``null`` with its reason in a top-level ``"nulls"`` map, in each ``trials.jsonl`` record
and in ``summary.json`` (:func:`mrrd_jax.metrics.json_safe`; older folders may hold NaN / Infinity
tokens, which are still read).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import time
import warnings
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import numpy as np

from mrrd_jax import jsonl

# JAX-free: the CLI's --help reads them
from mrrd_jax.config import (CROWDS, FORMER_ARRIVAL, MOTIONS, MRRD_PLANNERS, PLANNERS, REPLAY_ENTRIES, SHARP_MOTION,
                             SOLVERS, ConfigError, SafetyConfig, continuous_motion, sharp_motion)


def _predictor_names() -> tuple:
    from mrrd_jax.world.predictors import PREDICTORS as registered

    return tuple(registered)


PREDICTORS = _predictor_names()  # every predictor registered in mrrd_jax.world.predictors


class EvalError(ValueError):
    """An evaluation option is invalid; raised before any work starts."""


@dataclasses.dataclass(frozen=True)
class EvalOptions:
    map: str = "empty"  # a built-in map name or a JSON map file
    robots: int = 6
    trials: int = 50
    crowd: str = "ucy"  # ucy | social_force
    predictor: str = "perfect"  # perfect | constant_velocity | learned | learned_samples | learned_blend (or a registered name)
    planner: str = "mrrd"  # mrrd | mrrd_sequential | cobl | orca (baselines: mrrd_jax.baselines)
    seed: int = 0
    data: str | None = None  # ETH/UCY folder (None: MRRD_DATA or ../shared/data/eth_ucy)
    samples: int | None = None  # override SamplerConfig.samples
    steps: int | None = None  # override SamplerConfig.steps
    solver: str | None = None  # override SamplerConfig.solver ("ddpm" or "ddim")
    safety: str | None = None  # "on" | "off": the reactive safety layer of the MRRD planners (None: on);
    #                            the baselines have none (None, recorded as None)
    execute: int = 16  # K, steps executed per plan (4, 8 or 16; the time cap stays 11 x 16 steps)
    reactive: bool | None = None  # social-force humans react to the robots inside the rollout (None: yes for
    #                               --crowd social_force with an MRRD planner; the baselines run the
    #                               precomputed, non-reactive crowd; a UCY replay cannot react)
    scene: str | None = None  # --crowd ucy: the replayed ETH/UCY scenes, comma-separated, from REPLAY_SCENES
    #                           (None: the evaluation mix zara1,zara2,univ; recorded explicitly)
    motion: str | None = None  # "smooth" | "sharp" | "continuous": the MRRD planners' motion (continuous:
    #                            config.continuous_motion with the bundled velocity-context model unless --model
    #                            names another; sharp: config.sharp_motion, the
    #                            motion before December 2026). None: smooth for an MRRD planner (the default
    #                            configuration); recorded as None for the baselines, which have neither
    replay_entry: str = "recorded"  # --crowd ucy: "recorded" | "walk", how replayed walkers enter and leave
    #                                 (config.REPLAY_ENTRIES, crowds.ucy_catalogue)
    finish: str = "on"  # "on" | "off": the MRRD planners' final approach (SamplerConfig.finish_speed; off = 0,
    #                     the planner before December 2026)
    side_step: str | None = None  # "on" | "off": the safety layer's side step out of an oncoming walker's path
    #                               (SafetyConfig.side_step_speed; off = 0, the layer before it). None: on for an
    #                               MRRD planner with the layer on; recorded as None where there is no layer
    goal_relief: str | None = None  # "on" | "off": the MRRD planners' goal relief (on: SamplerConfig.goal_relief =
    #                                 the safety layer's SafetyConfig.human_margin, so a goal beside a standing human
    #                                 stays reachable down to the layer's clearance; off: None, the planner before
    #                                 2026-12-25). None: on for an MRRD planner (the default configuration), "off"
    #                                 for the baselines, which have none
    parked_yield: str | None = None  # "on" | "off": the MRRD planners' search lets a robot parked at its goal step
    #                                  aside for one that would crawl behind it (SamplerConfig.parked_yield; off: the
    #                                  planner before 2026-12-25). None: on for an MRRD planner, "off" for the baselines
    model: str | None = None  # the MRRD planners' model directory, as given (None: the bundled model)
    join_blend: int = 0  # the MRRD planners' execution: a new segment's first waypoints follow a cubic Hermite
    #                      curve from the robot's velocity into the plan over this many steps
    #                      (WorldConfig.join_blend; 0: off, the plan executed as it is, the default)
    gentle_acceleration: float | None = None  # m/s^2, the MRRD planners' safety layer solves each step with this
    #                                           acceleration limit first and keeps the hard one (max_acceleration)
    #                                           for what it cannot keep safe (SafetyConfig.gentle_acceleration;
    #                                           None: off, the default)


SAFETY_CHOICES = ("on", "off")
FINISH_CHOICES = ("on", "off")
SIDE_STEP_CHOICES = ("on", "off")
GOAL_RELIEF_CHOICES = ("on", "off")
PARKED_YIELD_CHOICES = ("on", "off")
EXECUTE_CHOICES = (4, 8, 16)
# what a result folder written before an option existed ran with (resume compares against these)
_LEGACY_OPTIONS = {"safety": lambda opts: "off" if opts.get("planner", "mrrd") in MRRD_PLANNERS else None,
                   "execute": lambda opts: 16, "reactive": lambda opts: False,
                   "scene": lambda opts: _default_scene(opts.get("crowd", "ucy")),
                   "motion": lambda opts: "sharp" if opts.get("planner", "mrrd") in MRRD_PLANNERS else None,
                   "replay_entry": lambda opts: "recorded",
                   "finish": lambda opts: "off" if opts.get("planner", "mrrd") in MRRD_PLANNERS else "on",
                   "goal_relief": lambda opts: "off", "parked_yield": lambda opts: "off",
                   "join_blend": lambda opts: 0, "gentle_acceleration": lambda opts: None,
                   "side_step": lambda opts: ("off" if opts.get("planner", "mrrd") in MRRD_PLANNERS
                                              and opts.get("safety") == "on" else None)}
# values a result folder's options.json may hold that now have another name: option -> (old value -> rule)
_RENAMED_VALUES = {"motion": {"default": lambda opts: _LEGACY_OPTIONS["motion"](opts)}}  # "default" was the sharp motion


def saved_options(saved: dict) -> dict:
    """A result folder's options.json (a dict) as today's options: an option added since the folder was
    written counts as what that run did (a --motion recorded as "default" is "sharp" for the MRRD
    planners, None for the baselines; a missing --finish is "off" for them, "on" for a baseline; a missing
    --goal-relief or --parked-yield is "off"), any
    other missing one whose default is None as None. The keys are EvalOptions' fields (unknown keys
    are kept: the comparison then refuses them)."""
    saved = dict(saved)
    for name, renames in _RENAMED_VALUES.items():
        if name in saved and saved[name] in renames:
            saved[name] = renames[saved[name]](saved)
    legacy = {name: rule(saved) for name, rule in _LEGACY_OPTIONS.items()}
    defaults = {f.name: None for f in dataclasses.fields(EvalOptions) if f.default is None}
    return {**defaults, **legacy, **saved}


# the planners that use no --predictor (ORCA reads each human's velocity from its last two positions)
PREDICTOR_FREE_PLANNERS = ("orca",)


def _default_scene(crowd: str) -> str | None:
    """``scene`` of a run that did not name one: the evaluation mix for a replay, None otherwise."""
    from mrrd_jax.data.eth_ucy import EVAL_SCENES

    return ",".join(EVAL_SCENES) if crowd == "ucy" else None


def replay_scenes(scene: str | None) -> tuple:
    """The ETH/UCY scenes of ``--scene`` (comma-separated names from REPLAY_SCENES, in the given
    order: it orders the replay windows); None: the evaluation mix (EVAL_SCENES). EvalError
    naming the option and the valid names for an unknown, empty or repeated name."""
    from mrrd_jax.config import REPLAY_SCENES

    if scene is None:
        return tuple(_default_scene("ucy").split(","))
    valid = ", ".join(REPLAY_SCENES)
    if not isinstance(scene, str):
        raise EvalError(f"--scene: expected scene names separated by commas ({valid}), got {scene!r}")
    names = tuple(part.strip() for part in scene.split(","))
    unknown = [name for name in names if name not in REPLAY_SCENES]
    if unknown:
        raise EvalError(f"--scene {scene!r}: unknown scene {', '.join(map(repr, unknown))}; choose from {valid} "
                        "(several separated by commas, e.g. zara1,univ)")
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise EvalError(f"--scene {scene!r}: {', '.join(repeated)} named more than once")
    return names


def resolved_options(opt: EvalOptions) -> EvalOptions:
    """``opt`` with its defaults made explicit: ``safety`` None -> "on" for the MRRD planners;
    ``side_step`` None -> "on" for them with the layer on (None where there is no layer);
    ``motion`` None -> "smooth" for them;
    ``goal_relief`` and ``parked_yield`` None -> "on" for them, "off" for the baselines;
    ``reactive`` None -> True for ``--crowd social_force`` with an MRRD planner, else False;
    ``scene`` of ``--crowd ucy`` -> its scene names joined by commas (None: "zara1,zara2,univ")."""
    mrrd = opt.planner in MRRD_PLANNERS
    if opt.safety is None and mrrd:
        opt = dataclasses.replace(opt, safety="on")
    if opt.side_step is None and mrrd and opt.safety == "on":
        opt = dataclasses.replace(opt, side_step="on")
    if opt.motion is None and mrrd:
        opt = dataclasses.replace(opt, motion="smooth")
    for name in ("goal_relief", "parked_yield"):  # the arrival aids, on by default since 2026-12-25
        if getattr(opt, name) is None:
            opt = dataclasses.replace(opt, **{name: "on" if mrrd else "off"})
    if opt.reactive is None:
        opt = dataclasses.replace(opt, reactive=mrrd and opt.crowd == "social_force")
    if opt.crowd == "ucy":
        opt = dataclasses.replace(opt, scene=",".join(replay_scenes(opt.scene)))
    return opt


def execution_world(execute: int, base=None):
    """The WorldConfig of ``--execute K``: K steps per plan, as many horizons as keep the default
    time cap (11 x 16 = 176 steps = 17.6 s)."""
    from mrrd_jax.config import WorldConfig

    base = WorldConfig() if base is None else base
    total = WorldConfig.max_iterations * WorldConfig.execute
    return dataclasses.replace(base, execute=int(execute), max_iterations=-(-total // int(execute)))


def check_options(opt: EvalOptions, out: Path):
    """Validate everything before work starts; returns (data_root or None, Map)."""
    from mrrd_jax.data.eth_ucy import find_data_root
    from mrrd_jax.world.maps import MapError, get_map

    if opt.planner not in PLANNERS:
        raise EvalError(f"--planner {opt.planner!r}: unknown planner; choose from {', '.join(PLANNERS)}")
    if opt.planner == "orca":
        from mrrd_jax.baselines import MissingExtraError, require

        try:
            require("pyrvo", "baselines", "orca")
        except MissingExtraError as exc:
            raise EvalError(str(exc)) from exc
    if opt.planner not in MRRD_PLANNERS and (opt.samples is not None or opt.steps is not None
                                             or opt.solver is not None):
        raise EvalError(f"--samples/--steps/--solver set the MRRD sampler; --planner {opt.planner} does not use them")
    if opt.safety is not None and opt.safety not in SAFETY_CHOICES:
        raise EvalError(f"--safety {opt.safety!r}: choose one of {', '.join(SAFETY_CHOICES)}")
    if opt.planner not in MRRD_PLANNERS and opt.safety is not None:
        raise EvalError(f"--safety sets the MRRD planners' reactive layer; --planner {opt.planner} has none")
    if opt.motion is not None and opt.motion not in MOTIONS:
        raise EvalError(f"--motion {opt.motion!r}: choose one of {', '.join(MOTIONS)}")
    if opt.finish not in FINISH_CHOICES:
        raise EvalError(f"--finish {opt.finish!r}: choose one of {', '.join(FINISH_CHOICES)}")
    if opt.planner not in MRRD_PLANNERS and opt.finish != "on":
        raise EvalError(f"--finish sets the MRRD planners' final approach; --planner {opt.planner} has none")
    if opt.goal_relief is not None and opt.goal_relief not in GOAL_RELIEF_CHOICES:
        raise EvalError(f"--goal-relief {opt.goal_relief!r}: choose one of {', '.join(GOAL_RELIEF_CHOICES)}")
    if opt.planner not in MRRD_PLANNERS and opt.goal_relief == "on":
        raise EvalError(f"--goal-relief sets the MRRD planners' guidance; --planner {opt.planner} has none")
    if opt.parked_yield is not None and opt.parked_yield not in PARKED_YIELD_CHOICES:
        raise EvalError(f"--parked-yield {opt.parked_yield!r}: choose one of {', '.join(PARKED_YIELD_CHOICES)}")
    if opt.planner not in MRRD_PLANNERS and opt.parked_yield == "on":
        raise EvalError(f"--parked-yield sets the MRRD planners' search; --planner {opt.planner} has none")
    if opt.model is not None:
        if opt.planner not in MRRD_PLANNERS:
            raise EvalError(f"--model sets the MRRD planners' model; --planner {opt.planner} brings its own")
        if not (Path(opt.model) / "config.json").is_file():
            raise EvalError(f"--model {opt.model}: not a planner directory (no config.json there)")
    if opt.side_step is not None and opt.side_step not in SIDE_STEP_CHOICES:
        raise EvalError(f"--side-step {opt.side_step!r}: choose one of {', '.join(SIDE_STEP_CHOICES)}")
    if opt.side_step is not None and (opt.planner not in MRRD_PLANNERS or opt.safety == "off"):
        raise EvalError("--side-step sets the MRRD planners' safety layer; "
                        + (f"--planner {opt.planner} has none" if opt.planner not in MRRD_PLANNERS
                           else "--safety off runs without it"))
    if opt.planner not in MRRD_PLANNERS and opt.motion is not None:
        raise EvalError(f"--motion sets the MRRD planners' sampler and safety layer; --planner {opt.planner} has neither")
    if isinstance(opt.execute, bool) or opt.execute not in EXECUTE_CHOICES:
        raise EvalError(f"--execute {opt.execute!r}: choose one of {', '.join(map(str, EXECUTE_CHOICES))}")
    if opt.planner not in MRRD_PLANNERS and opt.execute != 16:
        raise EvalError(f"--execute sets the MRRD replanning cadence; --planner {opt.planner} does not use it")
    try:  # WorldConfig's own rule (0, or 2 .. K steps), named here by the flag
        dataclasses.replace(execution_world(opt.execute), join_blend=opt.join_blend)
    except ConfigError:
        raise EvalError(f"--join-blend {opt.join_blend!r}: 0 (off) or an int of steps from 2 to --execute "
                        f"({opt.execute})") from None
    if opt.planner not in MRRD_PLANNERS and opt.join_blend:
        raise EvalError(f"--join-blend sets the MRRD planners' execution; --planner {opt.planner} executes its own")
    if opt.join_blend and opt.safety == "off":
        raise EvalError("--join-blend needs the safety layer: the blended steps are not the plan the search "
                        "checked, and --safety off executes them unchecked")
    if opt.gentle_acceleration is not None:
        if opt.planner not in MRRD_PLANNERS or opt.safety == "off":
            raise EvalError("--gentle-acceleration sets the MRRD planners' safety layer; it needs --safety on "
                            "and an MRRD planner")
        try:  # SafetyConfig's own rule, named here by the flag
            dataclasses.replace(SafetyConfig(), gentle_acceleration=opt.gentle_acceleration)
        except ConfigError:
            raise EvalError(f"--gentle-acceleration {opt.gentle_acceleration!r}: a number of m/s^2 in (0, "
                            f"{SafetyConfig().max_acceleration}] (the layer's max_acceleration)") from None
    if opt.reactive and (opt.crowd != "social_force" or opt.planner not in MRRD_PLANNERS):
        raise EvalError("a reactive crowd needs --crowd social_force and an MRRD planner (a replay cannot react; "
                        "the baselines run the precomputed crowd)")
    if opt.solver is not None and opt.solver not in SOLVERS:
        raise EvalError(f"--solver {opt.solver!r}: choose one of {', '.join(SOLVERS)}")
    if opt.crowd not in CROWDS:
        raise EvalError(f"--crowd {opt.crowd!r}: unknown crowd; choose from {', '.join(CROWDS)}")
    if opt.predictor not in _predictor_names():  # read now: a predictor registered after import counts
        raise EvalError(f"--predictor {opt.predictor!r}: unknown predictor; choose from {', '.join(_predictor_names())}")
    default_predictor = EvalOptions.predictor
    if opt.planner in PREDICTOR_FREE_PLANNERS and opt.predictor != default_predictor:
        # refused rather than relabelled: its results would carry a predictor it never used
        raise EvalError(f"--predictor {opt.predictor}: --planner {opt.planner} uses no predictor (it reads each "
                        f"human's velocity from the last two observed positions); leave --predictor at "
                        f"{default_predictor}")
    if opt.scene is not None and opt.crowd != "ucy":
        raise EvalError(f"--scene {opt.scene!r} picks the recordings of a UCY replay (--crowd ucy); "
                        f"--crowd {opt.crowd} replays none")
    scenes = replay_scenes(opt.scene)
    if opt.replay_entry not in REPLAY_ENTRIES:
        raise EvalError(f"--replay-entry {opt.replay_entry!r}: choose one of {', '.join(REPLAY_ENTRIES)}")
    if opt.replay_entry != "recorded" and opt.crowd != "ucy":
        raise EvalError(f"--replay-entry {opt.replay_entry} sets how a UCY replay's walkers enter (--crowd ucy); "
                        f"--crowd {opt.crowd} replays none")
    if opt.robots < 1 or opt.trials < 1:
        raise EvalError(f"--robots and --trials must be >= 1 (got {opt.robots}, {opt.trials})")
    try:
        wmap = get_map(opt.map)
    except MapError as exc:
        raise EvalError(f"--map: {exc}") from exc
    root = None
    if opt.crowd == "ucy":
        root = find_data_root(opt.data)
        if root is None:
            raise EvalError("--crowd ucy needs the ETH/UCY data folder: pass --data PATH or set MRRD_DATA")
        _check_scene_files(root, scenes)
    from mrrd_jax.validation import InputError, check_writable_dir

    try:
        check_writable_dir("--out", out)
    except InputError as exc:
        raise EvalError(str(exc)) from exc
    return root, wmap


def _check_scene_files(root: Path, scenes) -> None:
    """EvalError naming the scene and the file when ``root`` lacks a file a scene is read from."""
    from mrrd_jax.data.eth_ucy import SCENES

    for name in scenes:
        missing = [src.relpath for src in SCENES[name].files if not (Path(root) / src.relpath).is_file()]
        if missing:
            raise EvalError(f"--scene {name}: cannot be replayed from the data folder {root}: "
                            f"{', '.join(missing)} not found there")


# SamplerConfig.prediction_margin_rate per predictor (m/s): an uncertain prediction asks for more
# clearance the further it looks ahead. 0.2 was chosen on tuning seed 1000 (9 robots, 30 trials,
# eval/results/tune_rescue.json): R-H 0.83 -> 0.67, SR 0.17 -> 0.33, at a cost in goal reaching
# (all robots arrived 0.80 -> 0.40, GR 0.22 -> 0.32 m); 0.4 gave R-H 0.63 but GR 0.60 m.
# A predictor missing here gets no margin.
# "learned" (the point prediction): 0.2 as well, chosen on the same tuning seed (10 robots, 20 trials, safety
# off, eval/results/tune_learned.json): margin 0 / 0.1 / 0.2 gave R-H 0.75 / 0.70 / 0.55 (constant velocity at
# 0.2: 0.50). "learned_samples" (6 hypotheses as rows): 0, its hypotheses carry the uncertainty.
# "learned_blend" (between the two point predictions): 0.2, theirs, not tuned apart.
PREDICTION_MARGIN_RATE = {"perfect": 0.0, "constant_velocity": 0.2, "learned": 0.2, "learned_samples": 0.0}
PREDICTION_MARGIN_RATE["learned_blend"] = PREDICTION_MARGIN_RATE["learned"]
# With the reactive safety layer on, the layer keeps the clearance the margin bought, and the margin
# only costs goal reaching: on the same tuning seed (15 robots, 20 trials, eval/results/tune_safety.json)
# margin 0.2 / 0.1 / 0.0 gave all robots arrived 0.10 / 0.65 / 0.75, GR 0.35 / 0.19 / 0.14 m, at
# R-H 0.30 / 0.30 / 0.30 (collisions with humans seen for more than 0.2 s: 0.00 / 0.05 / 0.00).
PREDICTION_MARGIN_RATE_WITH_SAFETY = {"perfect": 0.0, "constant_velocity": 0.0, "learned": 0.0, "learned_samples": 0.0}
PREDICTION_MARGIN_RATE_WITH_SAFETY["learned_blend"] = PREDICTION_MARGIN_RATE_WITH_SAFETY["learned"]
# Predictors that give K hypotheses per human as rows: SamplerConfig.human_hypotheses for them (their
# human_collision_share stays 0, the union: a majority rule measured no better, eval/results/tune_learned.json).
PREDICTION_HYPOTHESES = {"learned_samples": 6}


def eval_plan_config(opt: EvalOptions, base=None):
    """The PlanConfig an evaluation of ``opt`` runs by default: ``base`` (None: defaults) with the
    predictor's prediction margin (PREDICTION_MARGIN_RATE, or PREDICTION_MARGIN_RATE_WITH_SAFETY
    with the layer on), the ``--samples`` / ``--steps`` / ``--solver`` overrides, the safety layer
    on unless ``--safety off``, ``--execute K`` (:func:`execution_world`), ``--motion sharp``
    (:func:`mrrd_jax.config.sharp_motion`), ``--finish off`` (``SamplerConfig.finish_speed`` = 0),
    ``--side-step off`` (``SafetyConfig.side_step_speed`` = 0), ``--goal-relief on`` / ``off``
    (``SamplerConfig.goal_relief`` = ``SafetyConfig.human_margin``, the layer's clearance / None; None keeps
    ``base``'s, on by default), ``--parked-yield on`` / ``off`` (``SamplerConfig.parked_yield``; None keeps
    ``base``'s), ``--join-blend N`` (``WorldConfig.join_blend``) and ``--gentle-acceleration A``
    (``SafetyConfig.gentle_acceleration``)."""
    from mrrd_jax.config import PlanConfig

    base = PlanConfig() if base is None else base
    changes = {k: v for k, v in (("samples", opt.samples), ("steps", opt.steps), ("solver", opt.solver))
               if v is not None}
    safety = dataclasses.replace(base.safety, enabled=opt.safety != "off")
    margins = PREDICTION_MARGIN_RATE_WITH_SAFETY if safety.enabled else PREDICTION_MARGIN_RATE
    margin = margins.get(opt.predictor, 0.0)
    sampler = dataclasses.replace(base.sampler, prediction_margin_rate=margin,
                                  human_hypotheses=PREDICTION_HYPOTHESES.get(opt.predictor, base.sampler.human_hypotheses),
                                  **changes)
    if opt.finish == "off":
        sampler = dataclasses.replace(sampler, finish_speed=0.0)
    if opt.goal_relief is not None:
        sampler = dataclasses.replace(sampler, goal_relief=safety.human_margin if opt.goal_relief == "on" else None)
    if opt.parked_yield is not None:
        sampler = dataclasses.replace(sampler, parked_yield=opt.parked_yield == "on")
    if opt.side_step == "off":
        safety = dataclasses.replace(safety, side_step_speed=0.0)
    if opt.gentle_acceleration is not None:
        safety = dataclasses.replace(safety, gentle_acceleration=float(opt.gentle_acceleration))
    world = base.world if opt.execute == base.world.execute else execution_world(opt.execute, base.world)
    if opt.join_blend:
        world = dataclasses.replace(world, join_blend=opt.join_blend)
    config = dataclasses.replace(base, sampler=sampler, safety=safety, world=world)
    if opt.motion == "continuous":
        return continuous_motion(config)
    return sharp_motion(config) if opt.motion == "sharp" else config


def _baseline_config(name: str) -> dict:
    """The default configuration of baseline ``name`` as a dict (its module's DEFAULT_CONFIG)."""
    import importlib

    from mrrd_jax.baselines import BASELINES

    cfg = getattr(importlib.import_module(BASELINES[name]), "DEFAULT_CONFIG", None)
    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else {}


UNRECORDED_CODE = "unrecorded"  # the code of a trial record written before records named it


def _trial_record(i: int, times, metrics, code: str) -> dict:
    """One line of ``trials.jsonl``: trial ``i``'s scalar metrics, its (I,) planning times (s) and the
    code revision that computed it, as strict JSON data (a metric with no value is None, its reason
    under "nulls")."""
    from mrrd_jax.metrics import json_safe

    scalars = {k: v for k, v in metrics.items() if not isinstance(v, (list, np.ndarray))}
    return json_safe({"trial": i, **scalars, "planning_times": [float(t) for t in times], "code": code})


def trials_by_code(records) -> dict:
    """{code revision: number of trial records it computed} (:data:`UNRECORDED_CODE` for older records)."""
    counts: dict = {}
    for rec in records:
        code = rec.get("code", UNRECORDED_CODE)
        counts[code] = counts.get(code, 0) + 1
    return dict(sorted(counts.items()))


def _warn_other_code(out: Path, done: dict, code: str) -> None:
    """Warn where the trials a resume keeps were computed by code other than ``code`` (this run's)."""
    other = {c: n for c, n in trials_by_code(done.values()).items() if c != code}
    if other:
        kept = ", ".join(f"{n} by {c}" for c, n in other.items())
        warnings.warn(f"{out}: resuming trials computed by other code ({kept}); this run computes the rest with "
                      f"{code}. The options and the plan configuration match; summary.json's \"code\" counts "
                      "the trials of each revision", stacklevel=3)


def _json_text(data: dict, *, indent: int | None = None, reasons=None) -> str:
    """``data`` as strict JSON text: no NaN / Infinity token can be written (json_safe, allow_nan=False)."""
    from mrrd_jax.metrics import json_safe

    return json.dumps(json_safe(data, reasons), indent=indent, allow_nan=False)


def _write_whole(path: Path, write: Callable) -> None:
    """Write ``path`` whole or not at all: ``write(fh)`` fills a temporary sibling (binary), which
    is fsynced and renamed over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _write_text_whole(path: Path, text: str) -> None:
    _write_whole(path, lambda fh: fh.write(text.encode()))


class TrialLog(NamedTuple):
    """What ``trials.jsonl`` holds (:func:`read_trial_log`)."""

    records: dict  # {trial: record} of the complete lines (a later line of a trial wins)
    intact: int  # bytes up to the end of the last complete line
    torn: str | None  # a torn last line, described for the warning (None: the file ends on a complete line)


def _decode_record(line: bytes) -> dict:
    """A ``trials.jsonl`` line as its record; ValueError when it is not one."""
    record = json.loads(line.decode("utf-8"))  # NaN / Infinity tokens of older folders are read
    if not isinstance(record, dict) or type(record.get("trial")) is not int or record["trial"] < 0:
        raise ValueError("not a trial record (an object with an int 'trial')")
    return record


def _torn_text(path: Path, line: bytes, why: str) -> str:
    trial = re.match(rb'\s*\{\s*"trial"\s*:\s*(\d+)', line)
    which = f"trial {int(trial.group(1))}" if trial else "a trial"
    return (f"{path}: dropped the torn last line ({which}, {len(line)} bytes, {why}: the run was killed while "
            f"writing it); the file is cut back to its last complete record and that trial runs again")


def read_trial_log(path: str | Path) -> TrialLog:
    """The trial records of a ``trials.jsonl`` (an absent file holds none; :func:`mrrd_jax.jsonl.read`).

    A record counts only when its line ends in a newline and decodes to an object with an int
    "trial". The last line may be torn (a kill while it was written: no newline, or undecodable):
    it is left out and described in ``torn``. A damaged line before the last one raises EvalError
    (a kill cannot cause it); blank lines are skipped.
    """
    path = Path(path)
    try:
        log = jsonl.read(path, _decode_record)
    except jsonl.DamagedLine as exc:
        raise EvalError(f"{path}: line {exc.number} is not a complete trial record ({exc.cause}); a kill can only "
                        "tear the last line, so the file was damaged otherwise: move it aside (its trials "
                        "run again) or use another --out") from exc
    torn = None
    if log.torn is not None:
        why = "no end of line" if log.torn_error is None else f"undecodable: {log.torn_error}"
        torn = _torn_text(path, log.torn, why)
    return TrialLog({record["trial"]: record for record in log.records}, log.intact, torn)


class TrialRunner(NamedTuple):
    """Everything an evaluation loop needs: the trials and the function that runs one."""

    scenarios: object  # Scenario batch with a leading T axis
    keys: jax.Array  # (T,) PRNG keys, one per trial
    run: Callable  # run(scenario, key, max_iterations=None) -> (Rollout, planning_times (I,))
    warm_up: Callable  # warm_up(scenario, key) -> None: compiles what run times (call before timing)
    config: object  # the PlanConfig of an MRRD planner (None for a baseline)
    world: object  # the WorldConfig the trials run in (the config's, or the default for a baseline)
    model_path: object  # str or None: the model the planner used


def trial_runner(opt: EvalOptions, *, config=None, planner=None, data_root=None) -> TrialRunner:
    """The scenarios, keys and per-trial function of an evaluation (no files written).

    config: PlanConfig of the MRRD planners (None: :func:`eval_plan_config`); planner: a
    Planner (None: the bundled model); data_root: ETH/UCY folder for ``--crowd ucy``.
    """
    from mrrd_jax.config import PlanConfig, WorldConfig
    from mrrd_jax.rolling import first_state, resolved_safety, rollout_host
    from mrrd_jax.segment import default_planner, plan_segment, warm_up
    from mrrd_jax.world.scenarios import make_scenarios

    opt = resolved_options(opt)
    scenes = replay_scenes(opt.scene) if opt.crowd == "ucy" else None
    scenarios = make_scenarios(opt.seed, opt.trials, opt.robots, opt.map, opt.crowd, data_root=data_root,
                               reactive=bool(opt.reactive), scenes=scenes, replay_entry=opt.replay_entry)
    keys = jax.random.split(jax.random.PRNGKey(opt.seed), opt.trials)
    if opt.planner in MRRD_PLANNERS:
        config = eval_plan_config(opt) if config is None else config
        if not isinstance(config, PlanConfig):
            raise EvalError(f"config: expected a PlanConfig, got {type(config).__name__}")
        if planner is None and (opt.model is not None or opt.motion == "continuous"):
            from mrrd_jax.planner import VELOCITY_MODEL, load_planner

            planner = load_planner(VELOCITY_MODEL if opt.model is None else opt.model)
        planner = default_planner() if planner is None else planner
        sequential = opt.planner == "mrrd_sequential"

        def plan(key, state):
            return plan_segment(state, planner, key=key, config=config, sequential_root=sequential, pad=False)

        safety = resolved_safety(config)

        def run(scenario, key, max_iterations=None):
            return rollout_host(scenario, plan, key, config.world, opt.predictor, max_iterations=max_iterations,
                                safety=safety)

        def warm(scenario, key):  # one horizon compiles the glue; warm_up also the search step
            run(scenario, key, max_iterations=1)
            warm_up(first_state(scenario, key, config.world, opt.predictor), planner, config=config, pad=False,
                    sequential_root=sequential)

        return TrialRunner(scenarios, keys, run, warm, config, config.world, planner.path)
    if config is not None:
        raise EvalError(f"config: a PlanConfig sets the MRRD planners; --planner {opt.planner} does not use it")
    from mrrd_jax.baselines import get_baseline

    baseline = get_baseline(opt.planner)
    world = WorldConfig()

    def run(scenario, key, max_iterations=None):  # baselines always run the whole trial
        return baseline(scenario, key, world, opt.predictor)

    def warm(scenario, key):  # a baseline compiles inside its first whole trial (and times compile apart)
        run(scenario, key)

    model_path = getattr(baseline, "model_path", None)
    return TrialRunner(scenarios, keys, run, warm, None, world, model_path() if callable(model_path) else model_path)


def upgraded_plan_config(saved: dict, where: str):
    """The PlanConfig of a saved plan configuration ``saved`` (a dict: plan_config.json, or the config of
    a summary.json), read as the run that wrote it: written before the safety layer existed, it ran
    without it; before the final approach (``SamplerConfig.finish_speed``), without that; before the
    layer's side step (``SafetyConfig.side_step_speed``), without the side step; and a field of the
    smooth motion it lacks (:data:`mrrd_jax.config.SHARP_MOTION`: start_acceleration, return_time,
    max_speed ...) had the sharp motion's value, the default of its time, and an arrival aid it lacks
    (:data:`mrrd_jax.config.FORMER_ARRIVAL`: goal_relief, parked_yield) was off. EvalError when it is not
    a plan configuration."""
    from mrrd_jax.config import ConfigError, PlanConfig

    try:
        config = PlanConfig.from_dict(saved, where=where)
    except ConfigError as exc:
        raise EvalError(f"{where}: unreadable plan configuration ({exc}); use another --out") from exc
    for section, fields in (*SHARP_MOTION.items(), *FORMER_ARRIVAL.items()):
        missing = {name: value for name, value in fields.items() if name not in saved.get(section, {})}
        if missing:
            config = dataclasses.replace(config, **{section: dataclasses.replace(getattr(config, section), **missing)})
    if "safety" not in saved:
        config = dataclasses.replace(config, safety=dataclasses.replace(config.safety, enabled=False))
    elif "side_step_speed" not in saved["safety"]:
        config = dataclasses.replace(config, safety=dataclasses.replace(config.safety, side_step_speed=0.0))
    if "finish_speed" not in saved.get("sampler", {}):
        config = dataclasses.replace(config, sampler=dataclasses.replace(config.sampler, finish_speed=0.0))
    return config


def _saved_plan_config(path: Path):
    """The PlanConfig recorded in ``path`` (a plan_config.json), read by :func:`upgraded_plan_config`."""
    try:
        saved = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise EvalError(f"{path}: unreadable plan configuration ({exc}); use another --out") from exc
    return upgraded_plan_config(saved, str(path))


def _comparable(config):
    """``config`` with the settings of a disabled safety layer dropped (they change nothing)."""
    if config.safety.enabled:
        return config
    return dataclasses.replace(config, safety=type(config.safety)(enabled=False))


def _check_resume(out: Path, opt: EvalOptions, config) -> None:
    """Refuse to resume a folder written with other options or another plan configuration."""
    opts_file, cfg_file = out / "options.json", out / "plan_config.json"
    if opts_file.exists():
        # an options field added since the folder was written counts as what that run did (saved_options)
        if saved_options(json.loads(opts_file.read_text())) != dataclasses.asdict(opt):
            raise EvalError(f"{out}: holds a run with other options ({opts_file}); use another --out")
    if config is not None and cfg_file.exists() and _comparable(_saved_plan_config(cfg_file)) != _comparable(config):
        raise EvalError(f"{out}: holds a run with another plan configuration ({cfg_file}); use another --out")


def trial_arrays(scenario, result, times) -> dict:
    """The arrays one trial stores (``trials/NNNN.npz``; stacked in ``trials.npz``), as numpy."""
    return dict(
        positions=np.asarray(result.positions), starts=np.asarray(scenario.starts), goals=np.asarray(scenario.goals),
        robot_mask=np.asarray(scenario.robot_mask), human_positions=np.asarray(result.human_positions),
        human_present=np.asarray(result.human_present), circles=np.asarray(scenario.map.circles),
        circle_mask=np.asarray(scenario.map.circle_mask), boxes=np.asarray(scenario.map.boxes),
        box_mask=np.asarray(scenario.map.box_mask), bounds=np.asarray(scenario.map.bounds),
        arrival_step=np.asarray(result.arrival_step), status=np.asarray(result.status),
        planned_flag=np.asarray(result.planned_flag), expansions=np.asarray(result.expansions),
        planning_times=np.asarray(times, np.float64),
        walkers=np.asarray(np.sum(np.any(np.asarray(result.human_present), axis=1)), np.int32),
        # (N, T - 1): steps the safety layer changed; a baseline records none
        safety_adjusted=(np.zeros((result.positions.shape[0], result.positions.shape[1] - 1), bool)
                         if result.adjusted is None else np.asarray(result.adjusted)),
    )


def _say(progress: bool, message: str) -> None:
    """A progress line on stderr (the long silent steps: scenarios, compile) when progress is on."""
    if progress:
        print(message, file=sys.stderr, flush=True)


def run_eval(opt: EvalOptions, out: str | Path, *, config=None, progress: bool = True, planner=None) -> dict:
    """Run (or resume) the evaluation ``opt`` into folder ``out``; returns the summary dict (NaN /
    inf where a metric has no value; ``summary.json`` writes those as null, see the module doc).

    config: the PlanConfig of ``--planner mrrd`` / ``mrrd_sequential`` (None:
    :func:`eval_plan_config` of ``opt``); it is recorded in ``plan_config.json`` and in the
    summary, and a resume with another config is refused. planner: a Planner (None: bundled).
    """
    from tqdm.auto import tqdm

    from mrrd_jax.machine import code_revision, machine_info
    from mrrd_jax.metrics import halted_from_status, markdown_table, summarize, trial_metrics

    out = Path(out)
    root, _ = check_options(opt, out)
    opt = resolved_options(opt)
    log = out / "trials.jsonl"
    previous = read_trial_log(log)  # a damaged log fails here, before any work
    _say(progress, f"building {opt.trials} scenarios ({opt.crowd}, {opt.map}, {opt.robots} robots) ...")
    runner = trial_runner(opt, config=config, planner=planner, data_root=root)  # fails before any file is written
    config, world, scenarios, keys = runner.config, runner.world, runner.scenarios, runner.keys
    if previous.records:  # only trial records lock a folder: a start that failed leaves it free
        _check_resume(out, opt, config)
    _record_setting(out, opt, config)
    if previous.torn is not None:
        warnings.warn(previous.torn, stacklevel=2)
        jsonl.cut(log, previous.intact)
    _restore_trial_files(out, previous.records)
    done = {i: rec for i, rec in previous.records.items() if (out / "trials" / f"{i:04d}.npz").exists()}
    code = code_revision()
    if len(done) < opt.trials:  # a finished folder only recomputes its summary: nothing new to warn of
        _warn_other_code(out, done, code)
    t0 = time.perf_counter()
    first = jax.tree.map(lambda a: a[0], scenarios)
    _say(progress, "compiling the planner for these shapes (once; about a minute on a 2-core CPU) ...")
    runner.warm_up(first, keys[0])  # compile everything once (a baseline runs trial 0 once more)
    compile_s = time.perf_counter() - t0
    _say(progress, f"compiled in {compile_s:.1f} s")
    resumed = len(done)
    bar = tqdm(total=opt.trials, initial=len(done), desc=f"eval {opt.map} x{opt.robots}", unit="trial", disable=not progress)
    with log.open("ab") as fh:
        for i in range(opt.trials):
            if i in done:
                continue
            scenario = jax.tree.map(lambda a: a[i], scenarios)
            result, times = runner.run(scenario, keys[i])
            metrics = trial_metrics(
                result.positions, scenario.goals, scenario.robot_mask, result.human_positions, result.human_present,
                scenario.map, arrival_step=result.arrival_step, planning_times=times,
                halted=bool(halted_from_status(result.status, result.planned_flag)), world=world,
            )
            arrays = trial_arrays(scenario, result, times)
            _write_whole(out / "trials" / f"{i:04d}.npz", lambda f: np.savez_compressed(f, **arrays))
            rec = _trial_record(i, times, metrics, code)
            jsonl.append(fh, rec)  # after the npz: a record always has its arrays (rec is json_safe)
            done[i] = rec
            bar.update(1)
    bar.close()
    records = [done[i] for i in range(opt.trials)]
    summary = summarize(records, world=world)
    summary.update({
        "trials": opt.trials, "robots": opt.robots, "map": opt.map, "crowd": opt.crowd, "predictor": opt.predictor,
        "planner": opt.planner, "seed": opt.seed, "compile_s": compile_s,
        "trials_run": opt.trials - resumed,  # computed by this call (the rest were resumed from the folder)
        "run_wall_s": time.perf_counter() - t0,  # s, this call: compile + the trials it computed
        "safety": opt.safety, "execute": opt.execute, "reactive_crowd": opt.reactive, "scene": opt.scene,
        "replay_entry": opt.replay_entry, "finish": opt.finish, "side_step": opt.side_step,
        "goal_relief": opt.goal_relief, "parked_yield": opt.parked_yield, "join_blend": opt.join_blend,
        "gentle_acceleration": opt.gentle_acceleration,
        "config": ({"sampler": dataclasses.asdict(config.sampler), "cbs": dataclasses.asdict(config.cbs),
                    "world": dataclasses.asdict(world), "safety": dataclasses.asdict(config.safety)}
                   if config is not None else
                   {"world": dataclasses.asdict(world), opt.planner: _baseline_config(opt.planner)}),
        "model": runner.model_path,
        "machine": machine_info(),
        "code": trials_by_code(records),  # revision -> trials it computed (UNRECORDED_CODE: older records)
    })
    from mrrd_jax.metrics import SUMMARY_NULL_REASONS

    _stack_trials(out, opt.trials)
    _write_text_whole(out / "summary.json", _json_text(summary, indent=2, reasons=SUMMARY_NULL_REASONS))
    _write_text_whole(out / "table.md", markdown_table(summary, label=opt.planner) + "\n")
    return summary


def _record_setting(out: Path, opt: EvalOptions, config) -> None:
    """Write ``options.json`` and ``plan_config.json`` (an MRRD planner) of the run starting in ``out``."""
    (out / "trials").mkdir(exist_ok=True)
    _write_text_whole(out / "options.json", _json_text(dataclasses.asdict(opt), indent=2))
    cfg_file = out / "plan_config.json"
    if config is not None:
        _write_text_whole(cfg_file, _json_text(config.to_dict(), indent=2))
    elif cfg_file.exists():  # left by a failed start of an MRRD run: this run has no plan configuration
        cfg_file.unlink()


def evaluate(map: str = "empty", robots: int = 6, trials: int = 50, *, out: str | Path, crowd: str = "ucy",  # noqa: A002
             predictor: str = "perfect", planner: str = "mrrd", seed: int = 0, data: str | None = None,
             config=None, model=None, progress: bool = True, safety: str | None = None, execute: int = 16,
             scene: str | None = None, replay_entry: str = "recorded") -> dict:
    """The function behind ``mrrd-jax eval``: run (or resume) one evaluation, return its summary.

    map: a built-in map name or a JSON map file; robots, trials: per cell; out: result folder
    (``summary.json``, ``trials.npz``, ``table.md``; rerun to resume); crowd: "ucy" |
    "social_force"; predictor: "perfect" | "constant_velocity"; planner: "mrrd" |
    "mrrd_sequential" | "cobl" | "orca"; seed: 0 is the evaluation seed (tune on others);
    data: ETH/UCY folder; config: PlanConfig of the MRRD planners (None: the defaults plus the
    predictor's margin, :func:`eval_plan_config`); model: a Planner (None: the bundled model);
    safety: "on" | "off" (None: on for MRRD; the reactive layer, :mod:`mrrd_jax.safety`); execute:
    K steps executed per plan (4, 8, 16); scene: the replayed scenes of ``crowd="ucy"``, comma-separated
    names or a sequence of them from eth, hotel, univ, zara1, zara2 (None: zara1, zara2, univ);
    replay_entry: "recorded" | "walk", how the replayed walkers enter and leave (``crowds.ucy_catalogue``).
    """
    if isinstance(scene, (list, tuple)):
        scene = ",".join(str(name) for name in scene)  # (``map`` is an argument here)
    opt = EvalOptions(map=str(map), robots=robots, trials=trials, crowd=crowd, predictor=predictor, planner=planner,
                      seed=seed, data=data, safety=safety, execute=execute, scene=scene,
                      replay_entry=replay_entry)
    return run_eval(opt, out, config=config, progress=progress, planner=model)


def _restore_trial_files(out: Path, recorded) -> None:
    """Write back from ``trials.npz`` the per-trial files ``trials/NNNN.npz`` of the recorded trials
    it holds and the folder lacks, so a resume recomputes none of them: a finished folder copied
    or committed without ``trials/`` (git ignores it) would otherwise rerun every trial."""
    stacked_file = out / "trials.npz"
    missing = [i for i in recorded if not (out / "trials" / f"{i:04d}.npz").exists()]
    if not missing or not stacked_file.exists():
        return
    with np.load(stacked_file) as npz:
        stacked = {k: npz[k] for k in npz.files}  # each access to an NpzFile key decompresses it again: read once
    rows = min(len(a) for a in stacked.values())
    for i in (i for i in missing if i < rows):
        arrays = {k: a[i] for k, a in stacked.items()}
        _write_whole(out / "trials" / f"{i:04d}.npz", lambda f, arrays=arrays: np.savez_compressed(f, **arrays))


def _stack_trials(out: Path, n: int) -> None:
    files = [np.load(out / "trials" / f"{i:04d}.npz") for i in range(n)]
    stacked = {k: np.stack([f[k] for f in files]) for k in files[0].files}
    _write_whole(out / "trials.npz", lambda fh: np.savez_compressed(fh, **stacked))


def recorded_world(folder: str | Path):
    """The WorldConfig an evaluation folder was run with (``config.world`` of its ``summary.json``).

    EvalError when the folder has no readable record (a fresh default could silently differ).
    """
    from mrrd_jax.config import ConfigError, WorldConfig, _from_dict

    summary_file = Path(folder) / "summary.json"
    try:
        recorded = json.loads(summary_file.read_text())["config"]["world"]
        return _from_dict(WorldConfig, recorded, f"{summary_file}: config.world")
    except (OSError, KeyError, TypeError, json.JSONDecodeError, ConfigError) as exc:
        raise EvalError(f"{folder}: no recorded world config ({summary_file}: {exc}); pass world=WorldConfig(...)") from exc


def recompute_summary(trials_npz: str | Path, world=None) -> dict:
    """Summary metrics recomputed from a ``trials.npz`` file and the world it was run with.

    world: a WorldConfig; None reads the one recorded beside the file (:func:`recorded_world`).
    """
    import jax.numpy as jnp

    from mrrd_jax.metrics import halted_from_status, summarize, trial_metrics
    from mrrd_jax.world.maps import Map

    trials_npz = Path(trials_npz)
    world = recorded_world(trials_npz.parent) if world is None else world
    d = np.load(trials_npz)
    recs = []
    for i in range(d["positions"].shape[0]):
        wmap = Map(circles=jnp.asarray(d["circles"][i]), circle_mask=jnp.asarray(d["circle_mask"][i]),
                   boxes=jnp.asarray(d["boxes"][i]), box_mask=jnp.asarray(d["box_mask"][i]), bounds=jnp.asarray(d["bounds"][i]))
        recs.append(trial_metrics(
            d["positions"][i], d["goals"][i], d["robot_mask"][i], d["human_positions"][i], d["human_present"][i], wmap,
            arrival_step=d["arrival_step"][i], planning_times=d["planning_times"][i],
            halted=bool(halted_from_status(jnp.asarray(d["status"][i]), jnp.asarray(d["planned_flag"][i]))), world=world,
        ))
    return summarize(recs, world=world)
