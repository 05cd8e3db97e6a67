"""Benchmark plan_segment (root + conflict-based search) on random 15-robot segments.

    python eval/bench_cbs.py [--trials 100] [--robots 15] [--humans 15] [--model DIR]
                             [--samples B] [--steps S] [--solver ddpm|ddim] [--max-expansions E] [--node-capacity K]
                             [--time-budget S] [--out eval/results/bench_cbs.json]

Each trial: the empty 20 m x 20 m map; --humans random walkers (uniform start, uniform heading,
constant speed ~ N(1.2, 0.15) m/s clipped to [0.8, 1.6]) predicted perfectly over the horizon;
--robots robots with starts and goals 7-12 m apart, starts >= 1 m from humans and >= 1 m from
each other (mrrd_jax.world.scenarios.sample_starts_goals); robots at rest. One plan_segment call
(Python driver) per trial with key PRNGKey(trial).

Reported: fraction solved (collision-free among robots without the fallback), expansions
(median, p95, max), wall time per call (median, p95, max; compile excluded: a warm-up call on a
15-robot crossing compiles every program first and is timed separately), process CPU time per
call (all threads; a shared machine inflates wall time, not CPU time), a breakdown of one root
call and one expansion, robot statuses, the machine (with load averages) and the configs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

import common
from mrrd_jax import segment
from mrrd_jax.config import SOLVERS, CBSConfig, PlanConfig, SamplerConfig
from mrrd_jax.planner import load_planner
from mrrd_jax.segment import SegmentState, plan_segment
from mrrd_jax.status import STATUS_NAMES
from mrrd_jax.world.maps import get_map
from mrrd_jax.world.scenarios import sample_starts_goals


def random_walkers(rng: np.random.Generator, m: int, horizon: int, dt: float) -> np.ndarray:
    """(m, H, 2) m: walkers from uniform starts in [-9, 9]^2 at constant velocity (~1.2 m/s)."""
    p0 = rng.uniform(-9.0, 9.0, (m, 2))
    heading = rng.uniform(0.0, 2 * np.pi, m)
    speed = np.clip(rng.normal(1.2, 0.15, m), 0.8, 1.6)
    v = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    return (p0[:, None, :] + v[:, None, :] * dt * np.arange(horizon)[None, :, None]).astype(np.float32)


def make_trial(rng: np.random.Generator, n_robots: int, n_humans: int, horizon: int, dt: float) -> SegmentState:
    wmap = get_map("empty")
    humans = random_walkers(rng, n_humans, horizon, dt)
    starts, goals = sample_starts_goals(rng, n_robots, wmap, humans[:, 0], np.ones(n_humans, bool), map_name="empty")
    return SegmentState.create(starts, goals, humans=humans, map=wmap)


def crossing_state(n: int, m: int, horizon: int) -> SegmentState:
    """n robots on a 5 m circle heading to the antipodes (needs the search), m humans standing in a
    far corner: the same shapes as the trials, so it compiles every program they use."""
    a = 2 * np.pi * np.arange(n) / n
    starts = 5.0 * np.stack([np.cos(a), np.sin(a)], axis=1)
    return SegmentState.create(starts, -starts, humans=np.full((m, horizon, 2), 9.5))


def _pct(values, q) -> float:
    return float(np.percentile(np.asarray(values, float), q)) if len(values) else float("nan")


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    jax.block_until_ready(out)
    return out, time.perf_counter() - t0


def breakdown(planner, config: PlanConfig, states, repeats: int = 3) -> dict:
    """Median wall time of one root call, one expansion and the fallback/finish (warm programs).

    states should have root conflicts (the expansion is forced; its cost does not depend on values)."""
    # the programs plan_segment uses (same cache entry: conflict-based search, search=None)
    progs = segment._programs(planner.graphdef, planner.config, segment._search_config(config), None)
    key = jax.random.PRNGKey(0)
    root_t, step_t, fin_t = [], [], []
    for state in states:
        for _ in range(repeats):
            tree, t = _timed(progs.init, planner.params, key, state)
            root_t.append(t)
            tree2, t = _timed(progs.step, planner.params, key, state, tree)
            step_t.append(t)
            _, t = _timed(progs.finish, tree2, state)
            fin_t.append(t)
    return {"root_s": float(np.median(root_t)), "expansion_s": float(np.median(step_t)),
            "finish_s": float(np.median(fin_t))}


def warm_up_programs(planner, config: PlanConfig, robots: int, humans: int) -> tuple[float, float]:
    """(first call s including compile, warm call s) of plan_segment on a crossing that needs the search."""
    warm_state = crossing_state(robots, humans, planner.config.model.horizon)
    _, compile_s = _timed(lambda: plan_segment(warm_state, planner, key=jax.random.PRNGKey(0), config=config, pad=False).paths)
    _, warm_s = _timed(lambda: plan_segment(warm_state, planner, key=jax.random.PRNGKey(0), config=config, pad=False).paths)
    return compile_s, warm_s


def run_trials(planner, config: PlanConfig, robots: int, humans: int, trials: int, seed: int,
               verbose: bool = True) -> list[dict]:
    """One timed plan_segment call per random trial (warm programs): a row per trial."""
    rng = np.random.default_rng(seed)
    horizon = planner.config.model.horizon
    states = [make_trial(rng, robots, humans, horizon, config.world.dt) for _ in range(trials)]
    rows = []
    for trial, state in enumerate(states):
        t0, c0 = time.perf_counter(), time.process_time()
        plan, tree = plan_segment(state, planner, key=jax.random.PRNGKey(trial), config=config, return_tree=True, pad=False)
        jax.block_until_ready(plan.paths)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        status = np.asarray(plan.status)
        rows.append({
            "trial": trial, "wall_s": wall, "cpu_s": cpu, "expansions": int(plan.expansions), "solved": bool(plan.solved),
            "root_conflicts": int(tree.collisions[0]), "search_conflicts": int(plan.search_conflicts),
            "remaining_conflicts": int(plan.remaining_conflicts), "nodes": int(tree.n_used),
            "status_counts": {STATUS_NAMES[s]: int(np.sum(status == s)) for s in STATUS_NAMES},
        })
        if verbose:
            print(f"trial {trial:3d}: {wall:6.3f} s, {rows[-1]['expansions']:2d} expansions, root conflicts "
                  f"{rows[-1]['root_conflicts']}, solved {rows[-1]['solved']}", flush=True)
    return rows


def summarize(rows: list[dict], config: PlanConfig) -> dict:
    walls = [r["wall_s"] for r in rows]
    exps = [r["expansions"] for r in rows]
    statuses = {name: int(sum(r["status_counts"][name] for r in rows)) for name in STATUS_NAMES.values()}
    return {
        "trials": len(rows),
        "solved_fraction": float(np.mean([r["solved"] for r in rows])),
        "remaining_conflicts_total": int(sum(r["remaining_conflicts"] for r in rows)),
        "root_conflicts_median": _pct([r["root_conflicts"] for r in rows], 50),
        "root_conflict_free_fraction": float(np.mean([r["root_conflicts"] == 0 for r in rows])),
        "expansions_median": _pct(exps, 50), "expansions_p95": _pct(exps, 95), "expansions_max": int(max(exps)),
        "hit_max_expansions_fraction": float(np.mean([e >= config.cbs.max_expansions for e in exps])),
        # a search capped at c expansions is a prefix of this one (same key, same pool): solved within c
        "solved_fraction_by_cap": {str(c): float(np.mean([r["solved"] and r["expansions"] <= c for r in rows]))
                                   for c in (0, 2, 4, 8, 12, 16, 24, 32, 48) if c <= config.cbs.max_expansions},
        "wall_s_median": _pct(walls, 50), "wall_s_p95": _pct(walls, 95), "wall_s_max": float(max(walls)),
        # process CPU time (all threads): insensitive to other jobs on a shared machine
        "cpu_s_median": _pct([r["cpu_s"] for r in rows], 50), "cpu_s_p95": _pct([r["cpu_s"] for r in rows], 95),
        "robot_status_totals": statuses,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--robots", type=int, default=15)
    ap.add_argument("--humans", type=int, default=15)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="model directory (default: the bundled model)")
    ap.add_argument("--samples", type=int, default=None, help="SamplerConfig.samples (default: its default)")
    ap.add_argument("--steps", type=int, default=None, help="SamplerConfig.steps (default: its default)")
    ap.add_argument("--solver", default=None, choices=SOLVERS, help="SamplerConfig.solver")
    ap.add_argument("--max-expansions", type=int, default=None)
    ap.add_argument("--node-capacity", type=int, default=None)
    ap.add_argument("--time-budget", type=float, default=None, help="CBSConfig.time_budget_s (s)")
    ap.add_argument("--out", default=str(common.RESULTS / "bench_cbs.json"))
    args = ap.parse_args()
    if args.trials < 1:
        ap.error("--trials must be >= 1")

    sampler_changes = {k: v for k, v in (("samples", args.samples), ("steps", args.steps), ("solver", args.solver))
                       if v is not None}
    cbs_changes = {k: v for k, v in (("max_expansions", args.max_expansions), ("node_capacity", args.node_capacity),
                                     ("time_budget_s", args.time_budget)) if v is not None}
    config = PlanConfig(sampler=SamplerConfig(**sampler_changes), cbs=CBSConfig(**cbs_changes))
    planner = load_planner(args.model)
    machine = common.machine_info()  # at the start: its load average is the load before

    compile_s, warm_s = warm_up_programs(planner, config, args.robots, args.humans)
    rows = run_trials(planner, config, args.robots, args.humans, args.trials, args.seed)
    warm_state = crossing_state(args.robots, args.humans, planner.config.model.horizon)
    summary = summarize(rows, config)
    summary.update({
        "first_call_s_including_compile": compile_s, "warm_call_same_state_s": warm_s,
        "breakdown_median_s": breakdown(planner, config, [warm_state], repeats=5),
        "targets": {"wall_s_median": 0.20, "wall_s_p95": 0.40},  # issue 17 (was 0.5 / 1.6)
    })
    result = {
        "summary": summary,
        "machine": common.machine_with_load(machine),
        "config": {
            "plan": dataclasses.asdict(config), "model": planner.path, "robots": args.robots,
            "humans": args.humans, "seed": args.seed, "map": "empty",
        },
        "trials": rows,
    }
    out = common.write_json(args.out, result)
    print(json.dumps({"summary": summary, "machine": result["machine"]}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
