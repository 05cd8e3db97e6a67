"""Train the bundled planner on ETH (+ the UCY training-only scenes) and export it.

    python train/train_bundled.py [--data ../shared/data/eth_ucy] [--steps 16000] [--out runs/bundled]

Writes the run directory (checkpoints, loss.png, history.json; rerun to resume) and exports
the EMA weights with a model card (JSON + Markdown) into mrrd_jax/assets/model.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mrrd_jax.config import TrainedModelConfig, TrainConfig
from mrrd_jax.training_data import training_banks
from mrrd_jax.workflows import copy_training_record, train_and_export
from mrrd_jax.model_card import write_markdown_card

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "eth_ucy"))
    ap.add_argument("--steps", type=int, default=TrainConfig().steps)
    ap.add_argument("--out", default=str(ROOT / "runs" / "bundled"))
    ap.add_argument("--export", default=str(ROOT / "mrrd_jax" / "assets" / "model"))
    args = ap.parse_args()
    cfg = TrainedModelConfig(train=TrainConfig(steps=args.steps))
    train_bank, val_bank, info = training_banks(args.data, horizon=cfg.model.horizon, u_max=cfg.model.u_max, extra=True)
    print(json.dumps(info, indent=2), flush=True)
    result = train_and_export(cfg, train_bank, val_bank, info, args.out, export=args.export)
    copy_training_record(args.out, args.export)
    write_markdown_card(Path(args.export))
    print(json.dumps(result["summary"], indent=2))


if __name__ == "__main__":
    main()
