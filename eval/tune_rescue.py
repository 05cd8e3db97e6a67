"""Tuning runs for the safety/smoothness rules on a tuning seed (never the evaluation seed 0).

    python eval/tune_rescue.py --seed 1000 --trials 30 --robots 9 --rounds 0 1 2 [--set FIELD=VALUE ...]

Runs `run_eval` cells (UCY crowds, perfect prediction, empty map) with each rescue setting and
writes eval/results/tune_rescue.json (R-H, SR, T_P, share of no-feasible robot-horizons).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mrrd_jax.evaluate as ev  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--robots", type=int, nargs="+", default=[9])
    ap.add_argument("--map", default="empty")
    ap.add_argument("--rounds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--predictor", default="perfect", choices=("perfect", "constant_velocity"))
    ap.add_argument("--execute", type=int, default=None,
                    help="steps executed per horizon K (default 16); the horizon count is scaled to keep 17.6 s")
    ap.add_argument("--out", default=str(ROOT / "eval" / "results" / "tune_rescue.json"))
    ap.add_argument("--keep", default=None, help="keep each cell's run folder under this directory")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="SamplerConfig fields to override, e.g. smoothing_start_boost=30 (floats)")
    args = ap.parse_args()
    if args.seed == 0:
        raise SystemExit("seed 0 is the evaluation seed: tune on another one")
    base = ev._plan_config
    overrides = {k: float(v) for k, v in (item.split("=", 1) for item in args.set)}
    rows = []
    for n in args.robots:
        for r in args.rounds:
            def plan_config(opt, r=r):
                cfg = base(opt)
                sampler = dataclasses.replace(cfg.sampler, **overrides)
                world = cfg.world
                if args.execute:
                    total = world.execute * world.max_iterations
                    world = dataclasses.replace(world, execute=args.execute, max_iterations=total // args.execute)
                return dataclasses.replace(cfg, sampler=sampler, world=world,
                                           cbs=dataclasses.replace(cfg.cbs, rescue_rounds=r))

            ev._plan_config = plan_config
            with tempfile.TemporaryDirectory() as tmp:
                cell = Path(args.keep) / f"{args.map}_{n}_rescue{r}" if args.keep else Path(tmp) / "cell"
                opt = ev.EvalOptions(map=args.map, robots=n, trials=args.trials, seed=args.seed, predictor=args.predictor)
                load = os.getloadavg()[0]
                s = ev.run_eval(opt, cell)
                d = np.load(cell / "trials.npz")
                valid = d["planned_flag"][..., None] & (d["status"] != 4)
                nf = float((d["status"][valid] == 2).mean())
            row = {"robots": n, "predictor": args.predictor, "execute": args.execute or 16, "rescue_rounds": r, "sampler_overrides": overrides, "acc": s["acc"], "seed": args.seed, "trials": args.trials, "map": args.map,
                   **{k: s[k] for k in ("rr", "rh", "ro", "sr", "gr", "tp", "tt", "arrival")},
                   "no_feasible_robot_horizons": nf, "loadavg_start": load}
            print(json.dumps(row), flush=True)
            rows.append(row)
    ev._plan_config = base
    Path(args.out).write_text(json.dumps({"rows": rows, "command": " ".join(sys.argv)}, indent=1))


if __name__ == "__main__":
    main()
