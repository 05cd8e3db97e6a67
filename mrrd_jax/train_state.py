"""The optimiser state of training: the pytree the trainer steps and the checkpoints store."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx, struct

from mrrd_jax.config import TrainConfig, TrainedModelConfig
from mrrd_jax.model import create_model


@struct.dataclass
class TrainState:
    step: jax.Array  # () int32, optimiser steps taken
    params: Any  # model parameters (nnx.State of Params)
    ema_params: Any  # exponential moving average of params (same structure)
    opt_state: Any  # optax state
    key: jax.Array  # (2,) uint32 raw PRNG key for the next step


def make_optimizer(tc: TrainConfig) -> optax.GradientTransformation:
    lr = optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=tc.learning_rate,
        warmup_steps=min(tc.warmup_steps, max(tc.steps - 1, 1)),
        decay_steps=max(tc.steps, 2),
        end_value=tc.learning_rate * 0.1,
    )
    return optax.chain(optax.clip_by_global_norm(tc.grad_clip), optax.adamw(lr, weight_decay=tc.weight_decay))


def init_state(cfg: TrainedModelConfig) -> TrainState:
    key = jax.random.PRNGKey(cfg.train.seed)
    k_init, k_run = jax.random.split(key)
    model = create_model(cfg.model, k_init)
    _, params = nnx.split(model, nnx.Param)
    opt_state = make_optimizer(cfg.train).init(params)
    return TrainState(
        step=jnp.zeros((), jnp.int32),
        params=params,
        ema_params=jax.tree.map(jnp.copy, params),
        opt_state=opt_state,
        key=k_run,
    )
