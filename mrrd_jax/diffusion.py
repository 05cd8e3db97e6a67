"""DDPM pieces as pure functions: noise schedule, forward noising, loss, one reverse step.

Conventions
-----------
Paths live in *normalised* units inside the diffusion: ``x = (path - start) / position_scale``,
so every path starts at the origin. Conditioning is by inpainting: the first ``n_pins``
waypoints are overwritten with their known values in the noisy input at every step, in
training and in sampling, and excluded from the loss. ``n_pins`` is per path: 1 pins the
start only; 2 also pins waypoint 1 = start + velocity * dt, which keeps the robot's velocity
continuous from one rolling-horizon segment to the next (the paper pins only the start). Training draws
``n_pins`` at random so one model serves both, and the model is told which (a flag in its
context), since a velocity of zero "known" differs from "unknown".

``n_pins`` = 3 (:data:`VELOCITY_IN_CONTEXT`, models with ``ModelConfig.velocity_context`` only)
pins the same two waypoints as 2 and also hands the velocity to the model's context vector
(:mod:`mrrd_jax.model`): a mode of its own, so one such model samples both ways.

Fixed-time models (``DiffusionConfig.pin_goal``) also pin the LAST waypoint, to the goal:
``end_pin`` (B, 2) normalised is written into waypoint H-1 of the noisy input at every step
(training and sampling) and that waypoint is excluded from the loss. Without ``end_pin``
every function behaves exactly as before (the rolling-horizon model leaves the end free).

Sampling may use fewer steps than training by *respacing* (Nichol & Dhariwal 2021): a subset
of the training steps is kept and the betas recomputed from the kept cumulative alphas, so a
model trained with S = 25 steps can be sampled with 10.

Two reverse updates share those kept steps (:func:`reverse_step`, ``solver=``): the ancestral DDPM
step (Ho et al. 2020) and the DDIM step (:func:`ddim_update`) (Song, Meng & Ermon 2021): x_{k-1} =
sqrt(ab_{k-1}) x0_hat + sqrt(1 - ab_{k-1} - sigma_k^2) eps_hat + sigma_k z with
sigma_k = eta sqrt((1 - ab_{k-1}) / (1 - ab_k)) sqrt(1 - ab_k / ab_{k-1}); eta = 0 is the
deterministic sampler, which keeps its quality at far fewer steps. Both use the same trained
model (no retraining): DDIM only changes how the kept steps are walked.
"""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mrrd_jax.config import SOLVERS, DiffusionConfig


VELOCITY_IN_CONTEXT = 3  # n_pins of a row whose pinned velocity the model also reads in its context


def pinned_waypoints(n_pins: jax.Array) -> jax.Array:
    """(...,) int: the leading waypoints a row's ``n_pins`` fixes (1 or 2; mode 3 pins 2)."""
    return jnp.minimum(jnp.asarray(n_pins), 2)


@struct.dataclass
class Schedule:
    """Per sampling-step coefficients; index k runs over the K kept steps (K = S unrespaced)."""

    timesteps: jax.Array  # (K,) int32, training step index fed to the model at sampling step k
    alphas_cumprod: jax.Array  # (K,) float32, cumulative product of (1 - beta) up to step k
    alphas_cumprod_prev: jax.Array  # (K,) float32, the same for step k - 1 (1.0 at k = 0)
    betas: jax.Array  # (K,) float32, beta_k of the (respaced) chain
    posterior_variance: jax.Array  # (K,) float32, variance of q(x_{k-1} | x_k, x_0)
    posterior_coef_x0: jax.Array  # (K,) float32, weight of x_0 in the posterior mean
    posterior_coef_xt: jax.Array  # (K,) float32, weight of x_k in the posterior mean

    @property
    def num_steps(self) -> int:
        return int(self.timesteps.shape[0])


def training_alphas_cumprod(cfg: DiffusionConfig) -> np.ndarray:
    """(S,) cumulative alphas of the training chain (float64 numpy)."""
    s = cfg.steps
    if s < 2:
        raise ValueError(f"diffusion.steps must be >= 2, got {s}")
    if cfg.schedule == "cosine":
        offset = 0.008
        f = lambda t: math.cos((t / s + offset) / (1 + offset) * math.pi / 2) ** 2
        betas = np.array([min(1 - f(i + 1) / f(i), 0.999) for i in range(s)], dtype=np.float64)
    elif cfg.schedule == "linear":
        betas = np.linspace(cfg.beta_start, cfg.beta_end, s, dtype=np.float64)
    else:
        raise ValueError(f"diffusion.schedule must be 'cosine' or 'linear', got {cfg.schedule!r}")
    return np.cumprod(1.0 - betas)


