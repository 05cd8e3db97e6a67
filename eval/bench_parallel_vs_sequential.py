"""Parallel root (one sampler call for all robots) vs the paper's no-parallelization ablation.

    python eval/bench_parallel_vs_sequential.py [--robots 6 9 12 15] [--segments 20] [--humans 15]
                                                [--out eval/results/bench_parallel_vs_sequential.json]

For each robot count, --segments random segments (empty map, --humans constant-velocity walkers
predicted perfectly, robots at rest with starts/goals 7-12 m apart; see eval/bench_cbs.py), and
for each segment one ``plan_segment`` call of each kind, interleaved (parallel, sequential,
parallel, ...) so machine load affects both alike. Same keys, so both search the same tree
(the sequential root equals the batched one up to float rounding). Compile time is measured
on a warm-up segment per robot count and reported apart. Reports median / p95 wall time per
call, their ratio, and the root-only times (the only part that differs).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import numpy as np

import common
from bench_cbs import crossing_state, make_trial
from mrrd_jax import segment
from mrrd_jax.config import PlanConfig, WorldConfig
from mrrd_jax.segment import default_planner, plan_segment


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(out.paths if hasattr(out, "paths") else out)
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, nargs="+", default=[6, 9, 12, 15])
    ap.add_argument("--segments", type=int, default=20)
    ap.add_argument("--humans", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(common.RESULTS / "bench_parallel_vs_sequential.json"))
    args = ap.parse_args()
    planner = default_planner()
    config = PlanConfig()
    world = WorldConfig()
    # the programs plan_segment uses (same cache entry: conflict-based search, search=None)
    progs = segment._programs(planner.graphdef, planner.config, segment._search_config(config), None)
    rows = []
    machine = common.machine_info()  # at the start: its load average is the load before
    for n in args.robots:
        load_before = common.load_average()
        warm = crossing_state(n, args.humans, world.horizon)
        key = jax.random.PRNGKey(0)
        _, c_par = _timed(lambda: plan_segment(warm, planner, key=key, config=config, pad=False))
        _, c_seq = _timed(lambda: plan_segment(warm, planner, key=key, config=config, sequential_root=True, pad=False))
        rng = np.random.default_rng(args.seed + n)
        par, seq, root_par, root_seq, same = [], [], [], [], []
        for i in range(args.segments):
            state = make_trial(rng, n, args.humans, world.horizon, world.dt)
            k = jax.random.PRNGKey(i)
            a, t = _timed(lambda: plan_segment(state, planner, key=k, config=config, pad=False))
            par.append(t)
            b, t = _timed(lambda: plan_segment(state, planner, key=k, config=config, sequential_root=True, pad=False))
            seq.append(t)
            same.append(bool(np.allclose(np.asarray(a.paths), np.asarray(b.paths), atol=1e-3)))
            _, t = _timed(lambda: progs.init(planner.params, k, state))
            root_par.append(t)
            _, t = _timed(lambda: segment._sequential_root(progs, planner.params, k, state).paths)
            root_seq.append(t)
        row = {
            "robots": n, "segments": args.segments,
            "parallel_median_s": float(np.median(par)), "parallel_p95_s": float(np.percentile(par, 95)),
            "sequential_median_s": float(np.median(seq)), "sequential_p95_s": float(np.percentile(seq, 95)),
            "ratio_sequential_over_parallel": float(np.median(seq) / np.median(par)),
            "root_parallel_median_s": float(np.median(root_par)), "root_sequential_median_s": float(np.median(root_seq)),
            "root_ratio": float(np.median(root_seq) / np.median(root_par)),
            "same_paths_fraction": float(np.mean(same)),
            "compile_first_call_parallel_s": c_par, "compile_first_call_sequential_s": c_seq,
            "loadavg_before": load_before, "loadavg_after": common.load_average(),
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
    out = {"rows": rows, "command": " ".join(["python"] + sys.argv), "machine": common.machine_with_load(machine)}
    common.write_json(args.out, out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
