"""``mrrd-jax eval``: many trials of one setting, metrics from executed trajectories, result files.

Every trial runs the rolling-horizon loop from Python (``rollout_host``) so each horizon's
planning call is timed (compile excluded: all programs are warmed up on the first scenario
before timing). Trials are written as they finish (``DIR/trials/NNNN.npz`` + one line of
``DIR/trials.jsonl``), so an interrupted run keeps them and a rerun with the same options
resumes after the last finished trial. At the end ``DIR/summary.json``, ``DIR/trials.npz`` (all
trials stacked: robot trajectories, starts, goals, humans with masks, obstacles, per-horizon
times) and ``DIR/table.md`` are written; :func:`recompute_summary` recomputes the metrics from
``trials.npz`` alone.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np

PLANNERS = ("mrrd", "mrrd_sequential", "cobl", "orca")
MRRD_PLANNERS = ("mrrd", "mrrd_sequential")
CROWDS = ("ucy", "social_force")
PREDICTORS = ("perfect", "constant_velocity")


class EvalError(ValueError):
    """An evaluation option is invalid; raised before any work starts."""


@dataclasses.dataclass(frozen=True)
class EvalOptions:
    map: str = "empty"  # a built-in map name or a JSON map file
    robots: int = 6
    trials: int = 50
    crowd: str = "ucy"  # ucy | social_force
    predictor: str = "perfect"  # perfect | constant_velocity
    planner: str = "mrrd"  # mrrd | mrrd_sequential | cobl | orca (baselines: mrrd_jax.baselines)
    seed: int = 0
    data: str | None = None  # ETH/UCY folder (None: MRRD_DATA or ../shared/data/eth_ucy)
    samples: int | None = None  # override SamplerConfig.samples
    steps: int | None = None  # override SamplerConfig.steps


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
    if opt.planner not in MRRD_PLANNERS and (opt.samples is not None or opt.steps is not None):
        raise EvalError(f"--samples/--steps set the MRRD sampler; --planner {opt.planner} does not use them")
    if opt.crowd not in CROWDS:
        raise EvalError(f"--crowd {opt.crowd!r}: unknown crowd; choose from {', '.join(CROWDS)}")
    if opt.predictor not in PREDICTORS:
        raise EvalError(f"--predictor {opt.predictor!r}: unknown predictor; choose from {', '.join(PREDICTORS)}")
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
    from mrrd_jax.validation import InputError, check_writable_dir

    try:
        check_writable_dir("--out", out)
    except InputError as exc:
        raise EvalError(str(exc)) from exc
    return root, wmap


# SamplerConfig.prediction_margin_rate per predictor (m/s): an uncertain prediction asks for more
# clearance the further it looks ahead. 0.2 was chosen on tuning seed 1000 (9 robots, 30 trials,
# eval/results/tune_rescue.json): R-H 0.83 -> 0.67, SR 0.17 -> 0.33, at a cost in goal reaching
# (all robots arrived 0.80 -> 0.40, GR 0.22 -> 0.32 m); 0.4 gave R-H 0.63 but GR 0.60 m.
PREDICTION_MARGIN_RATE = {"perfect": 0.0, "constant_velocity": 0.2}


def _plan_config(opt: EvalOptions):
    from mrrd_jax.config import SamplerConfig
    from mrrd_jax.segment import PlanConfig

    sampler = SamplerConfig(prediction_margin_rate=PREDICTION_MARGIN_RATE[opt.predictor])
    changes = {k: v for k, v in (("samples", opt.samples), ("steps", opt.steps)) if v is not None}
    return PlanConfig(sampler=dataclasses.replace(sampler, **changes))


def _baseline_config(name: str) -> dict:
    """The default configuration of baseline ``name`` as a dict (its module's DEFAULT_CONFIG)."""
    import importlib

    from mrrd_jax.baselines import BASELINES

    cfg = getattr(importlib.import_module(BASELINES[name]), "DEFAULT_CONFIG", None)
    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else {}


def _trial_record(i: int, scenario, result, times, metrics) -> dict:
    return {"trial": i, **{k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in metrics.items()
                           if not isinstance(v, (list, np.ndarray))},
            "planning_times": [None if np.isnan(t) else float(t) for t in times]}


def _save_trial_arrays(path: Path, scenario, result, times) -> None:
    np.savez_compressed(
        path,
        positions=np.asarray(result.positions), starts=np.asarray(scenario.starts), goals=np.asarray(scenario.goals),
        robot_mask=np.asarray(scenario.robot_mask), human_positions=np.asarray(result.human_positions),
        human_present=np.asarray(result.human_present), circles=np.asarray(scenario.map.circles),
        circle_mask=np.asarray(scenario.map.circle_mask), boxes=np.asarray(scenario.map.boxes),
        box_mask=np.asarray(scenario.map.box_mask), bounds=np.asarray(scenario.map.bounds),
        arrival_step=np.asarray(result.arrival_step), status=np.asarray(result.status),
        planned_flag=np.asarray(result.planned_flag), expansions=np.asarray(result.expansions),
        planning_times=np.asarray(times, np.float64),
    )


def run_eval(opt: EvalOptions, out: str | Path, *, progress: bool = True, planner=None) -> dict:
    from tqdm.auto import tqdm

    from mrrd_jax.metrics import halted_from_status, summarize, trial_metrics
    from mrrd_jax.rollout import rollout_host
    from mrrd_jax.segment import default_planner, plan_segment
    from mrrd_jax.world.scenarios import make_scenarios

    out = Path(out)
    root, _ = check_options(opt, out)
    (out / "trials").mkdir(exist_ok=True)
    opts_file = out / "options.json"
    if opts_file.exists() and json.loads(opts_file.read_text()) != dataclasses.asdict(opt):
        raise EvalError(f"{out}: holds a run with other options ({opts_file}); use another --out")
    opts_file.write_text(json.dumps(dataclasses.asdict(opt), indent=2))
    config = _plan_config(opt)
    world = config.world
    scenarios = make_scenarios(opt.seed, opt.trials, opt.robots, opt.map, opt.crowd, data_root=root)
    keys = jax.random.split(jax.random.PRNGKey(opt.seed), opt.trials)
    if opt.planner in MRRD_PLANNERS:
        planner = default_planner() if planner is None else planner
        sequential = opt.planner == "mrrd_sequential"
        model_path = planner.path

        def plan(state, key):
            return plan_segment(state, planner, key, config, sequential_root=sequential)

        def run_trial(scenario, key, max_iterations=None):
            return rollout_host(scenario, plan, key, world, opt.predictor, max_iterations=max_iterations)
    else:
        from mrrd_jax.baselines import get_baseline

        baseline = get_baseline(opt.planner)
        model_path = getattr(baseline, "model_path", None)

        def run_trial(scenario, key, max_iterations=None):  # baselines always run the whole trial
            return baseline(scenario, key, world, opt.predictor)

    log = out / "trials.jsonl"
    done = {}
    if log.exists():
        for line in log.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                if (out / "trials" / f"{rec['trial']:04d}.npz").exists():
                    done[rec["trial"]] = rec
    t0 = time.perf_counter()
    first = jax.tree.map(lambda a: a[0], scenarios)
    run_trial(first, keys[0], max_iterations=1)  # compile everything once (a baseline runs trial 0 once more)
    compile_s = time.perf_counter() - t0
    bar = tqdm(total=opt.trials, initial=len(done), desc=f"eval {opt.map} x{opt.robots}", unit="trial", disable=not progress)
    with log.open("a") as fh:
        for i in range(opt.trials):
            if i in done:
                continue
            scenario = jax.tree.map(lambda a: a[i], scenarios)
            result, times = run_trial(scenario, keys[i])
            metrics = trial_metrics(
                result.positions, scenario.goals, scenario.robot_mask, result.human_positions, result.human_present,
                scenario.map, arrival_step=result.arrival_step, planning_times=times,
                halted=bool(halted_from_status(result.status, result.planned_flag)), world=world,
            )
            _save_trial_arrays(out / "trials" / f"{i:04d}.npz", scenario, result, times)
            rec = _trial_record(i, scenario, result, times, metrics)
            fh.write(json.dumps(rec, default=float) + "\n")
            fh.flush()
            done[i] = rec
            bar.update(1)
    bar.close()
    records = [done[i] for i in range(opt.trials)]
    summary = summarize(records, world=world)
    summary.update({
        "trials": opt.trials, "robots": opt.robots, "map": opt.map, "crowd": opt.crowd, "predictor": opt.predictor,
        "planner": opt.planner, "seed": opt.seed, "compile_s": compile_s,
        "config": ({"sampler": dataclasses.asdict(config.sampler), "cbs": dataclasses.asdict(config.cbs),
                    "world": dataclasses.asdict(world)} if opt.planner in MRRD_PLANNERS else
                   {"world": dataclasses.asdict(world), opt.planner: _baseline_config(opt.planner)}),
        "model": model_path() if callable(model_path) else model_path,
        "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                    "jax": jax.__version__, "backend": jax.default_backend()},
    })
    _stack_trials(out, opt.trials)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    from mrrd_jax.metrics import markdown_table

    (out / "table.md").write_text(markdown_table(summary, label=opt.planner) + "\n")
    return summary


def _stack_trials(out: Path, n: int) -> None:
    files = [np.load(out / "trials" / f"{i:04d}.npz") for i in range(n)]
    stacked = {k: np.stack([f[k] for f in files]) for k in files[0].files}
    np.savez_compressed(out / "trials.npz", **stacked)


def recompute_summary(trials_npz: str | Path) -> dict:
    """Summary metrics recomputed from a ``trials.npz`` file alone."""
    import jax.numpy as jnp

    from mrrd_jax.config import WorldConfig
    from mrrd_jax.metrics import halted_from_status, summarize, trial_metrics
    from mrrd_jax.world.maps import Map

    d = np.load(trials_npz)
    world = WorldConfig()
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
