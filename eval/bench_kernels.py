"""The two exact rewrites of the sampler's hot loop, old against new in one process.

    python eval/bench_kernels.py [--rows 240] [--humans 15] [--repeats 50]
                                 [--out eval/results/bench_kernels.json]

1. U-net forward of the bundled model on R rows (15 robots x 16 samples = 240): the library's
   ``flax.nnx.GroupNorm`` against ``mrrd_jax.model.GroupNorm`` (same weights, same outputs);
2. one guidance-gradient evaluation on R paths among M predicted humans (some absent) on the
   "spheres" map with two active sphere constraints per row: ``jax.grad`` of the per-path
   reference ``costs.total_cost`` (vmapped) against the batched ``costs.batched_total_cost``
   with the scene prepared once.

Each pair runs interleaved (old, new, old, new, ...) after compiling both; medians are reported
with compile time apart, the largest output difference, and the load before and after.
3. The forward's cost per row at several batch sizes (one 6-robot root is 96 rows; a vmapped
   batch of 16 such trials is 1536): what batching trials can buy on this machine.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

import common
from mrrd_jax.config import SamplerConfig, WorldConfig
from mrrd_jax.costs import (CostParams, GuidanceWeights, batched_total_cost, constraint_windows, prepare_scene,
                            total_cost)
from mrrd_jax.model import GroupNorm
from mrrd_jax.planner import load_planner
from mrrd_jax.world.maps import get_map


def _compiled(fn, *args):
    t0 = time.perf_counter()
    exe = jax.jit(fn).lower(*args).compile()
    return exe, time.perf_counter() - t0


def interleaved(old, new, args_old, args_new, repeats: int) -> tuple[float, float]:
    """Median seconds of old and new, called alternately (both warm)."""
    jax.block_until_ready(old(*args_old))
    jax.block_until_ready(new(*args_new))
    t_old, t_new = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(old(*args_old))
        t_old.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        jax.block_until_ready(new(*args_new))
        t_new.append(time.perf_counter() - t0)
    return float(np.median(t_old)), float(np.median(t_new))


def bench_forward(planner, rows: int, repeats: int) -> dict:
    gd, params = planner.graphdef, planner.params
    h = planner.horizon
    kx, kg = jax.random.split(jax.random.PRNGKey(0))
    x = jax.random.normal(kx, (rows, h, 2))
    t = jnp.arange(rows, dtype=jnp.int32) % planner.config.diffusion.steps
    goal = 0.3 * jax.random.normal(kg, (rows, 2))
    urgency = jnp.linspace(40, 190, rows).astype(jnp.int32)
    n_pins = jnp.full((rows,), 2, jnp.int32)

    def forward(p, x):
        return nnx.merge(gd, p)(x, t, goal, urgency, n_pins)

    new, new_compile = _compiled(forward, params, x)
    fast_call = GroupNorm.__call__
    GroupNorm.__call__ = nnx.GroupNorm.__call__  # the library layer, for the reference program only
    try:  # a distinct function object, so jit traces it again (with the library layer)
        old, old_compile = _compiled(lambda p, x: forward(p, x), params, x)
    finally:
        GroupNorm.__call__ = fast_call
    old_s, new_s = interleaved(old, new, (params, x), (params, x), repeats)
    return {"rows": rows, "library_groupnorm_s": old_s, "rewritten_groupnorm_s": new_s, "speedup": old_s / new_s,
            "max_abs_output_difference": float(jnp.max(jnp.abs(old(params, x) - new(params, x)))),
            "compile_s": {"library": old_compile, "rewritten": new_compile}}


def bench_guidance(rows: int, humans: int, repeats: int) -> dict:
    cfg, world = SamplerConfig(), WorldConfig()
    weights, params = GuidanceWeights.from_config(cfg), CostParams.from_config(cfg, world)
    h, slots = world.horizon, cfg.constraint_slots
    keys = jax.random.split(jax.random.PRNGKey(1), 5)
    paths = 4.0 * jax.random.normal(keys[0], (rows, h, 2))
    hum = 4.0 * jax.random.normal(keys[1], (humans, h, 2))
    present = jax.random.uniform(keys[2], (humans, h)) < 0.9
    centres = 4.0 * jax.random.normal(keys[3], (rows, slots, 2))
    times = jax.random.randint(keys[4], (rows, slots), 0, h)
    cmask = jnp.zeros((rows, slots), bool).at[:, :2].set(True)
    world_map = get_map("spheres")

    def reference(paths, centres, times, cmask, hum, present):
        def one(p, c, t, m):
            return total_cost(p, centres=c, times=t, constraint_mask=m, humans=hum, human_mask=present,
                              world_map=world_map, weights=weights, params=params)

        return jax.vmap(jax.grad(one))(paths, centres, times, cmask)

    def batched(paths, centres, window, scene):
        return jax.grad(lambda p: jnp.sum(batched_total_cost(p, centres, window, scene, weights, params)))(paths)

    scene = prepare_scene(hum, present, world_map)  # once per sampler call, outside the loop
    window = constraint_windows(times, cmask, h, params)
    old_args, new_args = (paths, centres, times, cmask, hum, present), (paths, centres, window, scene)
    old, old_compile = _compiled(reference, *old_args)
    new, new_compile = _compiled(batched, *new_args)
    old_s, new_s = interleaved(old, new, old_args, new_args, repeats)
    return {"rows": rows, "humans": humans, "map": "spheres", "active_constraints_per_row": 2,
            "reference_per_path_s": old_s, "batched_s": new_s, "speedup": old_s / new_s,
            "max_abs_gradient_difference": float(jnp.max(jnp.abs(old(*old_args) - new(*new_args)))),
            "compile_s": {"reference": old_compile, "batched": new_compile}}


def forward_per_row(planner, rows: list[int], repeats: int) -> list[dict]:
    """Median forward time per row of the bundled U-net at several batch sizes (what batching buys)."""
    gd, h = planner.graphdef, planner.horizon
    out = []
    for r in rows:
        x = jax.random.normal(jax.random.PRNGKey(r), (r, h, 2))
        ints = jnp.zeros((r,), jnp.int32)
        fwd, compile_s = _compiled(lambda p, x: nnx.merge(gd, p)(x, ints + 5, jnp.zeros((r, 2)), ints + 60, ints + 2),
                                   planner.params, x)
        jax.block_until_ready(fwd(planner.params, x))
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fwd(planner.params, x))
            times.append(time.perf_counter() - t0)
        med = float(np.median(times))
        out.append({"rows": r, "median_s": med, "us_per_row": 1e6 * med / r, "compile_s": compile_s})
        print(out[-1], flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=240, help="paths per call (robots x samples)")
    ap.add_argument("--humans", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--batch-rows", type=int, nargs="*", default=[96, 240, 480, 960, 1536],
                    help="row counts of the per-row forward sweep (96: one 6-robot root, 1536: 16 of them)")
    ap.add_argument("--out", default=str(common.RESULTS / "bench_kernels.json"))
    args = ap.parse_args(argv)
    machine = common.machine_info()  # at the start: its load average is the load before
    planner = load_planner()
    result = {"what": __doc__.strip().splitlines()[0], "forward": bench_forward(planner, args.rows, args.repeats),
              "guidance_gradient": bench_guidance(args.rows, args.humans, args.repeats),
              "forward_per_row": forward_per_row(planner, args.batch_rows, max(5, args.repeats // 5))}
    result["machine"] = common.machine_with_load(machine)
    common.write_json(args.out, result)
    print({k: result[k] for k in ("forward", "guidance_gradient")})
    return result


if __name__ == "__main__":
    main()
