"""Reverse diffusion over a batch of independent rows (robots x urgencies).

:func:`denoise` runs the ancestral sampler with ``lax.scan`` over the kept steps of a
(possibly respaced) schedule. Each row draws its noise from its own key, so a row's sample
depends only on its key and its own inputs, never on which other rows share the batch.
An optional ``guide(x, k)`` returns a shift of the posterior mean (guidance, issue 3).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from mrrd_jax.diffusion import EpsFn, Schedule, apply_pins, reverse_step

# guide(x (B,H,2) normalised, k () int32 sampling-step index) -> mean shift (B,H,2)
GuideFn = Callable[[jax.Array, jax.Array], jax.Array]


def row_noise(keys: jax.Array, num_steps: int, horizon: int) -> tuple[jax.Array, jax.Array]:
    """Per-row initial noise (B, H, 2) and per-step noise (K, B, H, 2) from keys (B,)."""

    def one(key):
        k_init, k_steps = jax.random.split(key)
        return (
            jax.random.normal(k_init, (horizon, 2)),
            jax.random.normal(k_steps, (num_steps, horizon, 2)),
        )

    x_init, steps = jax.vmap(one)(keys)
    return x_init, jnp.swapaxes(steps, 0, 1)


def denoise(
    eps_fn: EpsFn,
    sched: Schedule,
    keys: jax.Array,
    pins: jax.Array,
    n_pins: jax.Array,
    goal: jax.Array,
    urgency: jax.Array,
    horizon: int,
    guide: GuideFn | None = None,
    clip: float = 0.0,
) -> jax.Array:
    """Sample normalised paths.

    keys: (B,) PRNG keys, one per row; pins: (B, P, 2) normalised pinned waypoints;
    n_pins: (B,) int32 pins used per row; goal: (B, 2) normalised; urgency: (B,) int32.
    Returns (B, H, 2) normalised paths (row b starts at pins[b, 0]).
    """
    b = keys.shape[0]
    x_init, noises = row_noise(keys, sched.num_steps, horizon)
    x = apply_pins(x_init, pins, n_pins)

    def body(x, inputs):
        k, noise = inputs
        t = jnp.full((b,), sched.timesteps[k], jnp.int32)
        eps = eps_fn(x, t, goal, urgency, n_pins)
        shift = guide(x, k) if guide is not None else 0.0
        return reverse_step(x, eps, sched, k, noise, pins, n_pins, shift, clip), None

    ks = jnp.arange(sched.num_steps - 1, -1, -1, dtype=jnp.int32)
    x, _ = jax.lax.scan(body, x, (ks, noises[::-1]))
    return x
