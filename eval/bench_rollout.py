"""Throughput of the compiled rollout: one vmapped call over T trials vs a Python loop of single trials.

    python eval/bench_rollout.py [--trials 50] [--robots 6] [--samples B] [--steps S]
                                 [--max-expansions E] [--seed 0] [--out eval/results/bench_rollout.json]

Workload: T trials of --robots robots on the empty map among a social-force crowd of 10-20
humans (``make_scenarios``), perfect prediction, the default PlanConfig unless overridden,
11 iterations per trial. Two ways to run them, on the same scenarios and keys:

* vmapped: ``make_rollout_batch(plan_fn, world)`` called once on all T trials;
* loop: ``jax.jit(make_rollout(plan_fn, world))`` called once per trial from Python (the same
  compiled single-trial function every time).

Compile time is measured on its own (``jit(...).lower(...).compile()``), so the timed calls run
already-compiled executables. Reported: wall time, process CPU time (all threads; a shared
machine inflates wall time, not CPU time), trials per minute, the machine with load averages
and ``uptime`` before and after, and whether both ways gave the same trajectories.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

import common
from common import clean, uptime
from soak import plan_config
from mrrd_jax.planner import load_planner
from mrrd_jax.rolling import make_rollout, make_rollout_batch
from mrrd_jax.segment import make_compiled_planner
from mrrd_jax.world.scenarios import make_scenarios


def _timed(fn):
    """(result, wall s, process CPU s) of fn() with its outputs ready."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - w0, time.process_time() - c0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--samples", type=int, default=None, help="SamplerConfig.samples (default: its default)")
    ap.add_argument("--steps", type=int, default=None, help="SamplerConfig.steps (default: its default)")
    ap.add_argument("--max-expansions", type=int, default=None, help="CBSConfig.max_expansions")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-loop", action="store_true", help="vmapped only (e.g. 256 trials on a GPU); no agreement check")
    ap.add_argument("--out", default=str(common.RESULTS / "bench_rollout.json"))
    args = ap.parse_args(argv)

    machine, uptime_before = common.machine_info(), uptime()  # machine_info's load average: the load before
    config = plan_config(args)
    world = config.world
    planner = load_planner()
    plan_fn = make_compiled_planner(planner, config)
    scen = make_scenarios(args.seed, args.trials, args.robots, "empty", "social_force")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.trials)
    trial = lambda i: jax.tree.map(lambda a: a[i], scen)  # noqa: E731

    batch_fn = make_rollout_batch(plan_fn, world, shard=False)  # jitted vmapped rollout
    single_fn = jax.jit(make_rollout(plan_fn, world))

    batch_exe, batch_compile, _ = _timed(lambda: batch_fn.lower(keys, scen).compile())
    single_exe, single_compile = None, float("nan")
    if not args.no_loop:
        single_exe, single_compile, _ = _timed(lambda: single_fn.lower(keys[0], trial(0)).compile())
    trials = [trial(i) for i in range(args.trials)]  # sliced before timing

    batched, batch_wall, batch_cpu = _timed(lambda: batch_exe(keys, scen))
    print(f"vmapped: {args.trials} trials in {batch_wall:.1f} s", flush=True)

    def loop():
        return [single_exe(keys[i], trials[i]) for i in range(args.trials)]

    if args.no_loop:
        singles, loop_wall, loop_cpu = None, float("nan"), float("nan")
    else:
        singles, loop_wall, loop_cpu = _timed(loop)
        print(f"loop: {args.trials} trials in {loop_wall:.1f} s", flush=True)

    if singles is not None:
        pos_b = np.asarray(batched.positions)
        pos_s = np.stack([np.asarray(r.positions) for r in singles])
        diff = np.abs(pos_b - pos_s).max(axis=(1, 2, 3))
        same_arrival = np.all(np.asarray(batched.arrival_step)
                              == np.stack([np.asarray(r.arrival_step) for r in singles]), axis=1)
        agreement = {"max_abs_position_diff_m": float(diff.max()), "trials_within_1e-3_m": int(np.sum(diff < 1e-3)),
                     "trials_same_arrival_steps": int(np.sum(same_arrival))}
    else:
        agreement = None
    exp_b = np.asarray(batched.expansions)
    report = {
        "what": "trials per minute of the compiled rollout: one vmapped call vs a Python loop of single-trial calls",
        "trials": args.trials,
        "vmapped": {"wall_s": batch_wall, "cpu_s": batch_cpu, "trials_per_min": 60.0 * args.trials / batch_wall,
                    "compile_s": batch_compile},
        "loop": {"wall_s": loop_wall, "cpu_s": loop_cpu, "trials_per_min": 60.0 * args.trials / loop_wall,
                 "compile_s": single_compile},
        "speedup_vmapped_over_loop": loop_wall / batch_wall,
        "trials_per_s_vmapped": args.trials / batch_wall,
        "agreement": agreement,
        "workload": {
            "planned_horizons": int(np.asarray(batched.planned_flag).sum()),
            "horizons_total": int(np.asarray(batched.planned_flag).size),
            "expansions_mean_per_planned_horizon": float(exp_b[np.asarray(batched.planned_flag)].mean()),
            "expansions_max": int(exp_b.max()),
            "trials_all_arrived": int(np.asarray(batched.arrived)[:, : args.robots].all(axis=1).sum()),
        },
        "config": {"plan": dataclasses.asdict(config), "model": planner.path, "robots": args.robots,
                   "humans": [10, 20], "map": "empty", "crowd": "social_force", "predictor": "perfect",
                   "seed": args.seed},
        "machine": {**common.machine_with_load(machine), "uptime_before": uptime_before, "uptime_after": uptime()},
    }
    common.write_json(args.out, clean(report))
    print(json.dumps({k: report[k] for k in ("vmapped", "loop", "speedup_vmapped_over_loop")}, default=float))
    return report


if __name__ == "__main__":
    main()
