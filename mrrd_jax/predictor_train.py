"""Training of the learned human motion predictor (:mod:`mrrd_jax.world.learned`).

``train_predictor(cfg, train, val, out_dir)`` follows the planner's trainer (:mod:`mrrd_jax.train`):
AdamW with warm-up and cosine decay, global-norm clipping, an EMA of the weights, a jitted step
that draws its own batch from examples held on the device, validation of the EMA weights, orbax
checkpoints next to ``config.json``, resume on rerun, a progress bar, and a save on Ctrl-C.

Loss per example, displacements in metres (the mean over the T predicted steps of the distance to
the truth, i.e. ADE):

- latent decoder: min over ``train.samples`` draws of z of the sample's ADE (the variety loss);
- multihead decoder: min over its heads of the head's ADE (winner takes all);
- plus ``train.point_weight`` x the point prediction's ADE.

Augmentation: a random rotation of the whole example (the own frame removes most of it, but not
for standing humans or in the neighbours' layout), a left-right mirror (``train.flip``), and a
history cut to 1 .. O - 1 steps with probability ``train.short_history``.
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
from flax import nnx, struct

from mrrd_jax.checkpoint import (CHECKPOINT_DIR, checkpoint_manager, restore_ema_params, restore_training_state,
                                 save_training_state)
from mrrd_jax.config import PredictorConfig, PredictorTrainConfig
from mrrd_jax.data.motion import Examples
from mrrd_jax.world.learned import CONFIG_FILE, Observation, create_predictor, predictor_graphdef, to_frame

HISTORY_FILE = "history.json"


@struct.dataclass
class PredictorTrainState:
    step: jax.Array  # () int32, optimiser steps taken
    params: Any  # nnx.State of the predictor's Params
    ema_params: Any  # same structure
    opt_state: Any  # optax state
    key: jax.Array  # (2,) uint32 PRNG key of the next step


@struct.dataclass
class DeviceExamples:
    """Examples on the device (the same fields as :class:`mrrd_jax.data.motion.Examples`)."""

    history: jax.Array  # (E, O, 2) m
    history_mask: jax.Array  # (E, O) bool
    neighbours: jax.Array  # (E, N, O, 2) m
    neighbour_mask: jax.Array  # (E, N, O) bool
    future: jax.Array  # (E, T, 2) m

    @staticmethod
    def of(ex: Examples) -> "DeviceExamples":
        return DeviceExamples(jnp.asarray(ex.history), jnp.asarray(ex.history_mask), jnp.asarray(ex.neighbours),
                              jnp.asarray(ex.neighbour_mask), jnp.asarray(ex.future))


def make_optimizer(cfg: PredictorConfig) -> optax.GradientTransformation:
    tc = cfg.train
    lr = optax.warmup_cosine_decay_schedule(0.0, tc.learning_rate, min(tc.warmup_steps, max(tc.steps - 1, 1)),
                                            max(tc.steps, 2), tc.learning_rate * 0.05)
    return optax.chain(optax.clip_by_global_norm(tc.grad_clip), optax.adamw(lr, weight_decay=tc.weight_decay))


def init_predictor_state(cfg: PredictorConfig) -> PredictorTrainState:
    k_init, k_run = jax.random.split(jax.random.PRNGKey(cfg.train.seed))
    params = nnx.split(create_predictor(cfg.model, k_init), nnx.Param)[1]
    return PredictorTrainState(step=jnp.zeros((), jnp.int32), params=params, ema_params=jax.tree.map(jnp.copy, params),
                               opt_state=make_optimizer(cfg).init(params), key=k_run)


def _rotate(xy: jax.Array, c: jax.Array, s: jax.Array) -> jax.Array:
    return jnp.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def augment(batch: DeviceExamples, cfg: PredictorConfig, key: jax.Array) -> DeviceExamples:
    """Random rotation about the current position, left-right mirror, history cuts."""
    b, o = batch.history_mask.shape
    k_rot, k_flip, k_cut, k_len = jax.random.split(key, 4)
    origin = batch.history[:, -1]  # (B, 2)
    angle = jax.random.uniform(k_rot, (b,), minval=-jnp.pi, maxval=jnp.pi)
    c, s = jnp.cos(angle), jnp.sin(angle)
    mirror = jnp.where(jax.random.uniform(k_flip, (b,)) < (0.5 if cfg.train.flip else 0.0), -1.0, 1.0)

    def move(xy, lead):  # xy (B, ..., 2) world -> rotated / mirrored about the origin
        shape = (b,) + (1,) * lead
        rel = xy - origin.reshape(shape + (2,))
        rel = rel.at[..., 1].multiply(mirror.reshape(shape))
        return _rotate(rel, c.reshape(shape), s.reshape(shape)) + origin.reshape(shape + (2,))

    cut = jax.random.uniform(k_cut, (b,)) < cfg.train.short_history
    keep = jax.random.randint(k_len, (b,), 1, o)  # seen steps kept when cut: 1 .. O - 1
    recent = jnp.arange(o)[None] >= (o - keep)[:, None]
    mask = jnp.where(cut[:, None], batch.history_mask & recent, batch.history_mask)
    hist = jnp.where(mask[..., None], move(batch.history, 1), 0.0)
    nb = jnp.where(batch.neighbour_mask[..., None], move(batch.neighbours, 2), 0.0)
    return DeviceExamples(hist, mask, nb, batch.neighbour_mask, move(batch.future, 1))


def _ade(pred: jax.Array, truth: jax.Array) -> jax.Array:
    """(..., T, 2) -> (...) mean displacement (m), with a smooth norm at 0."""
    return jnp.mean(jnp.sqrt(jnp.sum((pred - truth) ** 2, -1) + 1e-6), -1)


def per_example_ade(graphdef, params, batch: DeviceExamples, cfg: PredictorConfig, key: jax.Array) -> dict:
    """{"point_ade": (B,), "best_ade": (B,)} in metres: the point prediction's ADE and the best ADE over
    ``train.samples`` latent draws (latent decoder) or over every head (multihead decoder)."""
    model = nnx.merge(graphdef, params)
    mc = cfg.model
    obs = Observation(batch.history, batch.history_mask, batch.neighbours, batch.neighbour_mask)
    enc, frame = model.encode(obs)
    truth = to_frame(frame, batch.future)  # (B, T, 2) m, own frame
    point = _ade(model.point_prediction(enc, frame) * mc.position_scale, truth)
    many = (model.samples(enc, frame, key=key, k=cfg.train.samples) if mc.decoder == "latent"
            else model.all_heads(enc, frame)) * mc.position_scale
    return {"point_ade": point, "best_ade": jnp.min(_ade(many, truth[None]), axis=0)}


def predictor_losses(graphdef, params, batch: DeviceExamples, cfg: PredictorConfig, key: jax.Array) -> dict:
    """{"loss", "point_ade", "best_ade"} of a batch, in metres (the training objective, see module)."""
    out = {k: jnp.mean(v) for k, v in per_example_ade(graphdef, params, batch, cfg, key).items()}
    return {"loss": out["best_ade"] + cfg.train.point_weight * out["point_ade"], **out}


def _batch(data: DeviceExamples, key: jax.Array, size: int) -> DeviceExamples:
    idx = jax.random.randint(key, (size,), 0, data.history.shape[0])
    return jax.tree.map(lambda a: a[idx], data)


def make_predictor_train_step(cfg: PredictorConfig) -> Callable:
    graphdef = predictor_graphdef(cfg.model)
    optimizer = make_optimizer(cfg)
    tc = cfg.train

    def loss_fn(params, batch, key):
        out = predictor_losses(graphdef, params, batch, cfg, key)
        return out["loss"], out

    @jax.jit
    def step(state: PredictorTrainState, data: DeviceExamples):
        k_next, k_batch, k_aug, k_loss = jax.random.split(state.key, 4)
        batch = augment(_batch(data, k_batch, tc.batch_size), cfg, k_aug)
        (_, out), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, batch, k_loss)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        n = state.step.astype(jnp.float32)
        decay = jnp.minimum(tc.ema_decay, (1.0 + n) / (10.0 + n))
        ema = jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p, state.ema_params, params)
        return PredictorTrainState(step=state.step + 1, params=params, ema_params=ema, opt_state=opt_state,
                                   key=k_next), out

    return step


def make_predictor_eval(cfg: PredictorConfig, chunk: int = 2048) -> Callable[[Any, DeviceExamples], dict]:
    """Validation (no augmentation): mean point ADE and best-of-K ADE over all examples, m."""
    graphdef = predictor_graphdef(cfg.model)

    @jax.jit
    def sums(params, batch, key, count):
        out = per_example_ade(graphdef, params, batch, cfg, key)
        w = (jnp.arange(batch.history.shape[0]) < count).astype(jnp.float32)
        return {k: jnp.sum(v * w) for k, v in out.items()}

    def evaluate(params, data: DeviceExamples) -> dict:
        n = data.history.shape[0]
        totals = {"point_ade": 0.0, "best_ade": 0.0}
        key = jax.random.PRNGKey(cfg.train.seed + 777)
        for lo in range(0, n, chunk):
            part = jax.tree.map(lambda a: a[lo : lo + chunk], data)
            count = part.history.shape[0]
            if count < chunk:  # one compiled shape: pad with copies of the first example, weight 0
                part = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[:1], chunk - a.shape[0], 0)]), part)
            for k, v in sums(params, part, jax.random.fold_in(key, lo), count).items():
                totals[k] += float(v)
        return {k: v / max(n, 1) for k, v in totals.items()}

    return evaluate


def _abstract_state(cfg: PredictorConfig) -> PredictorTrainState:
    return jax.eval_shape(lambda: init_predictor_state(cfg))


def restore_predictor_ema(path: str | Path, cfg: PredictorConfig):
    """EMA weights of the latest checkpoint of a ``train-predictor`` run directory."""
    return restore_ema_params(path, cfg, _abstract_state(cfg), ("an exported predictor", "a train-predictor run"))


def _check_resume_config(out_dir: Path, cfg: PredictorConfig) -> None:
    from mrrd_jax.checkpoint import CheckpointError
    from mrrd_jax.world.learned import read_predictor_config

    if (out_dir / CONFIG_FILE).is_file() and (out_dir / CHECKPOINT_DIR).is_dir():
        old = read_predictor_config(out_dir)
        if old.model != cfg.model:
            raise CheckpointError(f"{out_dir}: holds a predictor run with a different model config; use another --out "
                                  "or --no-resume")


def train_predictor(cfg: PredictorConfig, train: Examples, val: Examples | None, out_dir: str | Path, *,
                    resume: bool = True, progress: bool = True, data_info: dict | None = None) -> dict:
    """Train to ``cfg.train.steps`` steps in ``out_dir`` (config.json, checkpoints/, history.json,
    loss.png); rerun to resume. Returns a summary dict (with the final ``state``)."""
    from tqdm.auto import tqdm

    if len(train) == 0:
        raise ValueError("train_predictor: no training examples")
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    if resume:
        _check_resume_config(out_dir, cfg)
    (out_dir / CONFIG_FILE).write_text(cfg.to_json())
    if data_info:
        (out_dir / "data.json").write_text(json.dumps(data_info, indent=2, sort_keys=True))
    tc = cfg.train
    data = DeviceExamples.of(train)
    val_data = DeviceExamples.of(val) if val is not None and len(val) else None
    with checkpoint_manager(out_dir, cfg.train) as mngr:
        if resume and mngr.latest_step() is not None:
            state, history = restore_training_state(mngr, cfg, out_dir, abstract=_abstract_state(cfg))
        else:
            for old in mngr.all_steps():
                mngr.delete(old)
            state, history = init_predictor_state(cfg), []
        start = int(state.step)
        step_fn = make_predictor_train_step(cfg)
        evaluate = make_predictor_eval(cfg) if val_data is not None else None
        bar = tqdm(total=tc.steps, initial=start, disable=not progress, desc="train-predictor", unit="step")
        window: list[dict] = []
        t0, t_run, compile_s, timed = time.perf_counter(), None, None, 0
        try:
            while int(state.step) < tc.steps:
                state, out = step_fn(state, data)
                if t_run is None:
                    jax.block_until_ready(out)
                    compile_s, t_run = time.perf_counter() - t0, time.perf_counter()
                else:
                    timed += 1
                window.append({k: float(v) for k, v in out.items()})
                step = int(state.step)
                bar.update(1)
                if step % tc.log_every == 0 or step == tc.steps:
                    entry = {"step": step, **{k: float(np.mean([w[k] for w in window])) for k in window[0]}}
                    window = []
                    if evaluate is not None and (step % tc.val_every == 0 or step == tc.steps):
                        entry.update({f"val_{k}": v for k, v in evaluate(state.ema_params, val_data).items()})
                    history.append(entry)
                    bar.set_postfix({k: f"{v:.3f}" for k, v in entry.items() if k != "step"})
                if step % tc.checkpoint_every == 0 or step == tc.steps:
                    save_training_state(mngr, state, history)
                    _write_history(out_dir, history)
        except KeyboardInterrupt:
            bar.close()
            save_training_state(mngr, state, history)
            _write_history(out_dir, history)
            print(f"\ninterrupted: saved checkpoint at step {int(state.step)} in {out_dir / CHECKPOINT_DIR}; rerun to resume")
            raise
        bar.close()
        save_training_state(mngr, state, history)
        _write_history(out_dir, history)
    _plot_history(history, out_dir / "loss.png")
    run_s = time.perf_counter() - t_run if t_run is not None else 0.0
    return {"out_dir": str(out_dir), "start_step": start, "final_step": int(state.step), "history": history,
            "compile_s": compile_s, "steps_per_s": timed / run_s if run_s > 0 else None, "state": state}


def _write_history(out_dir: Path, history: list) -> None:
    tmp = out_dir / (HISTORY_FILE + ".tmp")
    tmp.write_text(json.dumps(history, indent=1))
    tmp.replace(out_dir / HISTORY_FILE)


def _plot_history(history: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not history:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5))
    steps = [h["step"] for h in history]
    ax.plot(steps, [h["point_ade"] for h in history], label="point ADE (train batch)")
    ax.plot(steps, [h["best_ade"] for h in history], label="best-of-K ADE (train batch)")
    for key, style in (("val_point_ade", "o-"), ("val_best_ade", "s-")):
        pts = [(h["step"], h[key]) for h in history if key in h]
        if pts:
            ax.plot(*zip(*pts), style, label=key.replace("val_", "validation ").replace("_", " "))
    ax.set_xlabel("step")
    ax.set_ylabel("m")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def train_config(steps: int | None = None, seed: int | None = None) -> PredictorTrainConfig:
    """The default optimisation settings, run for ``steps`` (None: the default) with warm-up, logging,
    validation and checkpoints scaled down to fit a short run, and ``seed`` (None: the default)."""
    import dataclasses

    tc = PredictorConfig().train
    if steps is not None:
        if steps < 1:
            raise ValueError(f"--steps must be >= 1, got {steps}")
        tc = dataclasses.replace(tc, steps=steps, warmup_steps=min(tc.warmup_steps, max(steps // 10, 1)),
                                 log_every=min(tc.log_every, max(steps // 20, 1)), val_every=min(tc.val_every, max(steps // 4, 1)),
                                 checkpoint_every=min(tc.checkpoint_every, max(steps // 4, 1)))
    if seed is not None:
        tc = dataclasses.replace(tc, seed=seed)
    return tc


def run_training(data: str | Path | None, out: str | Path, *, protocol: str = "planner", test_scene: str | None = None,
                 decoder: str = "latent", steps: int | None = None, seed: int | None = None,
                 export: str | Path | None = None, resume: bool = True, progress: bool = True) -> dict:
    """What ``mrrd-jax train-predictor`` does: build the protocol's examples from the ETH/UCY folder
    ``data`` (None: MRRD_DATA or ../shared/data/eth_ucy), train in ``out`` (resumable), and with
    ``export`` write the EMA weights as a predictor directory with its model card. Returns a JSON-able
    summary."""
    import dataclasses

    from mrrd_jax.data.eth_ucy import DataError, find_data_root
    from mrrd_jax.data.motion import examples_for, protocol_model, protocol_splits

    root = find_data_root(data)
    if root is None:
        raise DataError("train-predictor needs the ETH/UCY data folder: pass --data DIR (laid out like "
                        "shared/data/eth_ucy) or set MRRD_DATA")
    splits = protocol_splits(protocol, test_scene)  # checks protocol / test scene first
    model = dataclasses.replace(protocol_model(protocol), decoder=decoder)
    cfg = PredictorConfig(model=model, train=train_config(steps, seed))
    train = examples_for(root, protocol, "train", model, test_scene)
    val = examples_for(root, protocol, "val", model, test_scene)
    info = {"protocol": protocol, "test_scene": test_scene, "data_root": str(root),
            "train": [f"{s}:{p}" for s, p in splits["train"]], "val": [f"{s}:{p}" for s, p in splits["val"]],
            "train_examples": len(train), "val_examples": len(val)}
    if progress:
        print(f"train-predictor: {protocol} protocol, {len(train)} training / {len(val)} validation examples "
              f"from {', '.join(info['train'])}", flush=True)
    result = train_predictor(cfg, train, val, out, resume=resume, progress=progress, data_info=info)
    last_val = next((h for h in reversed(result["history"]) if "val_point_ade" in h), {})
    summary = {"out_dir": result["out_dir"], "final_step": result["final_step"], "compile_s": result["compile_s"],
               "steps_per_s": result["steps_per_s"], "data": info,
               "validation": {k: v for k, v in last_val.items() if k.startswith("val_")}}
    if export is not None:
        from mrrd_jax.world.learned import export_predictor, write_predictor_card

        params = result["state"].ema_params
        card = {"kind": "learned human motion predictor (mrrd_jax.world.learned)", "config": cfg.to_dict(),
                "training": {k: summary[k] for k in ("final_step", "steps_per_s", "data", "validation")},
                "parameters": int(sum(x.size for x in jax.tree.leaves(params)))}
        path = export_predictor(export, params, cfg, card)  # accuracy lines: eval/bench_predictor.py --card
        write_predictor_card(path)
        summary["export"] = str(path)
    return summary
