"""Checkpoints: the trainer's orbax CheckpointManager directories and exported planners.

Two layouts are understood by :func:`load_params`:

- a **training directory** written by ``mrrd_jax.train``: ``<dir>/config.json`` plus orbax
  step folders ``<dir>/checkpoints/<step>/{state,history}``; the EMA weights of the latest step
  are loaded;
- an **exported planner** (what ships in ``mrrd_jax/assets/model``): ``<dir>/config.json``,
  ``<dir>/params/`` (an orbax PyTree checkpoint of the EMA weights) and ``model_card.json``.

Every failure names the path and the problem: missing files, unreadable JSON, a config that
does not describe the stored weights (shape mismatch), or unreadable array data.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from mrrd_jax.config import ConfigError, TrainConfig, TrainedModelConfig
from mrrd_jax.model import abstract_params
from mrrd_jax.train_state import TrainState, init_state

CONFIG_FILE = "config.json"
CHECKPOINT_DIR = "checkpoints"
CARD_FILE = "model_card.json"
PARAMS_DIR = "params"


class CheckpointError(RuntimeError):
    """A checkpoint cannot be read, or does not match the configuration."""


def read_config(path: str | Path) -> TrainedModelConfig:
    path = Path(path)
    cfg_file = path / CONFIG_FILE
    if not path.exists():
        raise CheckpointError(f"checkpoint directory {path} does not exist")
    if not cfg_file.is_file():
        raise CheckpointError(f"{path}: no {CONFIG_FILE}; not a mrrd_jax checkpoint directory")
    try:
        return TrainedModelConfig.from_json(cfg_file.read_text(), where=str(cfg_file))
    except ConfigError as exc:
        raise CheckpointError(f"{cfg_file}: invalid config ({exc})") from exc


def write_config(path: str | Path, cfg: TrainedModelConfig) -> None:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    (path / CONFIG_FILE).write_text(cfg.to_json())


def _shape_mismatches(expected: Any, found: Any) -> list[str]:
    exp = {jax.tree_util.keystr(k): v.shape for k, v in jax.tree_util.tree_flatten_with_path(expected)[0]}
    got = {jax.tree_util.keystr(k): np.shape(v) for k, v in jax.tree_util.tree_flatten_with_path(found)[0]}
    problems = []
    for name in sorted(set(exp) | set(got)):
        if name not in got:
            problems.append(f"missing {name}")
        elif name not in exp:
            problems.append(f"unexpected {name}")
        elif tuple(exp[name]) != tuple(got[name]):
            problems.append(f"{name}: expected shape {tuple(exp[name])}, found {tuple(got[name])}")
    return problems


def check_params_match(cfg: TrainedModelConfig, params: Any, where: str) -> None:
    problems = _shape_mismatches(abstract_params(cfg), params)
    if problems:
        shown = "; ".join(problems[:5]) + (f"; ... ({len(problems)} in all)" if len(problems) > 5 else "")
        raise CheckpointError(f"{where}: weights do not match the config's model ({shown})")


def export_params(path: str | Path, params: Any, cfg: TrainedModelConfig, card: dict | None = None) -> Path:
    """Write an exported planner directory (config, EMA weights, optional model card)."""
    path = Path(path).resolve()
    check_params_match(cfg, params, str(path))
    write_config(path, cfg)
    target = path / PARAMS_DIR
    if target.exists():
        import shutil

        shutil.rmtree(target)
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(target, jax.tree.map(np.asarray, params))
    ckptr.wait_until_finished()
    if card is not None:
        (path / CARD_FILE).write_text(json.dumps(card, indent=2, sort_keys=True))
    return path


def _restore_pytree(item_dir: Path, target: Any, where: str) -> Any:
    try:
        ckptr = ocp.StandardCheckpointer()
        return ckptr.restore(item_dir, target)
    except Exception as exc:  # orbax raises many types; report them under one name
        raise CheckpointError(f"{where}: cannot restore weights from {item_dir} ({type(exc).__name__}: {exc})") from exc


def load_params(path: str | Path) -> tuple[TrainedModelConfig, Any]:
    """Load (config, EMA params) from an exported planner or a training directory."""
    path = Path(path).resolve()
    cfg = read_config(path)
    try:
        target = abstract_params(cfg)
    except Exception as exc:  # e.g. groups not dividing the channels, a string where an int belongs
        raise CheckpointError(
            f"{path / CONFIG_FILE}: the model config cannot build a model ({type(exc).__name__}: {exc})"
        ) from exc
    if (path / PARAMS_DIR).is_dir():
        params = _restore_pytree(path / PARAMS_DIR, target, str(path))
    else:
        params = restore_ema_params(path, cfg)
    check_params_match(cfg, params, str(path))
    leaves = jax.tree.leaves(params)
    if not all(np.all(np.isfinite(np.asarray(x))) for x in leaves):
        raise CheckpointError(f"{path}: weights contain NaN or infinite values")
    return cfg, params


def checkpoint_manager(out_dir: Path, tc: TrainConfig) -> ocp.CheckpointManager:
    """The orbax manager of a training directory's ``checkpoints/`` (created if missing)."""
    return ocp.CheckpointManager(
        out_dir / CHECKPOINT_DIR,
        options=ocp.CheckpointManagerOptions(max_to_keep=tc.max_to_keep, create=True),
    )


def save_training_state(mngr: ocp.CheckpointManager, state: TrainState, history: list) -> None:
    """Save the training state and loss history at its step (a no-op if that step is saved)."""
    step = int(state.step)
    if mngr.latest_step() == step:
        return
    mngr.save(
        step,
        args=ocp.args.Composite(state=ocp.args.StandardSave(state), history=ocp.args.JsonSave(history)),
    )
    mngr.wait_until_finished()


def restore_training_state(mngr: ocp.CheckpointManager, cfg: TrainedModelConfig, where: Path) -> tuple[TrainState, list]:
    """(state, history) of the latest step; CheckpointError naming ``where`` when unreadable."""
    step = mngr.latest_step()
    abstract = jax.eval_shape(lambda: init_state(cfg))
    try:
        out = mngr.restore(
            step,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract), history=ocp.args.JsonRestore()),
        )
    except Exception as exc:
        raise CheckpointError(
            f"{where}: cannot restore training checkpoint step {step} ({type(exc).__name__}: {exc})"
        ) from exc
    return out["state"], list(out["history"] or [])


def restore_ema_params(path: str | Path, cfg: TrainedModelConfig) -> Any:
    """EMA weights of the latest checkpoint in a training directory."""
    path = Path(path).resolve()
    ckpt = path / CHECKPOINT_DIR
    if not ckpt.is_dir():
        raise CheckpointError(f"{path}: neither an exported planner (params/) nor a training directory (checkpoints/)")
    mngr = checkpoint_manager(path, cfg.train)
    if mngr.latest_step() is None:
        raise CheckpointError(f"{ckpt}: contains no checkpoint steps")
    state, _ = restore_training_state(mngr, cfg, path)
    return state.ema_params
