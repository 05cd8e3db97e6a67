"""What the reactive safety layer costs, and how the replanning cadence K fits the planner's time.

    python eval/bench_safety.py [--robots 15] [--humans 40] [--repeats 200]
                                [--execute 4 8 16] [--cadence-trials 6] [--cadence-robots 10] [--seed 1000]
                                [--gentle-acceleration A] [--out eval/results/bench_safety.json]

1. Layer cost: :func:`mrrd_jax.safety.safe_step` for ``--robots`` robots among ``--humans``
   observed walkers on the spheres map (random positions and velocities, robots heading to random
   nominal steps), jitted once; the median / p95 wall time of ``--repeats`` calls, compile apart.
   Also the K = 16 executed steps of one horizon as the rollout runs them (one ``lax.scan``
   inside :func:`mrrd_jax.rolling.execute`), per step. With ``--gentle-acceleration A`` the same
   again with ``SafetyConfig.gentle_acceleration = A`` (two QPs per step), in the same process.
2. Cadence: for each ``--execute`` K, ``run_eval`` of ``--cadence-trials`` UCY trials with
   ``--cadence-robots`` robots on the empty map, constant-velocity prediction, safety on, on the
   tuning seed ``--seed`` (never 0): the per-horizon planning-time distribution and the share of
   horizons whose planning took longer than K x dt (the next plan would be late), beside the
   trials' R-H / SR / arrival. The eval folders go to a temporary directory.

Run alone on the machine; the JSON records the load before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import common
from mrrd_jax.config import PlanConfig, WorldConfig
from mrrd_jax.evaluation import EvalOptions, run_eval
from mrrd_jax.rolling import Carry, execute, resolved_safety
from mrrd_jax.safety import Observation, safe_step
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.maps import get_map


def _times(fn, repeats: int) -> np.ndarray:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        out.append(time.perf_counter() - t0)
    return np.asarray(out)


def layer_cost(robots: int, humans: int, repeats: int, seed: int, gentle_acceleration: float | None = None) -> dict:
    world = WorldConfig()
    safety = dataclasses.replace(resolved_safety(PlanConfig()), gentle_acceleration=gentle_acceleration)
    world_map = get_map("spheres")
    rng = np.random.default_rng(seed)
    p = jnp.asarray(rng.uniform(-8, 8, (robots, 2)), jnp.float32)
    v = jnp.asarray(rng.normal(0, 0.8, (robots, 2)), jnp.float32)
    nominal = p + v * world.dt
    seen = Observation(positions=jnp.asarray(rng.uniform(-8, 8, (humans, 2)), jnp.float32),
                       velocities=jnp.asarray(rng.normal(0, 1.0, (humans, 2)), jnp.float32),
                       present=jnp.ones(humans, bool))
    mask = jnp.ones(robots, bool)
    step = jax.jit(lambda p, v, nom, seen: safe_step(p, v, nom, mask, seen, world_map, safety, world, safety.max_speed))
    t0 = time.perf_counter()
    jax.block_until_ready(step(p, v, nominal, seen))
    compile_step = time.perf_counter() - t0
    per_step = _times(lambda: step(p, v, nominal, seen), repeats)

    # one horizon's K executed steps, as the rollout runs them
    k, h = world.execute, world.horizon
    paths = p[:, None] + v[:, None] * world.dt * jnp.arange(h, dtype=jnp.float32)[None, :, None]
    steps = 208
    crowd = Crowd(positions=jnp.broadcast_to(seen.positions[:, None], (humans, steps, 2))
                  + seen.velocities[:, None] * world.dt * jnp.arange(steps, dtype=jnp.float32)[None, :, None],
                  present=jnp.ones((humans, steps), bool))
    carry = Carry(position=p, velocity=v, arrived=jnp.zeros(robots, bool), arrival_step=jnp.full(robots, -1, jnp.int32),
                  key=jax.random.PRNGKey(0))
    goals = p + 20.0
    run = jax.jit(lambda c, paths: execute(c, paths, goals, 0, world, robot_mask=mask, safety=safety,
                                            scene=(crowd, world_map))[1])
    t0 = time.perf_counter()
    jax.block_until_ready(run(carry, paths))
    compile_horizon = time.perf_counter() - t0
    per_horizon = _times(lambda: run(carry, paths), max(repeats // 4, 10))
    return {
        "robots": robots, "humans": humans, "map": "spheres", "repeats": repeats,
        "gentle_acceleration": gentle_acceleration,
        "safe_step_compile_s": compile_step,
        "safe_step_ms_median": 1e3 * float(np.median(per_step)),
        "safe_step_ms_p95": 1e3 * float(np.percentile(per_step, 95)),
        "execute_horizon_compile_s": compile_horizon,
        "execute_horizon_ms_median": 1e3 * float(np.median(per_horizon)),
        "execute_ms_per_step_median": 1e3 * float(np.median(per_horizon)) / k,
        "steps_per_horizon": k,
        "target_ms_per_step": 2.0,
    }


def cadence(executes, trials: int, robots: int, seed: int) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in executes:
            opt = EvalOptions(map="empty", robots=robots, trials=trials, crowd="ucy", predictor="constant_velocity",
                              seed=seed, safety="on", execute=k)
            t0 = time.perf_counter()
            summary = run_eval(opt, Path(tmp) / f"k{k}", progress=False)
            wall = time.perf_counter() - t0
            times = np.asarray([t for line in (Path(tmp) / f"k{k}" / "trials.jsonl").read_text().splitlines()
                                if line.strip() for t in json.loads(line)["planning_times"] if t is not None])
            budget = k * WorldConfig().dt
            rows.append({
                "execute": k, "budget_s": budget, "horizons": int(times.size),
                "planning_s_median": float(np.median(times)), "planning_s_p95": float(np.percentile(times, 95)),
                "planning_s_max": float(times.max()),
                "share_over_budget": float(np.mean(times > budget)),
                "histogram_s": np.histogram(times, bins=[0, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 1e9])[0].tolist(),
                "histogram_edges_s": [0, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, "inf"],
                "rh": summary["rh"], "rh_full": summary["rh_full"], "sr": summary["sr"], "arrival": summary["arrival"],
                "gr": summary["gr"], "compile_s": summary["compile_s"], "wall_s": wall,
            })
            print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=15)
    ap.add_argument("--humans", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--execute", type=int, nargs="*", default=[4, 8, 16])
    ap.add_argument("--cadence-trials", type=int, default=6)
    ap.add_argument("--cadence-robots", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1000, help="tuning seed of the cadence runs (0 is the evaluation seed)")
    ap.add_argument("--gentle-acceleration", type=float, default=None, metavar="A",
                    help="also time the layer with SafetyConfig.gentle_acceleration = A (m/s^2), same process")
    ap.add_argument("--out", default=str(common.RESULTS / "bench_safety.json"))
    args = ap.parse_args(argv)
    if args.seed == 0:
        ap.error("--seed 0 is the evaluation seed; benchmark on another")
    info = common.machine_info()
    result = {"layer": layer_cost(args.robots, args.humans, args.repeats, args.seed)}
    print(json.dumps(result["layer"]), flush=True)
    if args.gentle_acceleration is not None:
        result["layer_gentle"] = layer_cost(args.robots, args.humans, args.repeats, args.seed, args.gentle_acceleration)
        print(json.dumps(result["layer_gentle"]), flush=True)
    result["cadence"] = cadence(args.execute, args.cadence_trials, args.cadence_robots, args.seed) if args.execute else []
    result["machine"] = common.machine_with_load(info)
    result["command"] = "python eval/bench_safety.py " + " ".join(sys.argv[1:] if argv is None else argv)
    common.write_json(args.out, common.clean(result))
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
