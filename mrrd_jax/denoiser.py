"""A generic guided denoiser: reverse diffusion with pins, a guide built from a cost, smoothing.

Nothing here knows about robots, humans or the search. The two planners of the project build
on it with their own cost and pins:

* the MRRD robot sampler (:mod:`mrrd_jax.sampler`): start and velocity pinned, rolling horizon;
* the fixed-time CoBL-style baseline (:mod:`mrrd_jax.baselines.cobl`): start and goal pinned.

Pieces (all pure, jittable, batched over B independent rows):

* :func:`denoise` -- the ancestral sampler (``lax.scan`` over the kept steps of a possibly
  respaced schedule); every row draws its noise from its own key, so a row's sample depends
  only on its key and inputs, never on which other rows share the batch. Leading pins are
  re-applied after every step, and optionally the last waypoint (fixed-time models).
* :func:`make_guidance` -- from the gradient of a cost in metres, a ``guide(x, k)`` that moves
  the posterior mean *down* the per-waypoint clipped gradient for the last fraction of the
  steps, and a ``finish(x)`` of gradient-only steps on the finished sample.
* smoothers -- the Whittaker (second-difference) smoother with the leading pins kept
  (:func:`pinned_smoother`) or both ends kept (:func:`end_pinned_smoother`).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from mrrd_jax.diffusion import EpsFn, Schedule, apply_end_pin, apply_pins, reverse_step

# guide(x (B,H,2) normalised, k () int32 sampling-step index) -> mean shift (B,H,2)
GuideFn = Callable[[jax.Array, jax.Array], jax.Array]
# grad_fn(x (B,H,2) normalised) -> dJ/dx (B,H,2), the cost's gradient in normalised units
GradFn = Callable[[jax.Array], jax.Array]
# smoother(x (B,H,2)) -> (B,H,2), pinned waypoints kept exactly
SmoothFn = Callable[[jax.Array], jax.Array]


def row_noise(keys: jax.Array, num_steps: int, horizon: int) -> tuple[jax.Array, jax.Array]:
    """Per-row initial noise (B, H, 2) and per-step noise (S, B, H, 2) from keys (B,)."""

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
    end_pin: jax.Array | None = None,
    solver: str = "ddpm",
    eta: float = 0.0,
) -> jax.Array:
    """Sample normalised paths by reverse diffusion (ancestral DDPM or DDIM steps).

    keys: (B,) PRNG keys, one per row; pins: (B, P, 2) normalised leading waypoints;
    n_pins: (B,) int32 pins used per row; goal: (B, 2) normalised; urgency: (B,) int32;
    guide: optional mean shift (see :func:`make_guidance`); clip: clip of the predicted x0
    (0: none); end_pin: (B, 2) normalised value of the last waypoint, or None (free);
    solver: "ddpm" or "ddim" (with ``eta``), see :func:`mrrd_jax.diffusion.reverse_step`.
    Returns (B, H, 2) normalised paths (row b starts at pins[b, 0]).
    """
    b = keys.shape[0]
    x_init, noises = row_noise(keys, sched.num_steps, horizon)
    x = apply_end_pin(apply_pins(x_init, pins, n_pins), end_pin)

    def body(x, inputs):
        k, noise = inputs
        t = jnp.full((b,), sched.timesteps[k], jnp.int32)
        eps = eps_fn(x, t, goal, urgency, n_pins)
        shift = guide(x, k) if guide is not None else 0.0
        return reverse_step(x, eps, sched, k, noise, pins, n_pins, shift, clip, end_pin=end_pin, solver=solver,
                            eta=eta), None

    ks = jnp.arange(sched.num_steps - 1, -1, -1, dtype=jnp.int32)
    x, _ = jax.lax.scan(body, x, (ks, noises[::-1]))
    return x


# ----------------------------------------------------------------------------------------------
# Guidance
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GuidanceSettings:
    """How a cost steers the denoising (read from a planner's config by :meth:`of`)."""

    guidance_step: float  # m, largest move of one waypoint per inner gradient step (per-waypoint clip)
    guidance_inner_steps: int  # gradient steps per guided denoising step
    guide_fraction: float  # guide only the last fraction of the denoising steps
    final_guidance_steps: int  # gradient-only steps on the finished sample (no model call)
    scale_by_variance: bool = False  # multiply the step by the posterior variance (the paper's Eq. 2)

    @classmethod
    def of(cls, cfg) -> "GuidanceSettings":
        """The guidance fields of any config that has them (SamplerConfig, CoblConfig)."""
        return cls(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cls) if hasattr(cfg, f.name)})


def clip_per_waypoint(g: jax.Array, max_norm: float = 1.0) -> jax.Array:
    """(..., H, 2) gradient with every waypoint's vector clipped to norm ``max_norm``."""
    n = jnp.sqrt(jnp.sum(g * g, axis=-1, keepdims=True) + 1e-12)
    return g * jnp.minimum(1.0, max_norm / n)


