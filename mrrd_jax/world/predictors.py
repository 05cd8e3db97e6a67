"""Human motion predictors: the humans' next H positions from a crowd timeline.

Every predictor has the signature ``predict(crowd, t0, horizon) -> (positions, present)``
with crowd positions (M, T, 2), a current step t0 (may be traced) and a static horizon
H; it returns positions (M, H, 2) m and present (M, H) bool, where index 0 is the current
step t0. Only information up to step t0 is used, except by the oracle `predict_perfect`.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from mrrd_jax.config import WorldConfig
from mrrd_jax.world.crowds import Crowd

Predictor = Callable[[Crowd, jax.Array, int], tuple[jax.Array, jax.Array]]


def _check_horizon(horizon: int) -> None:
    if not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"predictor: horizon must be a positive int, got {horizon!r}")


def _current_step(crowd: Crowd, t0) -> jax.Array:
    """t0 as int32, clipped explicitly to [0, T - 1]."""
    return jnp.clip(jnp.asarray(t0, jnp.int32), 0, crowd.present.shape[-1] - 1)


def predict_perfect(crowd: Crowd, t0: jax.Array | int, horizon: int) -> tuple[jax.Array, jax.Array]:
    """The replay's own steps t0, ..., t0 + H - 1 (oracle prediction).

    t0 is clipped to [0, T - 1]. Steps past the end of the timeline are reported absent
    (present False, position held at the last step) rather than clamped.

    Returns:
      positions (M, H, 2) m, present (M, H) bool.
    """
    _check_horizon(horizon)
    steps = crowd.present.shape[-1]
    t = _current_step(crowd, t0) + jnp.arange(horizon)
    inside = t < steps
    idx = jnp.minimum(t, steps - 1)
    positions = jnp.take(crowd.positions, idx, axis=-2)
    present = jnp.take(crowd.present, idx, axis=-1) & inside
    return positions, present


def observed_now(crowd: Crowd, t0, dt: float = WorldConfig.dt) -> tuple[jax.Array, jax.Array, jax.Array]:
    """What is known of every human at step t0 (clipped to [0, T - 1]) from the steps up to it.

    Returns positions (M, 2) m, velocities (M, 2) m/s and present (M,) bool. The velocity is the
    difference of steps t0 - 1 and t0 over dt when the human is present at both, else 0; at
    t0 = 0 the timeline has no past, so steps 0 and 1 stand in for it (see
    :func:`predict_constant_velocity`).
    """
    t = _current_step(crowd, t0)
    last = crowd.present.shape[-1] - 1
    # the two steps the velocity is measured between: (t - 1, t), or (0, 1) at t = 0
    early = jnp.where(t > 0, t - 1, 0)
    late = jnp.where(t > 0, t, jnp.minimum(1, last))
    p_now = jnp.take(crowd.positions, t, axis=-2)  # (M, 2)
    here = jnp.take(crowd.present, t, axis=-1)  # (M,)
    p_early = jnp.take(crowd.positions, early, axis=-2)
    p_late = jnp.take(crowd.positions, late, axis=-2)
    moving = here & jnp.take(crowd.present, early, axis=-1) & jnp.take(crowd.present, late, axis=-1) & (late > early)
    velocity = jnp.where(moving[..., None], (p_late - p_early) / dt, 0.0)  # m/s
    return p_now, velocity, here


def predict_constant_velocity(
    crowd: Crowd, t0: jax.Array | int, horizon: int, dt: float = WorldConfig.dt
) -> tuple[jax.Array, jax.Array]:
    """Straight-line extrapolation at the velocity between steps t0 - 1 and t0.

    A human present at t0 stays present for the whole prediction; one present at t0 but
    not at t0 - 1 gets zero velocity. Humans absent at t0 are absent throughout. t0 is
    clipped to [0, T - 1]. At t0 = 0 the timeline has no past, so the velocity is the
    difference of steps 0 and 1 instead: it stands in for the sensor history a deployed robot
    has before its first plan (with zero velocity there, every human looked static for the
    first 3.2 s and walked into the robots: R-H 0.56 instead of 0.10-0.20 on 6 robots).

    Returns:
      positions (M, H, 2) m, present (M, H) bool.
    """
    _check_horizon(horizon)
    p_now, velocity, here = observed_now(crowd, t0, dt)
    times = dt * jnp.arange(horizon, dtype=p_now.dtype)  # s
    positions = p_now[..., None, :] + times[:, None] * velocity[..., None, :]
    present = jnp.broadcast_to(here[..., None], here.shape + (horizon,))
    return positions, present


PREDICTORS: dict[str, Predictor] = {
    "perfect": predict_perfect,
    "constant_velocity": predict_constant_velocity,
}


def get_predictor(name: str) -> Predictor:
    """The predictor called `name` (one of PREDICTORS)."""
    try:
        return PREDICTORS[name]
    except KeyError:
        raise ValueError(f"unknown predictor {name!r}; choose one of {sorted(PREDICTORS)}") from None
