"""Train the bundled planner on ETH (+ the UCY training-only scenes) and export it.

    python train/train_bundled.py [--data ../shared/data/eth_ucy] [--steps 16000] [--out runs/bundled]
                                  [--p-velocity 0.5] [--early-loss-weight 0] [--early-loss-span 4]
                                  [--velocity-context]
                                  [--export mrrd_jax/assets/model]
    python train/train_bundled.py --refresh-card [--export DIR]   # card statistics only, weights untouched

Writes the run directory (checkpoints, loss.png, history.json; rerun to resume) and exports
the EMA weights with a model card (JSON + Markdown) into mrrd_jax/assets/model.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mrrd_jax.config import DiffusionConfig, ModelConfig, TrainedModelConfig, TrainConfig
from mrrd_jax.training_data import training_banks
from mrrd_jax.workflows import copy_training_record, train_and_export
from mrrd_jax.model_card import refresh_card_statistics, write_markdown_card

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "eth_ucy"))
    ap.add_argument("--steps", type=int, default=TrainConfig().steps)
    ap.add_argument("--out", default=str(ROOT / "runs" / "bundled"))
    ap.add_argument("--export", default=str(ROOT / "mrrd_jax" / "assets" / "model"))
    ap.add_argument("--p-velocity", type=float, default=DiffusionConfig().p_velocity,
                    help="share of training windows with the velocity pinned (2 pins), as the planner samples")
    ap.add_argument("--early-loss-weight", type=float, default=DiffusionConfig().early_loss_weight,
                    help="extra loss weight on the first free waypoints after the pins (issue 14's join)")
    ap.add_argument("--early-loss-span", type=int, default=DiffusionConfig().early_loss_span)
    ap.add_argument("--velocity-context", action="store_true",
                    help="the U-net also reads the pinned velocity in its context (ModelConfig.velocity_context)")
    ap.add_argument("--refresh-card", action="store_true",
                    help="only recompute the sample and join statistics of the model in --export (no training)")
    args = ap.parse_args()
    if args.refresh_card:
        card = refresh_card_statistics(args.export)
        print(json.dumps(card["join_statistics"], indent=2))
        return
    diffusion = DiffusionConfig(p_velocity=args.p_velocity, early_loss_weight=args.early_loss_weight,
                                early_loss_span=args.early_loss_span)
    cfg = TrainedModelConfig(model=ModelConfig(velocity_context=args.velocity_context), diffusion=diffusion,
                             train=TrainConfig(steps=args.steps))
    train_bank, val_bank, info = training_banks(args.data, horizon=cfg.model.horizon, u_max=cfg.model.u_max, extra=True)
    print(json.dumps(info, indent=2), flush=True)
    result = train_and_export(cfg, train_bank, val_bank, info, args.out, export=args.export)
    copy_training_record(args.out, args.export)
    write_markdown_card(Path(args.export))
    print(json.dumps(result["summary"], indent=2))


if __name__ == "__main__":
    main()
