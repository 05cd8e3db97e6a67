"""Multi-step jobs shared by the CLI, the scripts under train/ and the notebooks."""

from __future__ import annotations

import shutil
import time
from pathlib import Path


from mrrd_jax.checkpoint import export_params, refresh_manifest
from mrrd_jax.config import TrainedModelConfig
from mrrd_jax.machine import machine_info
from mrrd_jax.model import count_params


def train_and_export(cfg: TrainedModelConfig, train_bank, val_bank, data_info: dict, out_dir, *, export=None, resume=True, progress=True,
                     card_extra: dict | None = None) -> dict:
    """Train (resuming if possible); optionally export the EMA weights with a model card.

    card_extra: entries added to (or replacing) the card's top-level keys, e.g. "name".
    A fixed-time model (``cfg.diffusion.pin_goal``) gets the fixed-time sample statistics.
    """
    from mrrd_jax.model_card import fixed_time_statistics, join_statistics, sample_statistics
    from mrrd_jax.planner import planner_from_params
    from mrrd_jax.train import train

    t0 = time.perf_counter()
    out = train(cfg, train_bank, val_bank, out_dir, resume=resume, progress=progress, extra_config=data_info)
    history = out["history"]
    vals = [h["val_loss"] for h in history if "val_loss" in h]
    summary = {
        "out_dir": out["out_dir"],
        "steps": out["final_step"],
        "resumed_from_step": out["start_step"],
        "final_train_loss": history[-1]["loss"] if history else None,
        "final_val_loss": vals[-1] if vals else None,
        "zero_noise_baseline_loss": 1.0,
        "compile_s": out["compile_s"],
        "steps_per_s": out["steps_per_s"],
        "wall_s": time.perf_counter() - t0,
    }
    if export is not None:
        ema = out["state"].ema_params
        planner = planner_from_params(cfg, ema)
        card = {
            "name": "mrrd-jax temporal U-net",
            "parameters": count_params(ema),
            "config": cfg.to_dict(),
            "data": data_info,
            "training": {**summary, "batch_size": cfg.train.batch_size, "loss_curve": "loss.png"},
            "sample_statistics": fixed_time_statistics(planner) if cfg.diffusion.pin_goal else sample_statistics(planner),
            "machine": machine_info(),
        }
        if not cfg.diffusion.pin_goal:
            card["join_statistics"] = join_statistics(planner)
        card.update(card_extra or {})
        path = export_params(export, ema, cfg, card)
        summary["exported_to"] = str(path)
        summary["sample_checks"] = card["sample_statistics"]["checks"]
    return {"summary": summary, "state": out["state"]}


def copy_training_record(out_dir, export) -> None:
    """Copy the run's loss plot and history beside an exported model (loss.png, training_history.json).

    The export's sha256 manifest (written by ``export_params``) is rewritten to list them.
    """
    for name, target in (("loss.png", "loss.png"), ("history.json", "training_history.json")):
        shutil.copyfile(Path(out_dir) / name, Path(export) / target)
    refresh_manifest(export)