def make_guidance(grad_fn: GradFn, movable, scale: float, sched: Schedule,
                  settings: GuidanceSettings) -> tuple[GuideFn, Callable[[jax.Array], jax.Array]]:
    """``(guide(x, k), finish(x))`` from the gradient of a cost.

    grad_fn: dJ/dx of the cost of normalised paths (B, H, 2) (J evaluated at the path in
    metres, ``start + scale * x``); movable: (1, H, 1) float, 1 where a waypoint may move (0 on
    pins); scale: m per normalised unit. One inner step moves every waypoint by
    ``-step * clip_per_waypoint(dJ/dp)`` metres, dJ/dp = dJ/dx / scale the gradient in metres,
    so ``settings.guidance_step`` is the largest move of a waypoint in metres. ``guide`` shifts
    the posterior mean for the last ``guide_fraction`` of the steps (0 before); ``finish`` runs
    ``final_guidance_steps`` gradient steps on the finished sample.
    """
    n_guided = int(np.ceil(sched.num_steps * settings.guide_fraction))

    def descend(x, step_m):
        def one(_, x):
            move_world = -step_m * clip_per_waypoint(grad_fn(x) / scale)
            return x + movable * move_world / scale

        return jax.lax.fori_loop(0, settings.guidance_inner_steps, one, x)

    def guide(x, k):
        def shift(x):
            step_m = settings.guidance_step
            if settings.scale_by_variance:
                step_m = step_m * sched.posterior_variance[k] * scale**2
            return descend(x, step_m) - x

        return jax.lax.cond(k < n_guided, shift, jnp.zeros_like, x)

    def finish(x):
        if settings.final_guidance_steps <= 0:
            return x
        return jax.lax.fori_loop(0, settings.final_guidance_steps, lambda _, x: descend(x, settings.guidance_step), x)

    return guide, finish


def movable_mask(horizon: int, pinned_start: int, pinned_end: bool = False) -> np.ndarray:
    """(1, H, 1) float32: 1 where guidance may move a waypoint, 0 on the pinned ones."""
    movable = (np.arange(horizon) >= pinned_start).astype(np.float32)
    if pinned_end:
        movable[-1] = 0.0
    return movable[None, :, None]


# ----------------------------------------------------------------------------------------------
# Smoothing
# ----------------------------------------------------------------------------------------------


def second_differences(horizon: int) -> np.ndarray:
    """(H - 2, H) float64 matrix D2 with (D2 x)_i = x_i - 2 x_{i+1} + x_{i+2}."""
    d2 = np.zeros((horizon - 2, horizon))
    for i in range(horizon - 2):
        d2[i, i : i + 3] = (1.0, -2.0, 1.0)
    return d2


