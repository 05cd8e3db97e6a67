"""Soak test of the compiled, vmapped rollout: many random trials, count what goes wrong.

    python eval/soak.py [--trials 200] [--chunk 5] [--robots 3 6] [--samples B] [--steps S]
                        [--max-expansions E] [--seed 0] [--data DIR] [--out eval/results/soak.json]

Settings: the 4 built-in maps (empty, simple, spheres, spheres_sparse) x the crowds (ucy when
the ETH/UCY folder is found, social_force always); --trials are split evenly over the settings.
Each chunk of --chunk trials is one ``make_scenarios`` call (its own seed; 10-20 humans; a robot
count drawn uniformly from --robots, padded to the largest count so every chunk has the same
shapes) and one call of ONE compiled ``make_rollout_batch`` function, reused for every map and
crowd (maps and crowds have fixed capacities). Perfect prediction.

Per trial it records: an exception in its chunk (scenario, rollout or metrics; the whole chunk
counts as failed), non-finite executed or planned positions, a "teleport" (an executed step
faster than 3 m/s), and the metrics of ``batch_rollout_metrics``; per setting ``summarize`` of
those metrics (for information: the point of the soak is the failure counts), statuses and
expansions. Writes a JSON file with counts per map / crowd, failures, NaN count, wall time,
machine load and the configuration.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
import traceback

import jax
import numpy as np

import common
from common import clean, uptime
from mrrd_jax.config import CBSConfig, PlanConfig, SamplerConfig, WorldConfig
from mrrd_jax.data.eth_ucy import find_data_root
from mrrd_jax.metrics import batch_rollout_metrics, summarize
from mrrd_jax.planner import load_planner
from mrrd_jax.rolling import make_rollout_batch, pad_trials
from mrrd_jax.segment import make_compiled_planner
from mrrd_jax.status import STATUS_NAMES
from mrrd_jax.world.scenarios import make_scenarios

MAPS = ("empty", "simple", "spheres", "spheres_sparse")
TELEPORT_SPEED = 3.0  # m/s: an executed step faster than this is a jump, not motion
HUMANS = (10, 20)
HUMAN_SLOTS = 24
CROWD_STEPS = 208  # 11 x 16 + 32


def plan_config(args) -> PlanConfig:
    sampler, cbs = SamplerConfig(), CBSConfig()
    if args.samples is not None:
        sampler = dataclasses.replace(sampler, samples=args.samples)
    if args.steps is not None:
        sampler = dataclasses.replace(sampler, steps=args.steps)
    if args.max_expansions is not None:
        cbs = dataclasses.replace(cbs, max_expansions=args.max_expansions,
                                  node_capacity=max(cbs.node_capacity, 1 + 2 * args.max_expansions))
    return PlanConfig(sampler=sampler, cbs=cbs, world=WorldConfig())


def _finite_trials(rollouts, n: int) -> np.ndarray:
    """(n,) bool: executed and planned positions of the real trials are all finite."""
    pos = np.asarray(rollouts.positions)[:n].reshape(n, -1)
    plan = np.asarray(rollouts.planned)[:n].reshape(n, -1)
    return np.isfinite(pos).all(axis=1) & np.isfinite(plan).all(axis=1)


def _step_speeds(rollouts, scenarios, n: int, dt: float) -> np.ndarray:
    """(n, N, L) m/s, speed of every executed step |x_{t+1} - x_t| / dt; 0 for padding robots."""
    pos = np.asarray(rollouts.positions)[:n]
    mask = np.asarray(scenarios.robot_mask)[:n]
    speed = np.linalg.norm(np.diff(pos, axis=2), axis=-1) / dt
    return np.where(mask[..., None], speed, 0.0)


def _fast_steps(speed: np.ndarray, status: np.ndarray, execute: int, limit: float) -> list[dict]:
    """Every executed step faster than ``limit`` m/s: trial, robot, step t (x_t -> x_{t+1}), its
    index within the executed segment (0: the first step of a new plan) and the robot's status."""
    out = []
    for trial, robot, t in zip(*np.nonzero(speed > limit)):
        horizon = int(t) // execute
        out.append({"trial": int(trial), "robot": int(robot), "step": int(t), "step_in_segment": int(t) % execute,
                    "speed_m_s": float(speed[trial, robot, t]), "status": STATUS_NAMES[int(status[trial, horizon, robot])]})
    return out


