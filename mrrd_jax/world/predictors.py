"""Human motion predictors: the humans' next H positions from a crowd timeline.

Every predictor has the signature ``predict(crowd, t0, horizon) -> (positions, present)``
with crowd positions (M, T, 2), a current step t0 (may be traced) and a static horizon
H; it returns positions (R, H, 2) m and present (R, H) bool, where index 0 is the current
step t0 and R is M, or K * M for a predictor that gives K hypotheses per human (sample-major:
row s * M + i is hypothesis s of human i; the planner treats every row as a human to avoid).
Only information up to step t0 is used, except by the oracle `predict_perfect`.

Built in: "perfect" (the oracle), "constant_velocity", "learned" (the point prediction of the
bundled ETH/UCY predictor of :mod:`mrrd_jax.world.learned`), "learned_samples" (its 6
hypotheses per human as rows) and "learned_blend" (constant velocity plus half the learned
correction, the share that carried to unseen scenes); the weights are read on first use.

Rollouts look predictors up by name in ``PREDICTORS``; :func:`register_predictor` adds your own
(pure and jittable, same signature) and :func:`get_predictor` lists the registered names when a
name is unknown.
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


def predict_learned(crowd: Crowd, t0: jax.Array | int, horizon: int) -> tuple[jax.Array, jax.Array]:
    """The bundled learned predictor's point prediction (:func:`mrrd_jax.world.learned.predict_learned`)."""
    from mrrd_jax.world.learned import predict_learned as bundled

    return bundled(crowd, t0, horizon)


def predict_learned_samples(crowd: Crowd, t0: jax.Array | int, horizon: int) -> tuple[jax.Array, jax.Array]:
    """Its 6 hypotheses per human, rows (6 M, H, 2) (:func:`mrrd_jax.world.learned.predict_learned_samples`)."""
    from mrrd_jax.world.learned import predict_learned_samples as bundled

    return bundled(crowd, t0, horizon)


def predict_learned_blend(crowd: Crowd, t0: jax.Array | int, horizon: int) -> tuple[jax.Array, jax.Array]:
    """Constant velocity + ``BLEND_WEIGHT`` x (learned point - constant velocity), rows (M, H, 2)
    (:func:`mrrd_jax.world.learned.predict_learned_blend`, the weight in that module)."""
    from mrrd_jax.world.learned import predict_learned_blend as bundled

    return bundled(crowd, t0, horizon)


PREDICTORS: dict[str, Predictor] = {
    "perfect": predict_perfect,
    "constant_velocity": predict_constant_velocity,
    "learned": predict_learned,
    "learned_samples": predict_learned_samples,
    "learned_blend": predict_learned_blend,
}
BUILTIN = tuple(PREDICTORS)  # cannot be replaced ("perfect" also names the reactive crowd's exact forecast)


def get_predictor(name: str) -> Predictor:
    """The predictor registered as `name` (a built-in or one added with :func:`register_predictor`)."""
    try:
        return PREDICTORS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown predictor {name!r}; registered: {', '.join(sorted(PREDICTORS))} "
                         "(add one with mrrd_jax.world.predictors.register_predictor)") from None


def register_predictor(name: str, fn: Predictor, *, overwrite: bool = False, check: bool = True) -> Predictor:
    """Register ``fn`` as predictor ``name``: then ``predictor=name`` works in every rollout.

    ``fn(crowd, t0, horizon) -> (positions, present)`` must be pure and jittable: crowd a
    :class:`mrrd_jax.world.crowds.Crowd` (positions (M, T, 2) float32 m, present (M, T) bool, on
    the 0.1 s grid), t0 the current step (an int32 scalar, traced inside the compiled rollout),
    horizon H a static Python int; it returns positions (M, H, 2) float32 m and present (M, H)
    bool, index 0 being step t0. Use only steps <= t0 (anything later is the future; only the
    oracle "perfect" reads it). With a reactive crowd (``Scenario.reactive``) the crowd passed is
    the track recorded so far (steps after t0 hold the last position). A predictor may return
    K hypotheses per human as K * M rows, sample-major (see the module docstring).

    overwrite: replace an earlier registration of ``name`` (the built-ins cannot be replaced).
    check: trace ``fn`` once on a small crowd (``jax.eval_shape``: nothing runs) and refuse it
    when the output shapes or dtypes are wrong. Returns ``fn``. Rollouts compiled for a name are
    rebuilt after it is re-registered (their caches key on the function too).
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"register_predictor: name must be a non-empty str, got {name!r}")
    if not callable(fn):
        raise ValueError(f"register_predictor({name!r}): fn must be callable, got {type(fn).__name__}")
    if name in BUILTIN:
        raise ValueError(f"register_predictor: {name!r} is a built-in predictor and cannot be replaced; "
                         "register yours under another name")
    if name in PREDICTORS and not overwrite:
        raise ValueError(f"register_predictor: {name!r} is already registered; pass overwrite=True to replace it")
    if check:
        _check_predictor(name, fn)
    PREDICTORS[name] = fn
    return fn


def unregister_predictor(name: str) -> None:
    """Remove a predictor added with :func:`register_predictor` (the built-ins stay)."""
    if name in BUILTIN:
        raise ValueError(f"unregister_predictor: {name!r} is a built-in predictor")
    get_predictor(name)
    del PREDICTORS[name]


def _check_predictor(name: str, fn: Predictor, humans: int = 3, steps: int = 8, horizon: int = 4) -> None:
    crowd = Crowd(positions=jax.ShapeDtypeStruct((humans, steps, 2), jnp.float32),
                  present=jax.ShapeDtypeStruct((humans, steps), jnp.bool_))
    try:
        out = jax.eval_shape(lambda c, t: fn(c, t, horizon), crowd, jax.ShapeDtypeStruct((), jnp.int32))
    except Exception as exc:  # noqa: BLE001 - any failure to trace is the user's predictor's
        raise ValueError(f"register_predictor({name!r}): calling fn(crowd, t0, {horizon}) on a crowd of {humans} "
                         f"humans x {steps} steps with a traced t0 failed: {type(exc).__name__}: {exc}") from exc
    pair = isinstance(out, (tuple, list)) and len(out) == 2 and all(hasattr(o, "shape") for o in out)
    got = tuple((tuple(o.shape), o.dtype) for o in out) if pair else None
    rows = got[0][0][0] if got and len(got[0][0]) == 3 else 0
    want = (((rows, horizon, 2), jnp.float32), ((rows, horizon), jnp.bool_))
    if got is None or rows < humans or rows % humans or any(g[0] != w[0] or g[1] != w[1] for g, w in zip(got, want)):
        raise ValueError(f"register_predictor({name!r}): fn(crowd, t0, H) must return (positions (R, H, 2) float32, "
                         f"present (R, H) bool) with R = M or K * M; for M = {humans}, H = {horizon} it returned "
                         f"{got or type(out).__name__}")
