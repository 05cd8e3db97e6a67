"""Temporal U-net (Flax NNX) that predicts the noise added to a normalised path segment.

Inputs, all batched on a leading axis B:

- ``x``: (B, H, 2) noisy path, offsets from the start divided by ``ModelConfig.position_scale``;
- ``t``: (B,) int32 diffusion step index in [0, S);
- ``goal``: (B, 2) goal offset from the start divided by ``ModelConfig.goal_scale``;
- ``urgency``: (B,) int32 urgency in waypoints, clamped to [u_min, u_max) by
  :func:`urgency_index` before the table lookup (never indexed out of range);
- ``n_pins``: (B,) int32, 1 if only the start is pinned, 2 if waypoint 1 (the velocity) is too,
  3 (velocity-context models) if it is and the context reads it as well.

A context vector (step embedding + goal MLP + urgency embedding, merged by a context MLP) is
injected into every residual block by FiLM (per-channel scale and shift).

With ``ModelConfig.velocity_context`` the goal MLP also reads the pinned velocity, as the
displacement of the (always pinned, so clean) waypoints 0 -> 1 of ``x`` times
``velocity_context_gain``, and a flag, where ``n_pins`` is 3 (``diffusion.VELOCITY_IN_CONTEXT``;
zeros otherwise: with 2 the velocity is pinned but left out of the context, as in a model
without the option, so one model samples both ways). Inpainting alone hands the model the
velocity as a 0.025-per-m/s offset of one waypoint, invisible under the noise of the early
denoising steps, so the sample's shape is set before its heading is known and the first free
waypoint then snaps to it (issue 14's join); the context carries it at every step.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mrrd_jax.config import ModelConfig
from mrrd_jax.diffusion import VELOCITY_IN_CONTEXT


def mish(x: jax.Array) -> jax.Array:
    """Mish, x * tanh(softplus(x)), in the one-exponential form.

    tanh(log(1 + e^x)) = n / (n + 2) with n = e^x (e^x + 2); same function to float32
    precision, about 3.5x faster on CPU than the textbook form (measured), which matters
    because the U-net is small and elementwise-bound.
    """
    e = jnp.exp(jnp.minimum(x, 20.0))
    n = e * (e + 2.0)
    return jnp.where(x > 20.0, x, x * n / (n + 2.0))


def sinusoidal_embedding(t: jax.Array, dim: int) -> jax.Array:
    """(B,) step indices -> (B, dim) sinusoidal features."""
    half = dim // 2
    freqs = jnp.exp(-math.log(10000.0) * jnp.arange(half, dtype=jnp.float32) / max(half - 1, 1))
    angles = t.astype(jnp.float32)[:, None] * freqs[None, :]
    return jnp.concatenate([jnp.sin(angles), jnp.cos(angles)], axis=-1)


def urgency_index(urgency: jax.Array, cfg: ModelConfig) -> jax.Array:
    """Clamp urgencies (waypoints) to the trained range and turn them into table rows.

    JAX would clamp an out-of-range gather silently; the clamp here is explicit so the
    behaviour is documented: u < u_min plans as u_min (fastest trained), u >= u_max as u_max - 1.
    """
    u = jnp.clip(jnp.asarray(urgency, jnp.int32), cfg.u_min, cfg.u_max - 1)
    return u - cfg.u_min


class GroupNorm(nnx.GroupNorm):
    """``nnx.GroupNorm`` over (B, ..., C) with the same parameters and outputs, computed faster.

    The library layer reshapes to (B, ..., G, C/G) and reduces over the path and the group's
    channels at once, then repeats the statistics back per channel: on CPU that is about 45 %
    of the U-net forward. Here the per-channel sums over the path axes come first (one fused
    reduction over x and x^2), channels are pooled into groups by a tiny one-hot matmul
    (C, G), and the normalisation with its scale and bias is folded into one per-(row, channel)
    multiply-add. Same statistics (mean and the clipped E[x^2] - E[x]^2 variance, epsilon
    inside the square root), so the outputs agree with the library layer to float32 rounding
    (tests/test_model.py); no retraining, and checkpoints load unchanged (same parameter tree).
    Masks and cross-device statistics of the library layer are not supported.
    """

    def __call__(self, x: jax.Array, *, mask: jax.Array | None = None) -> jax.Array:
        if mask is not None or self.axis_name is not None or self.reduction_axes is not None:
            raise NotImplementedError("mrrd_jax.model.GroupNorm supports neither masks, axis names nor "
                                      "custom reduction axes (use flax.nnx.GroupNorm)")
        channels, groups = x.shape[-1], self.num_groups
        members = np.repeat(np.eye(groups, dtype=np.float32), channels // groups, axis=0)  # (C, G) one-hot
        path_axes = tuple(range(1, x.ndim - 1))
        count = math.prod(x.shape[1:-1]) * (channels // groups)  # values per (row, group)
        mean = jnp.sum(x, axis=path_axes) @ members / count  # (B, G)
        mean_sq = jnp.sum(x * x, axis=path_axes) @ members / count  # (B, G)
        inv_std = jax.lax.rsqrt(jnp.maximum(0.0, mean_sq - mean * mean) + self.epsilon)  # (B, G)
        scale = self.scale[...] if self.scale is not None else 1.0
        bias = self.bias[...] if self.bias is not None else 0.0
        mul = (inv_std @ members.T) * scale  # (B, C)
        add = bias - (mean @ members.T) * mul  # (B, C)
        shape = (x.shape[0],) + (1,) * len(path_axes) + (channels,)
        return x * mul.reshape(shape) + add.reshape(shape)


class MLP2(nnx.Module):
    """Linear -> Mish -> Linear."""

    def __init__(self, d_in: int, d_hidden: int, d_out: int, *, rngs: nnx.Rngs):
        self.l1 = nnx.Linear(d_in, d_hidden, rngs=rngs)
        self.l2 = nnx.Linear(d_hidden, d_out, rngs=rngs)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.l2(mish(self.l1(x)))


class ResidualBlock(nnx.Module):
    """Two (conv, GroupNorm, Mish) layers with FiLM from the context and a residual path."""

    def __init__(self, c_in: int, c_out: int, cfg: ModelConfig, *, rngs: nnx.Rngs):
        k = cfg.kernel_size
        self.conv1 = nnx.Conv(c_in, c_out, kernel_size=(k,), padding="SAME", rngs=rngs)
        self.norm1 = GroupNorm(c_out, num_groups=cfg.groups, rngs=rngs)
        self.film = nnx.Linear(cfg.context_dim, 2 * c_out, rngs=rngs)
        self.conv2 = nnx.Conv(c_out, c_out, kernel_size=(k,), padding="SAME", rngs=rngs)
        self.norm2 = GroupNorm(c_out, num_groups=cfg.groups, rngs=rngs)
        self.skip = (
            nnx.Conv(c_in, c_out, kernel_size=(1,), rngs=rngs) if c_in != c_out else None
        )

    def __call__(self, x: jax.Array, ctx: jax.Array) -> jax.Array:
        h = mish(self.norm1(self.conv1(x)))
        scale, shift = jnp.split(self.film(mish(ctx)), 2, axis=-1)
        h = h * (1.0 + scale[:, None, :]) + shift[:, None, :]
        h = mish(self.norm2(self.conv2(h)))
        return h + (self.skip(x) if self.skip is not None else x)


class TemporalUNet(nnx.Module):
    """Noise predictor epsilon_theta(x_t, t, goal, urgency) over (B, H, 2) paths."""

    def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs):
        levels = len(cfg.channel_mults)
        if cfg.horizon % (2 ** (levels - 1)) != 0:
            raise ValueError(
                f"model.horizon={cfg.horizon} must be divisible by 2**(levels-1)={2 ** (levels - 1)}"
            )
        self.cfg = cfg
        d = cfg.context_dim
        self.step_dim = 32
        self.step_mlp = MLP2(self.step_dim, d, d, rngs=rngs)
        # goal (2) + velocity-known flag (1) [+ the pinned velocity (2) and its in-context flag (1)]
        self.goal_mlp = MLP2(6 if cfg.velocity_context else 3, d, d, rngs=rngs)
        self.urgency_table = nnx.Embed(cfg.num_urgencies, d, rngs=rngs)
        self.context = MLP2(3 * d, d, d, rngs=rngs)

        chans = [cfg.base_channels * m for m in cfg.channel_mults]
        self.inp = nnx.Conv(2, chans[0], kernel_size=(cfg.kernel_size,), padding="SAME", rngs=rngs)
        down, downsample = [], []
        c_prev = chans[0]
        for i, c in enumerate(chans):
            down.append(
                nnx.List([ResidualBlock(c_prev, c, cfg, rngs=rngs), ResidualBlock(c, c, cfg, rngs=rngs)])
            )
            c_prev = c
            if i < levels - 1:
                downsample.append(nnx.Conv(c, c, kernel_size=(3,), strides=(2,), padding="SAME", rngs=rngs))
        self.down = nnx.List(down)
        self.downsample = nnx.List(downsample)
        self.mid = nnx.List([ResidualBlock(c_prev, c_prev, cfg, rngs=rngs), ResidualBlock(c_prev, c_prev, cfg, rngs=rngs)])
        up, upsample = [], []
        for i in reversed(range(levels)):
            c = chans[i]
            up.append(
                nnx.List([ResidualBlock(c_prev + c, c, cfg, rngs=rngs), ResidualBlock(c, c, cfg, rngs=rngs)])
            )
            c_prev = c
            if i > 0:
                upsample.append(
                    nnx.ConvTranspose(c, chans[i - 1], kernel_size=(4,), strides=(2,), padding="SAME", rngs=rngs)
                )
                c_prev = chans[i - 1]
        self.up = nnx.List(up)
        self.upsample = nnx.List(upsample)
        self.out_block = ResidualBlock(c_prev, chans[0], cfg, rngs=rngs)
        self.out = nnx.Conv(chans[0], 2, kernel_size=(1,), rngs=rngs, kernel_init=nnx.initializers.zeros)

    def embed_context(self, t: jax.Array, goal: jax.Array, urgency: jax.Array, n_pins: jax.Array,
                      x: jax.Array | None = None) -> jax.Array:
        """(B,), (B, 2), (B,), (B,) [, x (B, H, 2) pinned input] -> (B, context_dim)."""
        e_t = self.step_mlp(sinusoidal_embedding(t, self.step_dim))
        vel_known = (jnp.asarray(n_pins) >= 2).astype(goal.dtype)[:, None]
        parts = [goal, vel_known]
        if self.cfg.velocity_context:
            if x is None:
                raise ValueError("a velocity_context model needs the pinned input x to embed its context")
            shown = (jnp.asarray(n_pins) >= VELOCITY_IN_CONTEXT).astype(goal.dtype)[:, None]
            parts += [shown * (x[:, 1] - x[:, 0]) * self.cfg.velocity_context_gain, shown]
        e_g = self.goal_mlp(jnp.concatenate(parts, axis=-1))
        e_u = self.urgency_table(urgency_index(urgency, self.cfg))
        return self.context(jnp.concatenate([e_t, e_g, e_u], axis=-1))

    def __call__(
        self, x: jax.Array, t: jax.Array, goal: jax.Array, urgency: jax.Array, n_pins: jax.Array
    ) -> jax.Array:
        ctx = self.embed_context(t, goal, urgency, n_pins, x)
        h = self.inp(x)
        skips = []
        for i, blocks in enumerate(self.down):
            for block in blocks:
                h = block(h, ctx)
            skips.append(h)
            if i < len(self.downsample):
                h = self.downsample[i](h)
        for block in self.mid:
            h = block(h, ctx)
        for i, blocks in enumerate(self.up):
            h = jnp.concatenate([h, skips.pop()], axis=-1)
            for block in blocks:
                h = block(h, ctx)
            if i < len(self.upsample):
                h = self.upsample[i](h)
        return self.out(self.out_block(h, ctx))


def create_model(cfg: ModelConfig, key: jax.Array) -> TemporalUNet:
    return TemporalUNet(cfg, rngs=nnx.Rngs(params=key))


def count_params(params) -> int:
    return int(sum(x.size for x in jax.tree.leaves(params)))


def model_graphdef(cfg) -> nnx.GraphDef:
    """The static structure of the U-net of a TrainedModelConfig (nothing is allocated)."""
    model = nnx.eval_shape(lambda: create_model(cfg.model, jax.random.key(0)))
    graphdef, _ = nnx.split(model, nnx.Param)
    return graphdef


def abstract_params(cfg):
    """Shape/dtype pytree of the model parameters for ``cfg`` (nothing is allocated)."""
    model = nnx.eval_shape(lambda: create_model(cfg.model, jax.random.key(0)))
    _, params = nnx.split(model, nnx.Param)
    return params
