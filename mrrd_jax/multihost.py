"""Trials sharded across processes (hosts): every process runs its share, every process gets all results.

:func:`mrrd_jax.rolling.make_rollout_batch` splits the trial axis over the devices of one
process. :func:`make_rollout_global` does the same over the devices of *every* process of a
``jax.distributed`` job (several hosts, or several processes on one machine), with the same
per-device program (``shard_map`` of the vmapped rollout, no communication while it runs) and
one all-gather at the end, so each process returns the whole batch as numpy arrays.

Launch one process per host (here two on one machine; CPU collectives use gloo)::

    python -m mrrd_jax.multihost --coordinator localhost:12355 --processes 2 --process-id 0 --trials 8 &
    python -m mrrd_jax.multihost --coordinator localhost:12355 --processes 2 --process-id 1 --trials 8

Every process builds the same trials (``make_scenarios`` is deterministic in its seed), feeds
the block its own devices hold, and receives all T trials; the results equal a single-process
run of the same trials (tests/test_multihost.py). T must be a multiple of the global device
count (:func:`mrrd_jax.rolling.pad_trials`).
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np
from jax.experimental import multihost_utils

from mrrd_jax.config import PlanConfig, WorldConfig
from mrrd_jax.rolling import make_rollout, resolved_safety, shard_trials
from mrrd_jax.segment import make_compiled_planner
from mrrd_jax.world.scenarios import make_scenarios


def initialize(coordinator: str, processes: int, process_id: int) -> None:
    """``jax.distributed.initialize`` with explicit arguments, checked (call before any other JAX work)."""
    if processes < 1 or not 0 <= process_id < processes:
        raise ValueError(f"process_id must be in [0, {processes}), got {process_id}")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=processes, process_id=process_id)


def make_rollout_global(plan_fn, world: WorldConfig = WorldConfig(), predictor: str = "perfect", safety=None):
    """run(keys (T,), scenarios (leading T)) -> Rollout of numpy arrays, T trials over every process's devices.

    Call it with the SAME keys and scenarios in every process. ``plan_fn``, ``safety`` as for
    :func:`mrrd_jax.rolling.make_rollout` (e.g. :func:`mrrd_jax.segment.make_compiled_planner`,
    :func:`mrrd_jax.rolling.resolved_safety`).
    """
    devices = jax.devices()  # all processes' devices, in a global order every process agrees on
    mesh = jax.sharding.Mesh(np.asarray(devices), ("trials",))
    spec = jax.sharding.PartitionSpec("trials")
    sharding = jax.sharding.NamedSharding(mesh, spec)
    jitted = jax.jit(shard_trials(jax.vmap(make_rollout(plan_fn, world, predictor, safety)), mesh, spec))

    def to_global(a):
        host = np.asarray(a)  # every process holds all T rows; each device takes its block
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    def run(keys, scenarios):
        t = keys.shape[0]
        if t % len(devices):
            raise ValueError(f"{t} trials do not split over {len(devices)} devices in {jax.process_count()} "
                             "processes; pad with mrrd_jax.rolling.pad_trials()")
        out = jitted(to_global(keys), jax.tree.map(to_global, scenarios))
        return multihost_utils.process_allgather(out, tiled=True)

    return run


def main(argv=None) -> dict:
    """The launch example of the module docstring: T trials of the bundled model, summary printed by process 0."""
    ap = argparse.ArgumentParser(description="Run T rollouts sharded over the processes of a jax.distributed job.")
    ap.add_argument("--coordinator", required=True, help="host:port of process 0")
    ap.add_argument("--processes", type=int, required=True)
    ap.add_argument("--process-id", type=int, required=True)
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--robots", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=WorldConfig.max_iterations)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    initialize(args.coordinator, args.processes, args.process_id)
    world = WorldConfig(max_iterations=args.iterations)
    config = PlanConfig(world=world)
    scen = make_scenarios(args.seed, args.trials, args.robots, "empty", "social_force")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.trials)
    out = make_rollout_global(make_compiled_planner(None, config), world, safety=resolved_safety(config))(keys, scen)
    summary = {"processes": jax.process_count(), "devices": jax.device_count(), "trials": int(out.arrived.shape[0]),
               "all_arrived": int(np.all(out.arrived[:, : args.robots], axis=1).sum())}
    if jax.process_index() == 0:
        print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