def run_chunk(rollout_batch, args, world, setting: dict, seed: int, n_trials: int, n_robots: int, capacity: int,
              data_root) -> dict:
    scen = make_scenarios(seed, n_trials, n_robots, setting["map"], setting["crowd"], data_root=data_root,
                          n_humans=HUMANS, steps=CROWD_STEPS, capacity=HUMAN_SLOTS, robot_capacity=capacity)
    keys = jax.random.split(jax.random.PRNGKey(seed), n_trials)
    keys, scen, n = pad_trials(keys, scen, args.chunk)
    t0 = time.perf_counter()
    out = rollout_batch(keys, scen)
    jax.block_until_ready(out.positions)
    wall = time.perf_counter() - t0
    finite = _finite_trials(out, n)
    speeds = _step_speeds(out, scen, n, world.dt)
    speed = np.max(speeds, axis=(1, 2))
    metrics = [None] * n
    ok = np.flatnonzero(finite)
    if ok.size:
        pick = lambda tree: jax.tree.map(lambda a: a[ok], tree)  # noqa: E731
        for i, m in zip(ok, batch_rollout_metrics(pick(out), pick(scen), world=world)):
            metrics[i] = m
    status = np.asarray(out.status)[:n]  # (n, I, N)
    planned = np.asarray(out.planned_flag)[:n]  # (n, I)
    real = np.asarray(scen.robot_mask)[:n]
    counted = planned[:, :, None] & real[:, None, :]
    return {
        "wall_s": wall, "n": n, "finite": finite, "speed": speed, "metrics": metrics,
        "fast_steps": _fast_steps(np.nan_to_num(speeds, nan=np.inf), status, world.execute, TELEPORT_SPEED),
        "status_counts": {STATUS_NAMES[c]: int(np.sum((status == c) & counted)) for c in STATUS_NAMES},
        "expansions": np.asarray(out.expansions)[:n][planned].tolist(),
        "unsolved_horizons": int(np.sum(~np.asarray(out.solved)[:n] & planned)),
        "planned_horizons": int(planned.sum()),
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=200, help="total trials, split evenly over map x crowd settings")
    ap.add_argument("--chunk", type=int, default=5, help="trials per compiled call")
    ap.add_argument("--robots", type=int, nargs=2, default=(3, 6), metavar=("MIN", "MAX"),
                    help="robots per trial, drawn per chunk; slots padded to MAX")
    ap.add_argument("--samples", type=int, default=None, help="SamplerConfig.samples (default: its default)")
    ap.add_argument("--steps", type=int, default=None, help="SamplerConfig.steps (default: its default)")
    ap.add_argument("--max-expansions", type=int, default=None, help="CBSConfig.max_expansions")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=None, help="ETH/UCY folder (default: MRRD_DATA or ../shared/data/eth_ucy)")
    ap.add_argument("--out", default=str(common.RESULTS / "soak.json"))
    args = ap.parse_args(argv)
    lo_r, hi_r = args.robots
    if not 1 <= lo_r <= hi_r:
        ap.error(f"--robots: need 1 <= MIN <= MAX, got {lo_r} {hi_r}")

    t_start = time.perf_counter()
    machine, uptime_before = common.machine_info(), uptime()  # machine_info's load average: the load before
    data_root = find_data_root(args.data)
    crowds = (("ucy",) if data_root is not None else ()) + ("social_force",)
    settings = [{"map": m, "crowd": c} for m in MAPS for c in crowds]
    per_setting = args.trials // len(settings)
    config = plan_config(args)
    world = config.world
    planner = load_planner()
    rollout_batch = make_rollout_batch(make_compiled_planner(planner, config), world)
    rng = np.random.default_rng(args.seed)

    results, errors = [], []
    compile_s = None
    for s_idx, setting in enumerate(settings):
        row = {**setting, "trials": 0, "exceptions": 0, "nan_trials": 0, "teleport_trials": 0, "max_step_speed": 0.0,
               "status_counts": {name: 0 for name in STATUS_NAMES.values()}, "expansions": [],
               "unsolved_horizons": 0, "planned_horizons": 0, "wall_s": 0.0, "fast_steps": []}
        trial_metrics = []
        done = 0
        while done < per_setting:
            n = min(args.chunk, per_setting - done)
            seed = int(args.seed * 100_003 + s_idx * 1_009 + done)
            n_robots = int(rng.integers(lo_r, hi_r + 1))
            row["trials"] += n
            try:
                chunk = run_chunk(rollout_batch, args, world, setting, seed, n, n_robots, hi_r, data_root)
            except Exception as exc:  # noqa: BLE001 - the soak counts every failure
                row["exceptions"] += n
                errors.append({**setting, "seed": seed, "robots": n_robots, "error": f"{type(exc).__name__}: {exc}",
                               "traceback": traceback.format_exc()[-2000:]})
                done += n
                continue
            if compile_s is None:
                compile_s = chunk["wall_s"]  # first call: compile + run
            else:
                row["wall_s"] += chunk["wall_s"]
            row["nan_trials"] += int(np.sum(~chunk["finite"]))
            row["teleport_trials"] += int(np.sum(chunk["speed"] > TELEPORT_SPEED))
            row["fast_steps"] += [{"seed": seed, "robots": n_robots, **f} for f in chunk["fast_steps"]]
            row["max_step_speed"] = max(row["max_step_speed"], float(np.nanmax(chunk["speed"])))
            for name, count in chunk["status_counts"].items():
                row["status_counts"][name] += count
            row["expansions"] += chunk["expansions"]
            row["unsolved_horizons"] += chunk["unsolved_horizons"]
            row["planned_horizons"] += chunk["planned_horizons"]
            trial_metrics += [m for m in chunk["metrics"] if m is not None]
            done += n
            print(f"[{time.perf_counter() - t_start:7.1f} s] {setting['map']:>14} / {setting['crowd']:<12} "
                  f"{done:3d}/{per_setting} trials, {n_robots} robots, chunk {chunk['wall_s']:.1f} s", flush=True)
        exp = np.asarray(row.pop("expansions"), float)
        row["expansions"] = {"mean": float(exp.mean()) if exp.size else math.nan,
                             "max": int(exp.max()) if exp.size else 0}
        row["summary"] = summarize(trial_metrics, world) if trial_metrics else None
        results.append(row)

    total = {k: sum(r[k] for r in results) for k in ("trials", "exceptions", "nan_trials", "teleport_trials")}
    report = {
        "what": "soak test of make_rollout_batch (compiled, vmapped) over maps x crowds; perfect prediction",
        "totals": total,
        "wall_s": time.perf_counter() - t_start,
        "compile_plus_first_chunk_s": compile_s,
        "rollout_wall_s_excluding_first_chunk": sum(r["wall_s"] for r in results),
        "settings": results,
        "errors": errors,
        "config": {
            "plan": dataclasses.asdict(config), "model": planner.path, "trials_per_setting": per_setting,
            "chunk": args.chunk, "robots": [lo_r, hi_r], "robot_slots": hi_r, "humans": list(HUMANS),
            "human_slots": HUMAN_SLOTS, "crowd_steps": CROWD_STEPS, "predictor": "perfect",
            "data_root": str(data_root) if data_root else None, "seed": args.seed,
            "teleport_speed_m_s": TELEPORT_SPEED,
        },
        "machine": {**common.machine_with_load(machine), "uptime_before": uptime_before, "uptime_after": uptime()},
    }
    common.write_json(args.out, clean(report))
    print(json.dumps({"totals": total, "wall_s": round(report["wall_s"], 1)}))
    return report


if __name__ == "__main__":
    main()