def make_schedule(cfg: DiffusionConfig, sample_steps: int | None = None) -> Schedule:
    """Build the training schedule, or a respaced one with ``sample_steps`` kept steps."""
    full = training_alphas_cumprod(cfg)
    s = cfg.steps
    if sample_steps is None or sample_steps == s:
        kept = np.arange(s)
    else:
        if not 1 <= sample_steps <= s:
            raise ValueError(f"sample_steps must be in [1, {s}], got {sample_steps}")
        if sample_steps == 1:
            kept = np.array([s - 1])  # one step must start from the noisiest step and land on x0
        else:
            kept = np.unique(np.round(np.linspace(0, s - 1, sample_steps)).astype(np.int64))
    ab = full[kept]
    ab_prev = np.concatenate([[1.0], ab[:-1]])
    betas = 1.0 - ab / ab_prev
    post_var = betas * (1.0 - ab_prev) / (1.0 - ab)
    coef_x0 = betas * np.sqrt(ab_prev) / (1.0 - ab)
    coef_xt = (1.0 - ab_prev) * np.sqrt(1.0 - betas) / (1.0 - ab)
    f32 = lambda a: jnp.asarray(a, jnp.float32)
    return Schedule(
        timesteps=jnp.asarray(kept, jnp.int32),
        alphas_cumprod=f32(ab),
        alphas_cumprod_prev=f32(ab_prev),
        betas=f32(betas),
        posterior_variance=f32(post_var),
        posterior_coef_x0=f32(coef_x0),
        posterior_coef_xt=f32(coef_xt),
    )


def apply_pins(x: jax.Array, pins: jax.Array, n_pins: jax.Array | int | None = None) -> jax.Array:
    """Overwrite the leading waypoints with known values.

    x: (..., H, 2); pins: (..., P, 2); n_pins: None (all P pinned) or (...,) int in [1, P],
    the number of leading pins that apply to each path (1: start only; 2: start and velocity).
    """
    p = pins.shape[-2]
    if n_pins is None:
        return x.at[..., :p, :].set(pins)
    idx = jnp.arange(p)
    use = idx < jnp.asarray(n_pins)[..., None]  # (..., P)
    head = jnp.where(use[..., None], pins, x[..., :p, :])
    return x.at[..., :p, :].set(head)


def apply_end_pin(x: jax.Array, end_pin: jax.Array | None) -> jax.Array:
    """Overwrite the last waypoint with a known value: x (..., H, 2), end_pin (..., 2) or None (no-op)."""
    if end_pin is None:
        return x
    return x.at[..., -1, :].set(jnp.broadcast_to(end_pin, x[..., -1, :].shape))


def q_sample(x0: jax.Array, k: jax.Array, noise: jax.Array, sched: Schedule) -> jax.Array:
    """Forward noising: x0 (B, H, 2), k (B,) step indices, noise like x0."""
    ab = sched.alphas_cumprod[k][:, None, None]
    return jnp.sqrt(ab) * x0 + jnp.sqrt(1.0 - ab) * noise


# eps_fn(x_t (B,H,2), t (B,) model step index, goal (B,2), urgency (B,), n_pins (B,)) -> eps (B,H,2)
EpsFn = Callable[[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array], jax.Array]


def diffusion_loss(
    eps_fn: EpsFn,
    key: jax.Array,
    x0: jax.Array,
    goal: jax.Array,
    urgency: jax.Array,
    n_pins: jax.Array,
    sched: Schedule,
    max_pins: int,
    pin_end: bool = False,
    early_weight: float = 0.0,
    early_span: int = 4,
) -> jax.Array:
    """Epsilon-prediction MSE over the non-pinned waypoints (scalar).

    x0: (B, H, 2) clean normalised paths; goal: (B, 2) normalised; urgency: (B,) int32;
    n_pins: (B,) int32 in [1, max_pins], how many leading waypoints are given to the model (or
    :data:`VELOCITY_IN_CONTEXT`: 2 pinned, the velocity in the context too).
    ``eps_fn`` receives ``n_pins`` too (it tells the model whether the velocity is known).
    pin_end (static): also pin the last waypoint to its clean value x0[:, -1] (fixed-time
    models, whose training windows end at their goal) and leave it out of the loss.
    early_weight, early_span (static): the first free waypoint of each path weighs
    1 + early_weight in the mean, falling linearly to 1 at ``early_span`` waypoints after it
    (``DiffusionConfig.early_loss_weight``); 0 gives the plain mean.
    """
    k_step, k_noise = jax.random.split(key)
    b, h, _ = x0.shape
    k = jax.random.randint(k_step, (b,), 0, sched.num_steps)
    noise = jax.random.normal(k_noise, x0.shape, x0.dtype)
    x_t = apply_pins(q_sample(x0, k, noise, sched), x0[:, :max_pins], n_pins)
    x_t = apply_end_pin(x_t, x0[:, -1] if pin_end else None)
    eps = eps_fn(x_t, sched.timesteps[k], goal, urgency, n_pins)
    fixed = pinned_waypoints(n_pins)  # (B,)
    free = jnp.arange(h)[None, :] >= fixed[:, None]  # (B, H)
    if pin_end:
        free = free & (jnp.arange(h)[None, :] < h - 1)
    weight = free.astype(x0.dtype)  # (B, H)
    if early_weight > 0.0:
        after_pins = (jnp.arange(h)[None, :] - fixed[:, None]).astype(x0.dtype)  # (B, H), 0 at the first free
        weight = weight * (1.0 + early_weight * jnp.clip(1.0 - after_pins / early_span, 0.0, 1.0))
    weight = weight[..., None]  # (B, H, 1)
    return jnp.sum(weight * (eps - noise) ** 2) / (2.0 * jnp.sum(weight))


