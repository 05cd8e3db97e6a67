"""Writes ``execution_golden.npz``: trials executed by a checkout from BEFORE the safety layer.

    PYTHONPATH=OLD_CHECKOUT python tests/data/make_execution_golden.py

(``execution_golden.npz`` was written from commit 974e539, the last one without the layer.)
``tests/test_safety.py::test_without_the_layer_execution_equals_the_golden_trials`` checks that
this checkout with the layer off executes the same trials bit for bit. A hand-written planner
(every robot straight to its goal with a key-dependent wobble, so the PRNG path is exercised)
stands in for the model: what is pinned is the execution (stopping, holding, velocities,
arrival), not the model. Only calls that exist on both sides are used.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import mrrd_jax
from mrrd_jax.config import WorldConfig
from mrrd_jax.rolling import make_rollout, rollout_host
from mrrd_jax.segment import STATUS_OK, SegmentPlan
from mrrd_jax.world.scenarios import make_scenarios

WORLD = WorldConfig(max_iterations=5)


def wobbly_plan(key, state):
    n, h = state.positions.shape[0], state.humans.shape[1]
    offset = state.goals - state.positions
    dist = jnp.linalg.norm(offset, axis=-1, keepdims=True)
    travelled = jnp.minimum(0.12 * jnp.arange(h, dtype=jnp.float32)[None], dist)
    wobble = 0.02 * jax.random.normal(key, (n, h, 2)) * (jnp.arange(h) > 0)[None, :, None]
    paths = state.positions[:, None] + travelled[..., None] * (offset / jnp.maximum(dist, 1e-9))[:, None] + wobble
    zero = jnp.zeros((), jnp.int32)
    return SegmentPlan(paths=paths, urgency=jnp.zeros((n,), jnp.int32), status=jnp.full((n,), STATUS_OK, jnp.int32),
                       expansions=zero, solved=jnp.ones((), bool), remaining_conflicts=zero, search_conflicts=zero,
                       best_node=zero)


def scenarios():
    # a dense precomputed social-force crowd so the hold-at-goal rules meet humans
    return make_scenarios(11, 2, 4, "simple", "social_force", n_humans=(14, 16), capacity=16, steps=128,
                          min_dist=3.0, max_dist=6.0)


def main():
    sc = scenarios()
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    out = {}
    compiled = jax.jit(make_rollout(wobbly_plan, WORLD, "constant_velocity"))
    for i in range(2):
        one = jax.tree.map(lambda a: a[i], sc)
        r = compiled(keys[i], one)
        h, _ = rollout_host(one, wobbly_plan, keys[i], WORLD, "constant_velocity")
        for name, res in (("compiled", r), ("host", h)):
            out[f"{name}_positions_{i}"] = np.asarray(res.positions)
            out[f"{name}_arrival_step_{i}"] = np.asarray(res.arrival_step)
    path = Path(__file__).with_name("execution_golden.npz")
    np.savez_compressed(path, **out)
    print(f"wrote {path} with mrrd_jax from {mrrd_jax.__file__}")


if __name__ == "__main__":
    main()
