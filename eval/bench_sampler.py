"""Guided sampler benchmark, one process, compile time reported apart.

    python eval/bench_sampler.py [--cases 200] [--out eval/results/bench_sampler.json] [--quick]

1. Feasibility: ``--cases`` single-robot cases on the spheres map among 15 social-force humans
   (perfect prediction); infeasible-sample rate of the guided batch vs the unguided batch
   with the same keys, and whether the selected path is feasible whenever any sample is.
2. Root generation time for 6, 9, 12, 15 robots at the default (B, S) and at the reference
   configuration (B = 64, S = 25).
3. FLOPs of one root call divided by its time, against a measured matmul rate. XLA's
   ``cost_analysis`` counts a loop body once, so the count is assembled from loop-free pieces
   times their trip counts (:func:`counted_flops`); the raw whole-program figure is kept beside it.
4. Quality vs time sweep over the solver (DDPM, DDIM), B and S; quality on seed 500 (tuning).
5. Quality against the clip of the predicted x0 (``--clip-sweep-only`` reruns just this part).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import common
from flax import nnx
from mrrd_jax.config import SOLVERS, SamplerConfig, WorldConfig
from mrrd_jax.planner import load_planner
from mrrd_jax.sampler import RobotQuery, SceneInputs, compiled_generate, guidance_gradient
from mrrd_jax.world.scenarios import make_scenarios

WORLD = WorldConfig()


def single_robot_cases(n_cases: int, seed: int):
    sc = make_scenarios(seed, n_cases, 1, "spheres", "social_force", n_humans=(15, 15))
    h = WORLD.horizon
    humans = sc.crowd.positions[:, :, :h]  # (T, M, H, 2)
    present = sc.crowd.present[:, :, :h]
    queries = jax.vmap(lambda s, g: make_query_arrays(s, g))(sc.starts, sc.goals)
    scenes = SceneInputs(humans=humans, human_mask=present, world_map=sc.map)
    return queries, scenes


def make_query_arrays(start, goal, slots: int = SamplerConfig().constraint_slots) -> RobotQuery:
    n = start.shape[0]
    return RobotQuery(
        start=start, velocity=jnp.zeros_like(start), goal=goal, active=jnp.ones((n,), bool),
        robot_id=jnp.arange(n, dtype=jnp.int32), c_centres=jnp.zeros((n, slots, 2)),
        c_times=jnp.zeros((n, slots), jnp.int32), c_mask=jnp.zeros((n, slots), bool),
    )


def feasibility(planner, cfg: SamplerConfig, n_cases: int, seed: int = 100) -> dict:
    queries, scenes = single_robot_cases(n_cases, seed)
    keys = jax.random.split(jax.random.PRNGKey(seed), n_cases)
    out = {}
    for guided in (False, True):
        fn = compiled_generate(planner.graphdef, planner.config, cfg, WORLD, guided)
        batch = jax.jit(jax.vmap(fn, in_axes=(None, 0, 0, 0)))
        t0 = time.perf_counter()
        res = jax.block_until_ready(batch(planner.params, keys, queries, scenes))
        wall = time.perf_counter() - t0
        feas = np.asarray(res.feasible)[:, 0]  # (cases, B)
        chosen_ok = feas[np.arange(n_cases), np.asarray(res.choice)[:, 0]]
        any_ok = feas.any(axis=1)
        out["guided" if guided else "unguided"] = {
            "infeasible_sample_rate": float(1.0 - feas.mean()),
            "human_collision_rate": float(np.asarray(res.human_collision).mean()),
            "obstacle_collision_rate": float(np.asarray(res.obstacle_collision).mean()),
            "out_of_bounds_rate": float(np.asarray(res.out_of_bounds).mean()),
            "cases_with_a_feasible_sample": float(any_ok.mean()),
            "selected_feasible_whenever_any": bool(np.all(chosen_ok[any_ok])),
            "mean_chosen_urgency": float(np.asarray(res.chosen_urgency).mean()),
            "wall_s_including_compile": wall,
        }
    return out


def root_query(n_robots: int, seed: int):
    sc = make_scenarios(seed, 1, n_robots, "empty", "social_force", n_humans=(15, 15))
    h = WORLD.horizon
    q = make_query_arrays(sc.starts[0], sc.goals[0])
    scene = SceneInputs(humans=sc.crowd.positions[0, :, :h], human_mask=sc.crowd.present[0, :, :h], world_map=jax.tree.map(lambda a: a[0], sc.map))
    return q, scene


def guidance_evaluations(cfg: SamplerConfig, steps: int) -> int:
    """Gradient evaluations of one guided sampler call: inner steps of the guided denoising steps + final steps."""
    guided = int(np.ceil(steps * cfg.guide_fraction))
    return guided * cfg.guidance_inner_steps + cfg.final_guidance_steps


def _xla_flops(compiled) -> float | None:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    value = cost.get("flops") if cost else None
    return None if value is None else float(value)


def counted_flops(planner, cfg: SamplerConfig, q, scene) -> dict:
    """FLOPs of one root call, counted honestly.

    XLA's ``cost_analysis`` of the whole sampler counts each ``scan`` / ``fori_loop`` body once,
    whatever its trip count (``xla_whole_program``, kept for reference). The honest figure is the
    U-net forward (a loop-free call on all R rows) times the S denoising steps, plus one guidance
    gradient evaluation (loop-free) times the number of evaluations, plus the rest of the
    program counted once (the whole-program figure minus one forward and one gradient).
    """
    n, b, h = q.start.shape[0], cfg.samples, WORLD.horizon
    r = n * b
    gd = planner.graphdef
    x = jnp.zeros((r, h, 2))
    ints = jnp.zeros((r,), jnp.int32)
    fwd = jax.jit(lambda p, x: nnx.merge(gd, p)(x, ints, jnp.zeros((r, 2)), ints + 60, ints + 2))
    f_fwd = _xla_flops(fwd.lower(planner.params, x).compile())
    slots = q.c_mask.shape[1]
    start, centres = jnp.zeros((r, 2)), jnp.zeros((r, slots, 2))
    times, cmask = jnp.zeros((r, slots), jnp.int32), jnp.zeros((r, slots), bool)

    def grad(x, scene):  # the sampler's own guidance gradient (its scene preparation included)
        return guidance_gradient(scene, start, centres, times, cmask, planner.config.model.position_scale, cfg,
                                 WORLD, goal=start)(x)  # a goal per row: the goal relief (on by default) reads it

    f_grad = _xla_flops(jax.jit(grad).lower(x, scene).compile())
    fn = compiled_generate(planner.graphdef, planner.config, cfg, WORLD, True)
    f_whole = _xla_flops(fn.lower(planner.params, jax.random.PRNGKey(0), q, scene).compile())
    if None in (f_fwd, f_grad, f_whole):
        return {"unavailable": "cost_analysis gave no flops on this backend"}
    g = guidance_evaluations(cfg, cfg.steps)
    rest = max(f_whole - f_fwd - f_grad, 0.0)
    return {"unet_forward": f_fwd, "guidance_gradient": f_grad, "forward_calls": cfg.steps, "gradient_calls": g,
            "rest_counted_once": rest, "total": cfg.steps * f_fwd + g * f_grad + rest,
            "xla_whole_program": f_whole}


def time_root(planner, cfg: SamplerConfig, n_robots: int, repeats: int, flops: bool = True) -> dict:
    fn = compiled_generate(planner.graphdef, planner.config, cfg, WORLD, True)
    q, scene = root_query(n_robots, seed=n_robots)
    t0 = time.perf_counter()
    jax.block_until_ready(fn(planner.params, jax.random.PRNGKey(0), q, scene))
    compile_s = time.perf_counter() - t0
    times = []
    for r in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(planner.params, jax.random.PRNGKey(r + 1), q, scene))
        times.append(time.perf_counter() - t0)
    med = float(np.median(times))
    row = {"robots": n_robots, "samples": cfg.samples, "steps": cfg.steps, "solver": cfg.solver,
           "compile_s": compile_s, "median_s": med, "p90_s": float(np.percentile(times, 90)),
           "min_s": float(np.min(times))}
    if flops:
        counted = counted_flops(planner, cfg, q, scene)
        row["flops"] = counted
        if "total" in counted:
            row["achieved_gflops"] = counted["total"] / med / 1e9
    return row


def clip_sweep(planner, default: SamplerConfig, cases: int) -> list[dict]:
    """Per-sample feasibility (seed 500, guided) against the x0 clip, for both solvers at 4 and 10 steps."""
    rows = []
    for solver, steps in (("ddpm", 10), ("ddpm", 4), ("ddim", 10), ("ddim", 4)):
        for clip in (0.0, 0.75, 1.5, 3.0):
            cfg = dataclasses.replace(default, steps=steps, solver=solver, x0_clip=clip)
            feas = feasibility(planner, cfg, min(cases, 100), seed=500)["guided"]
            rows.append({"solver": solver, "steps": steps, "x0_clip": clip,
                         **{k: feas[k] for k in ("infeasible_sample_rate", "human_collision_rate",
                                                 "obstacle_collision_rate", "out_of_bounds_rate",
                                                 "cases_with_a_feasible_sample", "mean_chosen_urgency")}})
            print(rows[-1], flush=True)
    return rows


def matmul_rate(n: int = 1024, repeats: int = 10) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n))
    f = jax.jit(lambda x: x @ x)
    jax.block_until_ready(f(a))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(f(a))
    return 2 * n**3 * repeats / (time.perf_counter() - t0) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--quick", action="store_true", help="fewer cases/repeats, no sweep (smoke run)")
    ap.add_argument("--no-sweep", action="store_true", help="skip the B x S sweep")
    ap.add_argument("--model", default=None, help="planner directory (default: the bundled model)")
    ap.add_argument("--out", default=str(common.RESULTS / "bench_sampler.json"))
    ap.add_argument("--clip-sweep-only", action="store_true",
                    help="only the x0-clip sweep, added to (or replaced in) the existing --out JSON")
    args = ap.parse_args()
    if args.quick:
        args.cases, args.repeats = 20, 2
    machine = common.machine_info()  # at the start: its load average is the load before
    planner = load_planner(args.model)
    if args.clip_sweep_only:
        result = json.loads(Path(args.out).read_text()) if Path(args.out).exists() else {}
        result["sweep_x0_clip"] = {"machine": machine, "rows": clip_sweep(planner, SamplerConfig(), args.cases)}
        result["sweep_x0_clip"]["machine"] = common.machine_with_load(machine)
        common.write_json(args.out, result)
        print(f"wrote {args.out}")
        return
    default = SamplerConfig()
    result = {
        "machine": machine,  # completed with the load after the benchmark below
        "model": planner.path,
        "default_sampler": dataclasses.asdict(default),
        "matmul_gflops": matmul_rate(),
    }
    print("feasibility...", flush=True)
    result["feasibility"] = feasibility(planner, default, args.cases)
    print(json.dumps(result["feasibility"], indent=1), flush=True)
    print("root timing...", flush=True)
    result["root_default"] = [time_root(planner, default, n, args.repeats) for n in (6, 9, 12, 15)]
    ref = dataclasses.replace(default, samples=64, steps=25)
    result["root_reference_B64_S25"] = [time_root(planner, ref, n, max(2, args.repeats // 3)) for n in (6, 9, 12, 15)]
    print(json.dumps(result["root_default"], indent=1), flush=True)
    if not (args.quick or args.no_sweep):
        sweep = []
        for solver in SOLVERS:
            for b in (8, 16, 32):
                for s in (4, 6, 10, 25):
                    cfg = dataclasses.replace(default, samples=b, steps=s, solver=solver)
                    feas = feasibility(planner, cfg, min(args.cases, 100), seed=500)["guided"]
                    t = time_root(planner, cfg, 15, max(2, args.repeats // 3), flops=False)
                    sweep.append({"solver": solver, "samples": b, "steps": s,
                                  "infeasible_sample_rate": feas["infeasible_sample_rate"],
                                  "human_collision_rate": feas["human_collision_rate"],
                                  "obstacle_collision_rate": feas["obstacle_collision_rate"],
                                  "cases_with_a_feasible_sample": feas["cases_with_a_feasible_sample"],
                                  "mean_chosen_urgency": feas["mean_chosen_urgency"],
                                  "root_15_robots_median_s": t["median_s"]})
                    print(sweep[-1], flush=True)
        result["sweep_solver_B_S"] = sweep
        result["sweep_x0_clip"] = {"rows": clip_sweep(planner, default, args.cases)}
    result["machine"] = common.machine_with_load(machine)
    common.write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