def predict_x0(x_t: jax.Array, eps: jax.Array, sched: Schedule, k: jax.Array) -> jax.Array:
    ab = sched.alphas_cumprod[k]
    return (x_t - jnp.sqrt(1.0 - ab) * eps) / jnp.sqrt(ab)


def posterior_mean_variance(
    x_t: jax.Array, eps: jax.Array, sched: Schedule, k: jax.Array, clip: float = 0.0
) -> tuple[jax.Array, jax.Array]:
    """Mean (like x_t) and scalar variance of p(x_{k-1} | x_k) for the scalar step index k."""
    x0 = predict_x0(x_t, eps, sched, k)
    if clip > 0:
        x0 = jnp.clip(x0, -clip, clip)
    mean = sched.posterior_coef_x0[k] * x0 + sched.posterior_coef_xt[k] * x_t
    return mean, sched.posterior_variance[k]


def reverse_step(
    x_t: jax.Array,
    eps: jax.Array,
    sched: Schedule,
    k: jax.Array,
    noise: jax.Array,
    pins: jax.Array,
    n_pins: jax.Array | None = None,
    mean_shift: jax.Array | float = 0.0,
    clip: float = 0.0,
    end_pin: jax.Array | None = None,
    solver: str = "ddpm",
    eta: float = 0.0,
) -> jax.Array:
    """One reverse step x_k -> x_{k-1}, with an optional guidance shift of the mean.

    solver "ddpm": the ancestral step; ``noise`` (like x_t) is scaled by the posterior std and
    dropped at k == 0. solver "ddim": :func:`ddim_update` with ``eta``.
    ``mean_shift`` is added to the mean (DDIM: to the deterministic part) before the noise
    (guidance: -eta * var * grad J). ``end_pin`` (B, 2) normalised, or None: the value the last
    waypoint is pinned to (fixed-time models); None leaves it free.
    """
    if solver == "ddim":
        x = ddim_update(x_t, eps, sched, k, noise, clip, eta) + mean_shift
    elif solver == "ddpm":
        mean, var = posterior_mean_variance(x_t, eps, sched, k, clip)
        std = jnp.where(k > 0, jnp.sqrt(var), 0.0)
        x = mean + mean_shift + std * noise
    else:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    return apply_end_pin(apply_pins(x, pins, n_pins), end_pin)


def ddim_update(x_t: jax.Array, eps: jax.Array, sched: Schedule, k: jax.Array, noise: jax.Array,
                clip: float = 0.0, eta: float = 0.0) -> jax.Array:
    """The DDIM x_{k-1} of the module docstring (no pins, no guidance shift), like x_t.

    eta: 0 deterministic (``noise`` unused), 1 the DDPM variance. With ``clip`` the noise
    estimate is recomputed from the clipped x0 so both terms stay consistent.
    """
    ab, ab_prev = sched.alphas_cumprod[k], sched.alphas_cumprod_prev[k]
    x0 = predict_x0(x_t, eps, sched, k)
    if clip > 0:
        x0 = jnp.clip(x0, -clip, clip)
        eps = (x_t - jnp.sqrt(ab) * x0) / jnp.sqrt(1.0 - ab)
    sigma = eta * jnp.sqrt((1.0 - ab_prev) / (1.0 - ab)) * jnp.sqrt(jnp.maximum(1.0 - ab / ab_prev, 0.0))
    x = jnp.sqrt(ab_prev) * x0 + jnp.sqrt(jnp.maximum(1.0 - ab_prev - sigma**2, 0.0)) * eps
    if eta > 0:
        x = x + jnp.where(k > 0, sigma, 0.0) * noise
    return x
