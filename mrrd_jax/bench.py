"""Throughput of the foundation pieces on this machine: training steps and unguided sampling.

``run_bench()`` measures, in one process, the compile time (first call) separately from the
steady state (later calls) of

- the jitted training step of the default model at the default ``TrainConfig`` batch, on a
  synthetic track bank (steps/s and windows/s);
- unguided sampling as :meth:`Planner.sample` runs it (reverse diffusion from noise with only
  the start pinned, paths returned to the host in metres), with the training number of
  denoising steps and with ``RESPACED_STEPS`` respaced steps, for each batch size (paths/s).

It also records the machine (platform, processor, CPU count, load average, JAX version,
backend, devices). Timings are wall-clock seconds of blocking calls; on a shared machine they
vary with the load, so the load average at the start and an optional free-text ``note`` are
stored with them.
"""

from __future__ import annotations

import datetime
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import jax
import numpy as np

from mrrd_jax.config import SamplerConfig, TrainedModelConfig
from mrrd_jax.machine import machine_info

RESPACED_STEPS = SamplerConfig().steps  # denoising steps of the respaced sampler (the planner's default)
DEFAULT_OUT = Path("mrrd_bench") / "bench_foundation.json"  # under the working folder, never a committed file
QUICK = dict(train_steps=5, sample_batches=(16, 64), repeats=2)


def _resolve_planner(planner) -> tuple[Any, dict]:
    """The planner to sample from and a description of where it came from."""
    from mrrd_jax.checkpoint import CheckpointError
    from mrrd_jax.model import count_params

    if planner is not None:
        return planner, {"source": "given", "path": planner.path, "parameters": count_params(planner.params)}
    from mrrd_jax.planner import load_planner, planner_from_params

    try:
        planner = load_planner()
        return planner, {"source": "bundled", "path": planner.path, "parameters": count_params(planner.params)}
    except CheckpointError as exc:
        from mrrd_jax.train import init_state

        cfg = TrainedModelConfig()
        params = init_state(cfg).ema_params
        planner = planner_from_params(cfg, params)
        info = {"source": "fresh", "reason": f"bundled model not loadable: {exc}", "parameters": count_params(params)}
        return planner, info


def time_train_steps(cfg: TrainedModelConfig, bank, steps: int) -> dict:
    """Compile time of the first train step on ``bank`` and steady-state steps/s over ``steps`` more."""
    from mrrd_jax.model import count_params
    from mrrd_jax.train import init_state, make_train_step

    if steps < 1:
        raise ValueError(f"train_steps must be >= 1, got {steps}")
    state = init_state(cfg)
    step_fn = make_train_step(cfg)
    t0 = time.perf_counter()
    state, loss = step_fn(state, bank)
    loss.block_until_ready()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        state, loss = step_fn(state, bank)
    loss.block_until_ready()
    run = time.perf_counter() - t0
    return {
        "batch_size": cfg.train.batch_size,
        "parameters": count_params(state.params),
        "compile_s": first,  # first call: trace + XLA compile + one step
        "timed_steps": steps,
        "steady_s_per_step": run / steps,
        "steps_per_s": steps / run,
        "windows_per_s": steps * cfg.train.batch_size / run,
        "final_loss": float(loss),
    }


def bench_training(cfg: TrainedModelConfig, steps: int, *, synthetic_paths: int = 500) -> dict:
    """:func:`time_train_steps` on synthetic walks (no data needed)."""
    from mrrd_jax.training_data import training_banks

    if steps < 1:
        raise ValueError(f"train_steps must be >= 1, got {steps}")
    bank, _, _ = training_banks("synthetic", horizon=cfg.model.horizon, u_max=cfg.model.u_max, synthetic_paths=synthetic_paths)
    return time_train_steps(cfg, bank, steps)


def bench_sampling(planner, batch: int, steps: int | None, repeats: int) -> dict:
    """First-call and steady-state time of ``planner.sample`` for ``batch`` paths."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    start, goal = np.zeros(2, np.float32), np.array([8.0, 0.0], np.float32)
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    paths = planner.sample(key, start, goal, 80, batch, steps=steps)  # returns host numpy: blocking
    first = time.perf_counter() - t0
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        paths = planner.sample(jax.random.fold_in(key, i + 1), start, goal, 80, batch, steps=steps)
        times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    return {
        "batch": batch,
        "denoising_steps": steps if steps is not None else planner.config.diffusion.steps,
        "first_call_s": first,
        "compile_s": max(first - median, 0.0),  # first call minus one steady call
        "steady_median_s": median,
        "steady_min_s": min(times),
        "paths_per_s": batch / median,
        "finite": bool(np.all(np.isfinite(paths))),
    }


def run_bench(
    planner=None,
    *,
    out: str | Path | None = None,
    train_steps: int = 30,
    sample_batches: Sequence[int] = (16, 64, 256),
    repeats: int = 5,
    note: str | None = None,
    progress: bool = False,
) -> dict:
    """Measure training and sampling throughput; optionally write the JSON to ``out``.

    planner: the planner to sample from; None loads the bundled one, or initialises a fresh
    default model if that cannot be loaded (the result says which). Training always uses the
    default model and ``TrainConfig`` batch on a synthetic bank. progress: print one line to
    stderr before each measurement (each starts with a compile).
    """
    def say(message: str) -> None:
        if progress:
            print(f"bench: {message}", file=sys.stderr, flush=True)

    batches = [int(b) for b in sample_batches]
    if not batches or min(batches) < 1:
        raise ValueError(f"sample_batches must be positive integers, got {list(sample_batches)}")
    t_all = time.perf_counter()
    result: dict = {
        "benchmark": "foundation: train step + unguided sampling",
        "timestamp_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "settings": {"train_steps": train_steps, "sample_batches": batches, "repeats": repeats, "respaced_steps": RESPACED_STEPS},
    }
    say("loading the planner ...")
    planner, result["planner"] = _resolve_planner(planner)
    train_cfg = TrainedModelConfig()
    say(f"training step, batch {train_cfg.train.batch_size} (compile, then {train_steps} timed) ...")
    result["train"] = {"model": "default ModelConfig", **bench_training(train_cfg, train_steps)}
    train_sampling_steps = planner.config.diffusion.steps
    step_counts = [None] + ([RESPACED_STEPS] if RESPACED_STEPS < train_sampling_steps else [])
    result["sampling"] = []
    for s in step_counts:
        for b in batches:
            say(f"sampling {b} paths, {train_sampling_steps if s is None else s} denoising steps "
                f"(compile, then {repeats} timed) ...")
            result["sampling"].append(bench_sampling(planner, b, s, repeats))
    result["total_wall_s"] = time.perf_counter() - t_all
    result["note"] = note
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
    return result
