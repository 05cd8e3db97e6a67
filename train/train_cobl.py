"""Train the fixed-time (CoBL-style) baseline model and export it with its model card.

    python train/train_cobl.py [--data ../shared/data/eth_ucy] [--steps N] [--batch B] [--out runs/cobl]
    python train/train_cobl.py --bench 30        # only measure training steps/s, then exit

The model is the same temporal U-net and the same trainer as the bundled MRRD model
(train/train_bundled.py, same scenes: ETH eth + hotel and the UCY training-only scenes zara3
and uni_examples; zara1 / zara2 / univ are never seen), in a variant for one whole path of
fixed duration:

- horizon 80 waypoints (8 s at 0.1 s), so the U-net's 3 levels halve 80 -> 40 -> 20;
- both ends pinned: waypoint 0 to the start and waypoint 79 to the goal
  (``DiffusionConfig(pinned=1, pin_goal=True)``); training windows end exactly at their goal
  (``sample_windows(..., goal_at_end=True)``) and the pinned ends are left out of the loss;
- no urgency: the duration is fixed, so the urgency table has one entry, u = 79 waypoints
  from start to goal (``ModelConfig(u_min=79, u_max=80)``); every window has that urgency,
  so the entry is a learned constant and needs no new model code or flag;
- position_scale 8 m (the bundled 32-step model uses 4 m): 8-s human paths span ~10 m, and
  the scale keeps normalised paths near unit size.

Writes the run directory (checkpoints, loss.png, history.json; rerun to resume) and exports the
EMA weights with MODEL_CARD.md / model_card.json / loss.png / training_history.json into
mrrd_jax/assets/cobl_model.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from mrrd_jax.config import DiffusionConfig, ModelConfig, TrainedModelConfig, TrainConfig

ROOT = Path(__file__).resolve().parents[1]

HORIZON = 80  # waypoints per path (8 s at dt = 0.1 s)
# Chosen from a measured rate (--bench) so that training takes at most ~20 min of wall time on
# the 2 shared CPU cores; the measurement is recorded in the model card ("training_choice").
DEFAULT_STEPS = 4000
DEFAULT_BATCH = 64


def cobl_config(steps: int = DEFAULT_STEPS, batch: int = DEFAULT_BATCH) -> TrainedModelConfig:
    """The fixed-time model variant (see the module docstring)."""
    warmup = min(300, max(steps // 10, 1))
    every = max(steps // 8, 1)
    return TrainedModelConfig(
        model=ModelConfig(horizon=HORIZON, u_min=HORIZON - 1, u_max=HORIZON, position_scale=8.0, goal_scale=10.0),
        diffusion=DiffusionConfig(steps=25, pinned=1, p_velocity=0.0, pin_goal=True),
        train=TrainConfig(
            steps=steps, batch_size=batch, learning_rate=5e-4, warmup_steps=warmup, balance_urgency=False,
            log_every=max(steps // 80, 1), val_every=every, checkpoint_every=every,
        ),
    )


def measure_rate(cfg: TrainedModelConfig, bank, n: int) -> dict:
    """Training steps/s of ``cfg`` on ``bank`` over ``n`` steps after a compile step (with the load)."""
    from mrrd_jax.bench import time_train_steps

    return {**time_train_steps(cfg, bank, n), "load_average": list(os.getloadavg())}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "eth_ucy"))
    ap.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    ap.add_argument("--batch", type=int, default=DEFAULT_BATCH)
    ap.add_argument("--out", default=str(ROOT / "runs" / "cobl"))
    ap.add_argument("--export", default=str(ROOT / "mrrd_jax" / "assets" / "cobl_model"))
    ap.add_argument("--bench", type=int, default=0, help="only time this many training steps and exit")
    ap.add_argument("--measured", default=None, help="JSON file of an earlier --bench run, quoted in the card")
    args = ap.parse_args()

    from mrrd_jax.model_card import write_fixed_time_markdown_card
    from mrrd_jax.training_data import training_banks
    from mrrd_jax.workflows import copy_training_record, train_and_export

    cfg = cobl_config(args.steps, args.batch)
    # u_max only shapes the data description (window starts reaching u = 80)
    train_bank, val_bank, info = training_banks(args.data, horizon=HORIZON, u_max=HORIZON + 1, extra=True)
    print(json.dumps(info, indent=2), flush=True)
    if args.bench:
        print(json.dumps(measure_rate(cfg, train_bank, args.bench), indent=2))
        return
    choice = {"steps": args.steps, "batch_size": args.batch,
              "rule": "steps x batch chosen from the measured rate so training takes <= ~20 min wall on 2 shared CPU cores"}
    if args.measured:
        choice["measured"] = json.loads(Path(args.measured).read_text())
    result = train_and_export(cfg, train_bank, val_bank, info, args.out, export=args.export,
                              card_extra={"name": "mrrd-jax fixed-time (CoBL-style) temporal U-net",
                                          "training_choice": choice})
    copy_training_record(args.out, args.export)
    write_fixed_time_markdown_card(Path(args.export))
    print(json.dumps(result["summary"], indent=2))


if __name__ == "__main__":
    main()