def smoothing_matrices(horizon: int, pinned: int, lam: float, start_boost: float = 0.0,
                       start_decay: float = 3.0, prior_weights: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Whittaker smoother with the first ``pinned`` waypoints fixed.

    Minimises |x_F - y_F|^2 + lam sum_i w_i (D2 x)_i^2 over the free waypoints F (D2: second
    differences over the whole path, pinned values included), so x_F = A y_F + B x_P, with
    w_i = 1 + start_boost * exp(-i / start_decay): the rows next to the pinned start weigh
    more (measured and not adopted by default, see SamplerConfig.smoothing_start_boost).
    Constants and straight lines pass unchanged (D2 annihilates them), so it commutes with the
    start-offset/scale map. Returns A (F, F) and B (F, P) as float32.

    prior_weights: (H,) data weights c_t >= 0 of a prior path p (the warm start): the objective
    gains sum_t c_t |x_t - p_t|^2, so x_F = A (y_F + c_F p_F) + B x_P (:func:`prior_smoother`);
    the weights of the pinned waypoints are ignored.
    """
    d2 = second_differences(horizon)
    w = 1.0 + start_boost * np.exp(-np.arange(horizon - 2) / max(start_decay, 1e-6))
    dp, df = d2[:, :pinned], d2[:, pinned:]
    c = np.zeros(horizon - pinned) if prior_weights is None else np.asarray(prior_weights, np.float64)[pinned:]
    a = np.linalg.inv(np.eye(horizon - pinned) + np.diag(c) + lam * df.T @ (w[:, None] * df))
    b = -lam * a @ df.T @ (w[:, None] * dp)
    return a.astype(np.float32), b.astype(np.float32)


def smooth_paths(x: jax.Array, a: np.ndarray, b: np.ndarray) -> jax.Array:
    """x (R, H, 2) -> smoothed copy; the leading P = b.shape[1] waypoints are kept exactly."""
    p = b.shape[1]
    free = jnp.einsum("ij,rjd->rid", a, x[:, p:]) + jnp.einsum("ij,rjd->rid", b, x[:, :p])
    return jnp.concatenate([x[:, :p], free], axis=1)


def pinned_smoother(horizon: int, pinned: int, lam: float, start_boost: float = 0.0,
                    start_decay: float = 3.0) -> SmoothFn:
    """Smoother of (R, H, 2) paths keeping the leading ``pinned`` waypoints (see :func:`smoothing_matrices`)."""
    a, b = smoothing_matrices(horizon, pinned, lam, start_boost, start_decay)
    return lambda x: smooth_paths(x, a, b)


def warm_start_weights(horizon: int, pinned: int, weight: float, decay: float, known: int) -> np.ndarray:
    """(H,) float64 data weights of the warm start: ``weight * exp(-(t - pinned) / decay)`` on the free
    waypoints t < ``known`` (the previous plan's unexecuted remainder), 0 on the pins and past it."""
    t = np.arange(horizon)
    c = weight * np.exp(-(t - pinned) / max(decay, 1e-6))
    return np.where((t >= pinned) & (t < known), c, 0.0)


def prior_smoother(horizon: int, pinned: int, lam: float, start_boost: float, start_decay: float,
                   prior_weights: np.ndarray) -> Callable[[jax.Array, jax.Array, jax.Array], jax.Array]:
    """``smooth(x (R, H, 2), prior (R, H, 2), use (R,) bool)``: the pinned smoother, with the rows where
    ``use`` also pulled toward ``prior`` with the data weights ``prior_weights`` (H,) (see
    :func:`smoothing_matrices`); the other rows get exactly :func:`pinned_smoother`'s result. Soft
    inpainting of a prior path (the previous plan's rest): the first free waypoints follow it, later
    ones the new sample.
    """
    a0, b0 = smoothing_matrices(horizon, pinned, lam, start_boost, start_decay)
    a1, b1 = smoothing_matrices(horizon, pinned, lam, start_boost, start_decay, prior_weights)
    c = jnp.asarray(np.asarray(prior_weights, np.float32)[pinned:])[None, :, None]  # (1, F, 1)

    def smooth(x, prior, use):
        cold = smooth_paths(x, a0, b0)
        pulled = smooth_paths(x.at[:, pinned:].add(c * prior[:, pinned:]), a1, b1)  # y_F + c_F p_F
        return jnp.where(use[:, None, None], pulled, cold)

    return smooth


def end_pinned_matrix(horizon: int, lam: float) -> np.ndarray:
    """(H, H) float32 matrix S with S @ y the Whittaker-smoothed path keeping waypoints 0 and H-1.

    Minimises |x_F - y_F|^2 + lam |D2 x|^2 over the free waypoints F = 1..H-2 (D2: second
    differences over the whole path). Straight lines pass unchanged.
    """
    d2 = second_differences(horizon)
    free = np.arange(1, horizon - 1)
    ends = np.array([0, horizon - 1])
    df, de = d2[:, free], d2[:, ends]
    a = np.linalg.inv(np.eye(free.size) + lam * df.T @ df)
    s = np.zeros((horizon, horizon))
    s[0, 0] = s[-1, -1] = 1.0
    s[np.ix_(free, free)] = a
    s[np.ix_(free, ends)] = -lam * a @ df.T @ de
    return s.astype(np.float32)


def end_pinned_smoother(horizon: int, lam: float) -> SmoothFn:
    """Smoother of (B, H, 2) paths keeping both ends (see :func:`end_pinned_matrix`)."""
    s = end_pinned_matrix(horizon, lam)
    return lambda x: jnp.einsum("ij,bjd->bid", s, x)


def guided_sample(eps_fn: EpsFn, sched: Schedule, keys: jax.Array, *, pins, n_pins, goal, urgency, horizon: int,
                  guidance: tuple[GuideFn, Callable] | None = None, smoother: SmoothFn | None = None,
                  clip: float = 0.0, end_pin: jax.Array | None = None, solver: str = "ddpm",
                  eta: float = 0.0) -> jax.Array:
    """Denoise (guided during the last steps), finish the guidance, smooth: (B, H, 2) normalised.

    guidance: ``make_guidance(...)`` or None (unguided); smoother: a SmoothFn or None;
    solver, eta: see :func:`denoise`. The smoothed sample is what a planner checks and executes.
    """
    guide, finish = guidance if guidance is not None else (None, None)
    x = denoise(eps_fn, sched, keys, pins, n_pins, goal, urgency, horizon, guide=guide, clip=clip, end_pin=end_pin,
                solver=solver, eta=eta)
    if finish is not None:
        x = finish(x)
    if smoother is not None:
        x = smoother(x)
    return x


__all__ = [
    "GuidanceSettings", "GuideFn", "clip_per_waypoint", "denoise", "end_pinned_matrix", "end_pinned_smoother",
    "guided_sample", "make_guidance", "movable_mask", "pinned_smoother", "prior_smoother", "row_noise",
    "second_differences", "smooth_paths", "smoothing_matrices", "warm_start_weights",
]
