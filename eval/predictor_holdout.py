"""Leave one training scene out: how much of the learned predictor's correction carries to a new scene?

    python eval/predictor_holdout.py [--data ../shared/data/eth_ucy] [--runs runs/predictor_holdout]
                                     [--steps 6000] [--out eval/results/predictor_holdout.json]

The bundled predictor (``mrrd-jax train-predictor``, planner protocol) beats constant velocity on the
validation split of its own scenes, yet not on the evaluation scenes of the tables (the planner-horizon
rows of ``eval/bench_predictor.py``). This measures that gap and one remedy without ever looking at the
evaluation scenes to choose it:

1. For each training scene S of the planner protocol (eth, hotel, zara3, uni_examples) a predictor is
   trained the same way (the bundled ``PredictorConfig``) on the other three scenes' training splits and
   validated on their validation splits (``<runs>/<S>``, resumable).
2. On every example of S (0.1 s, 10 observed / 32 predicted) it scores the blend
   ``constant velocity + a x (learned point - constant velocity)`` for a in ``BLENDS`` (a = 0 is
   constant velocity itself, a = 1 the learned point prediction): ADE / FDE, m.
3. a* is the blend with the lowest ADE averaged over the four held-out scenes.
4. The bundled predictor's blends are then scored on the evaluation scenes zara1, zara2, univ (as in
   ``bench_predictor.py``'s planner-horizon part), a* among them, chosen before.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from eval.bench_predictor import ade_fde, constant_velocity, learned_predictions  # noqa: E402
from eval.common import machine_info, machine_with_load, write_json  # noqa: E402
from mrrd_jax.config import PredictorConfig  # noqa: E402
from mrrd_jax.data.motion import PLANNER_TRAIN_SCENES, examples_for, protocol_model, scene_examples  # noqa: E402
from mrrd_jax.world.learned import BUNDLED_DIR, load_predictor  # noqa: E402

BLENDS = (0.0, 0.25, 0.5, 0.75, 1.0)  # weight of the learned correction over constant velocity
EVAL_SCENES = ("zara1", "zara2", "univ")


def blend_scores(cfg, params, ex) -> dict:
    """{a: {"ade", "fde"}} of the blends on examples ``ex`` (m), and their count."""
    cv = constant_velocity(ex, cfg.model.dt)
    point, _ = learned_predictions(cfg, params, ex, 1)
    out = {"windows": len(ex)}
    for a in BLENDS:
        ade, fde = ade_fde(cv + a * (point - cv), ex.future)
        out[f"{a:g}"] = {"ade": float(ade.mean()), "fde": float(fde.mean())}
    return out


def held_out_model(data: str, runs: Path, scene: str, steps: int):
    """A predictor trained on the planner protocol's other training scenes, and its config."""
    from mrrd_jax.predictor_train import train_config, train_predictor

    model = protocol_model("planner")
    cfg = PredictorConfig(model=model, train=train_config(steps))  # as `mrrd-jax train-predictor --steps`
    others = [s for s in PLANNER_TRAIN_SCENES if s != scene]
    train = scene_examples(data, others, "train", model)
    val = scene_examples(data, others, "val", model)
    result = train_predictor(cfg, train, val, runs / scene, progress=True,
                             data_info={"protocol": "planner, leave one training scene out", "held_out": scene,
                                        "train": [f"{s}:train" for s in others]})
    return cfg, result["state"].ema_params, others


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "eth_ucy"))
    ap.add_argument("--runs", default=str(ROOT / "runs" / "predictor_holdout"))
    ap.add_argument("--steps", type=int, default=PredictorConfig().train.steps, help="optimiser steps per model")
    ap.add_argument("--out", default=str(ROOT / "eval" / "results" / "predictor_holdout.json"))
    args = ap.parse_args()
    if args.steps < 1:
        ap.error(f"--steps must be >= 1, got {args.steps}")
    runs = Path(args.runs)
    machine = machine_info()
    result = {"command": "python eval/predictor_holdout.py " + " ".join(sys.argv[1:]), "blends": list(BLENDS),
              "held_out": {}}
    t0 = time.perf_counter()
    for scene in PLANNER_TRAIN_SCENES:
        cfg, params, others = held_out_model(args.data, runs, scene, args.steps)
        ex = scene_examples(args.data, [scene], "all", cfg.model)
        result["held_out"][scene] = {"trained_on": others, **blend_scores(cfg, params, ex)}
        print(f"{scene}: {json.dumps(result['held_out'][scene])}", flush=True)
    mean = {f"{a:g}": float(np.mean([result["held_out"][s][f"{a:g}"]["ade"] for s in PLANNER_TRAIN_SCENES]))
            for a in BLENDS}
    chosen = min(mean, key=mean.get)
    result["held_out_mean_ade"] = mean
    result["chosen_blend"] = float(chosen)
    cfg, params = load_predictor(BUNDLED_DIR)
    bundled = {s: blend_scores(cfg, params, examples_for(args.data, "standard", "test", cfg.model, s)) for s in EVAL_SCENES}
    bundled["average"] = {f"{a:g}": {m: float(np.mean([bundled[s][f"{a:g}"][m] for s in EVAL_SCENES]))
                                     for m in ("ade", "fde")} for a in BLENDS}
    result["bundled_on_evaluation_scenes"] = bundled
    result["wall_s"] = time.perf_counter() - t0
    result["machine"] = machine_with_load(machine)
    print(json.dumps({"held_out_mean_ade": mean, "chosen_blend": chosen, "bundled_average": bundled["average"]}))
    write_json(Path(args.out), result)


if __name__ == "__main__":
    main()
