"""How many compiles a field robot pays when its crowd changes: plan_segment on a 30-call sequence.

    python eval/bench_buckets.py [--calls 30] [--seed 1] [--out eval/results/bench_buckets.json]

Each call: the empty map, a robot count drawn from 1-15 and a human count from 0-40 (numpy
default_rng(--seed)), random walkers predicted perfectly and starts/goals 7-12 m apart as in
``eval/bench_cbs.py``; one ``plan_segment`` call with its default padding to capacity buckets
(robots 4/8/16, humans 16/32/48). Recorded per call: counts, padded shapes, wall time, whether
the call compiled (the jitted programs' cache grew). The sequence runs twice, in two fresh
processes sharing one empty persistent compilation cache folder: the first pays each bucket's
compile once, the second (a restart) should load them from disk.

Acceptance (issue 16): compiles <= the number of distinct buckets in the sequence.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import common


def _run_sequence(calls: int, seed: int) -> dict:
    import jax
    import numpy as np

    from bench_cbs import make_trial
    from mrrd_jax import segment
    from mrrd_jax.config import PlanConfig, WorldConfig
    from mrrd_jax.segment import default_planner, human_capacity, plan_segment, robot_capacity

    world = WorldConfig()
    planner, config = default_planner(), PlanConfig()
    rng = np.random.default_rng(seed)
    records = []
    t_start = time.perf_counter()
    for i in range(calls):
        n, m = int(rng.integers(1, 16)), int(rng.integers(0, 41))
        state = make_trial(rng, n, m, world.horizon, world.dt)
        progs = segment._programs(planner.graphdef, planner.config, segment._search_config(config), None)
        before = sum(f._cache_size() for f in (progs.init, progs.step, progs.done, progs.finish))
        t0 = time.perf_counter()
        plan = plan_segment(state, planner, key=jax.random.PRNGKey(i), config=config)
        jax.block_until_ready(plan.paths)
        wall = time.perf_counter() - t0
        after = sum(f._cache_size() for f in (progs.init, progs.step, progs.done, progs.finish))
        records.append({"call": i, "robots": n, "humans": m, "robot_slots": robot_capacity(n),
                        "human_slots": human_capacity(m), "wall_s": round(wall, 4), "compiled": after > before,
                        "programs_added": after - before, "paths_shape": list(plan.paths.shape)})
        print(f"call {i:2d}: {n:2d} robots, {m:2d} humans -> ({robot_capacity(n)}, {human_capacity(m)}) "
              f"{wall:7.2f} s{' (compiled)' if after > before else ''}", file=sys.stderr, flush=True)
    buckets = sorted({(r["robot_slots"], r["human_slots"]) for r in records})
    return {"records": records, "buckets": [list(b) for b in buckets], "bucket_count": len(buckets),
            "calls_that_compiled": sum(r["compiled"] for r in records), "total_s": time.perf_counter() - t_start}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default=str(common.RESULTS / "bench_buckets.json"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_run_sequence(args.calls, args.seed)))
        return
    from mrrd_jax.machine import machine_info

    info = machine_info()
    runs = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "MRRD_JAX_COMPILATION_CACHE": cache, "JAX_COMPILATION_CACHE_DIR": ""}
        for name in ("first_process", "restart_same_cache"):
            print(f"== {name}", file=sys.stderr, flush=True)
            out = subprocess.run([sys.executable, __file__, "--child", "--calls", str(args.calls), "--seed", str(args.seed)],
                                 env=env, check=True, capture_output=False, stdout=subprocess.PIPE, text=True)
            runs[name] = json.loads(out.stdout.strip().splitlines()[-1])
    first = runs["first_process"]
    result = {
        "benchmark": "plan_segment compiles over a 30-call sequence of varying robot and human counts",
        "command": "python eval/bench_buckets.py " + " ".join(sys.argv[1:]),
        "calls": args.calls, "seed": args.seed,
        "bucket_count": first["bucket_count"], "calls_that_compiled": first["calls_that_compiled"],
        "compiles_within_buckets": first["calls_that_compiled"] <= first["bucket_count"],
        "restart_wall_s_max": max(r["wall_s"] for r in runs["restart_same_cache"]["records"]),
        "first_wall_s_max": max(r["wall_s"] for r in first["records"]),
        "runs": runs,
        "machine": common.machine_with_load(info),
    }
    common.write_json(args.out, result)
    print(json.dumps({k: v for k, v in result.items() if k not in ("runs", "machine")}, indent=2))


if __name__ == "__main__":
    main()
