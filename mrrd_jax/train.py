"""DDPM training of the temporal U-net on human walking windows.

``train(cfg, train_bank, val_bank, out_dir)`` runs AdamW (warm-up + cosine decay, global-norm
clipping) with an EMA of the weights, a jitted train step that samples its own windows from a
:class:`~mrrd_jax.data.windows.TrackBank` (so no host data pipeline), periodic validation on a
held-out bank, and orbax checkpoints with the JSON config. Rerunning with the same ``out_dir``
resumes from the latest checkpoint; an interrupted run (Ctrl-C) saves first.

Fixed-time models (``DiffusionConfig.pin_goal``, e.g. the CoBL-style baseline's) train on
windows that end at their goal (``sample_windows(..., goal_at_end=True)``) with the last
waypoint pinned and left out of the loss; everything else is the same code path.

Determinism: every random draw comes from the key carried in the train state, so the same seed
gives the same weights, and a resumed run continues the same key sequence.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from mrrd_jax.checkpoint import (CHECKPOINT_DIR, CONFIG_FILE, CheckpointError, checkpoint_manager, read_config,
                                  restore_training_state, save_training_state, write_config)
from mrrd_jax.config import TrainedModelConfig
from mrrd_jax.data.windows import TrackBank, sample_windows
from mrrd_jax.diffusion import VELOCITY_IN_CONTEXT, diffusion_loss, make_schedule
from mrrd_jax.model import model_graphdef
from mrrd_jax.train_state import TrainState, init_state, make_optimizer

HISTORY_FILE = "history.json"


def make_eps_fn(graphdef, params) -> Callable:
    model = nnx.merge(graphdef, params)
    return lambda x, t, g, u, n: model(x, t, g, u, n)


def batch_to_model(windows, cfg: TrainedModelConfig, key: jax.Array):
    """Windows in metres -> (x0 (B,H,2), goal (B,2), n_pins (B,)) in normalised model units."""
    x0 = windows.paths / cfg.model.position_scale
    goal = windows.goals / cfg.model.goal_scale
    dc = cfg.diffusion
    if dc.pinned >= 2:
        k_vel, k_ctx = jax.random.split(key)
        n_pins = jnp.where(jax.random.uniform(k_vel if cfg.model.velocity_context else key, (x0.shape[0],))
                           < dc.p_velocity, 2, 1).astype(jnp.int32)
        if cfg.model.velocity_context:  # some velocity-pinned windows also show it to the context
            shown = jax.random.uniform(k_ctx, (x0.shape[0],)) < dc.p_velocity_context
            n_pins = jnp.where((n_pins == 2) & shown, VELOCITY_IN_CONTEXT, n_pins).astype(jnp.int32)
    else:
        n_pins = jnp.ones((x0.shape[0],), jnp.int32)
    return x0, goal, n_pins


def make_train_step(cfg: TrainedModelConfig) -> Callable[[TrainState, TrackBank], tuple[TrainState, jax.Array]]:
    graphdef = model_graphdef(cfg)
    sched = make_schedule(cfg.diffusion)
    optimizer = make_optimizer(cfg.train)
    tc, mc = cfg.train, cfg.model
    max_turn = float(np.deg2rad(tc.max_turn_deg))

    def loss_fn(params, key, x0, goal, urgency, n_pins):
        eps_fn = make_eps_fn(graphdef, params)
        return diffusion_loss(eps_fn, key, x0, goal, urgency, n_pins, sched, cfg.diffusion.pinned, cfg.diffusion.pin_goal,
                              cfg.diffusion.early_loss_weight, cfg.diffusion.early_loss_span)

    def step(state: TrainState, bank: TrackBank):
        k_next, k_data, k_pins, k_loss = jax.random.split(state.key, 4)
        windows = sample_windows(k_data, bank, tc.batch_size, mc.horizon, mc.u_max, max_turn, tc.balance_urgency,
                                 goal_at_end=cfg.diffusion.pin_goal)
        x0, goal, n_pins = batch_to_model(windows, cfg, k_pins)
        loss, grads = jax.value_and_grad(loss_fn)(state.params, k_loss, x0, goal, windows.urgency, n_pins)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        # EMA with the usual warm-up, so short runs are not dominated by the initial weights
        n = state.step.astype(jnp.float32)
        decay = jnp.minimum(tc.ema_decay, (1.0 + n) / (10.0 + n))
        ema = jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p, state.ema_params, params)
        new = TrainState(step=state.step + 1, params=params, ema_params=ema, opt_state=opt_state, key=k_next)
        return new, loss

    return jax.jit(step, donate_argnums=0)


def make_eval_loss(cfg: TrainedModelConfig) -> Callable[[Any, jax.Array, TrackBank], jax.Array]:
    """Mean diffusion loss of ``params`` over ``val_batches`` batches drawn with ``key``."""
    graphdef = model_graphdef(cfg)
    sched = make_schedule(cfg.diffusion)
    tc, mc = cfg.train, cfg.model
    max_turn = float(np.deg2rad(tc.max_turn_deg))

    def one(params, key, bank):
        k_data, k_pins, k_loss = jax.random.split(key, 3)
        windows = sample_windows(k_data, bank, tc.batch_size, mc.horizon, mc.u_max, max_turn, tc.balance_urgency,
                                 goal_at_end=cfg.diffusion.pin_goal)
        x0, goal, n_pins = batch_to_model(windows, cfg, k_pins)
        eps_fn = make_eps_fn(graphdef, params)
        return diffusion_loss(eps_fn, k_loss, x0, goal, windows.urgency, n_pins, sched, cfg.diffusion.pinned,
                              cfg.diffusion.pin_goal, cfg.diffusion.early_loss_weight, cfg.diffusion.early_loss_span)

    def evaluate(params, key, bank):
        keys = jax.random.split(key, tc.val_batches)
        return jnp.mean(jax.lax.map(lambda k: one(params, k, bank), keys))

    return jax.jit(evaluate)


def _check_resume_config(out_dir: Path, cfg: TrainedModelConfig) -> None:
    if not (out_dir / CONFIG_FILE).exists():
        return
    stored = read_config(out_dir)
    for section in ("model", "diffusion"):
        if getattr(stored, section) != getattr(cfg, section):
            raise CheckpointError(
                f"{out_dir / CONFIG_FILE}: the {section} config stored there differs from the requested one; "
                f"use another --out directory or the same settings (stored {getattr(stored, section)}, "
                f"requested {getattr(cfg, section)})"
            )


def train(
    cfg: TrainedModelConfig,
    train_bank: TrackBank,
    val_bank: TrackBank | None,
    out_dir: str | Path,
    *,
    resume: bool = True,
    progress: bool = True,
    extra_config: dict | None = None,
) -> dict:
    """Train to ``cfg.train.steps`` optimiser steps; returns a summary dict.

    ``out_dir`` receives ``config.json``, ``checkpoints/`` (orbax), ``history.json`` and
    ``loss.png``. With ``resume`` and an existing checkpoint the run continues from it.
    """
    from tqdm.auto import tqdm

    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    _check_resume_config(out_dir, cfg)
    write_config(out_dir, cfg)
    if extra_config:
        (out_dir / "data.json").write_text(json.dumps(extra_config, indent=2, sort_keys=True))
    tc = cfg.train
    # closed on every exit (finished, interrupted, failed): it owns orbax's background threads and file handles
    with checkpoint_manager(out_dir, tc) as mngr:
        if resume and mngr.latest_step() is not None:
            state, history = restore_training_state(mngr, cfg, out_dir)
        else:
            # starting over: drop earlier steps, else orbax silently skips every save at a step
            # <= the old latest one and the directory keeps serving the old run's weights
            for old_step in mngr.all_steps():
                mngr.delete(old_step)
            state, history = init_state(cfg), []
        start_step = int(state.step)
        step_fn = make_train_step(cfg)
        eval_fn = make_eval_loss(cfg) if val_bank is not None else None
        val_key = jax.random.PRNGKey(tc.seed + 12345)

        t_compile = time.perf_counter()
        losses: list[float] = []
        bar = tqdm(total=tc.steps, initial=start_step, disable=not progress, desc="train", unit="step")
        t_run = None
        steps_timed = 0
        try:
            while int(state.step) < tc.steps:
                state, loss = step_fn(state, train_bank)
                step = int(state.step)
                if t_run is None:
                    loss.block_until_ready()
                    compile_s = time.perf_counter() - t_compile
                    t_run = time.perf_counter()
                else:
                    steps_timed += 1
                losses.append(float(loss))
                bar.update(1)
                if step % tc.log_every == 0 or step == tc.steps:
                    entry = {"step": step, "loss": float(np.mean(losses))}
                    losses = []
                    if eval_fn is not None and (step % tc.val_every == 0 or step == tc.steps):
                        entry["val_loss"] = float(eval_fn(state.ema_params, val_key, val_bank))
                    history.append(entry)
                    bar.set_postfix({k: f"{v:.4f}" for k, v in entry.items() if k != "step"})
                if step % tc.checkpoint_every == 0 or step == tc.steps:
                    save_training_state(mngr, state, history)
                    write_history(out_dir, history)
        except KeyboardInterrupt:
            bar.close()
            save_training_state(mngr, state, history)
            write_history(out_dir, history)
            print(f"\ninterrupted: saved checkpoint at step {int(state.step)} in {out_dir / CHECKPOINT_DIR}; rerun to resume")
            raise
        bar.close()
        save_training_state(mngr, state, history)
        write_history(out_dir, history)
        plot_history(history, out_dir / "loss.png")
        run_s = time.perf_counter() - t_run if t_run is not None else 0.0
        return {
            "out_dir": str(out_dir),
            "start_step": start_step,
            "final_step": int(state.step),
            "history": history,
            "compile_s": compile_s if t_run is not None else None,
            "steps_per_s": steps_timed / run_s if run_s > 0 else None,
            "state": state,
        }


def write_history(out_dir: Path, history: list) -> None:
    (Path(out_dir) / HISTORY_FILE).write_text(json.dumps(history, indent=1))


def plot_history(history: list, path: Path) -> None:
    """Loss curve (train loss per logging window, validation loss of the EMA weights)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not history:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    steps = [h["step"] for h in history]
    ax.plot(steps, [h["loss"] for h in history], label="train (batch mean)")
    val = [(h["step"], h["val_loss"]) for h in history if "val_loss" in h]
    if val:
        ax.plot(*zip(*val), "o-", label="validation (EMA weights)")
    ax.axhline(1.0, color="grey", ls="--", lw=1, label="predict zero noise")
    ax.set_xlabel("step")
    ax.set_ylabel("epsilon MSE")
    ax.set_yscale("log")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
