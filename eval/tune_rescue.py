"""Tuning runs for the safety/smoothness rules on a tuning seed (never the evaluation seed 0).

    python eval/tune_rescue.py --seed 1000 --trials 30 --robots 9 --rounds 0 1 2 [--set FIELD=VALUE ...]

Runs `run_eval` cells (UCY crowds, perfect prediction, empty map) with each rescue setting and
writes eval/results/tune_rescue.json (R-H, SR, T_P, share of no-feasible robot-horizons, the
1-minute load average before and after each cell, the machine).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

import common
import mrrd_jax.evaluation as ev
from mrrd_jax.status import STATUS_INACTIVE, STATUS_NO_FEASIBLE


def parse_value(field: str, text: str, current):
    """``text`` parsed as the type of the field's current value (bool, int or float; an int field given a
    non-integer takes it as float)."""
    if isinstance(current, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise SystemExit(f"--set {field}={text}: expected true or false")
        return text.lower() in ("true", "1")
    try:
        return int(text) if isinstance(current, int) else float(text)
    except ValueError:
        try:
            return float(text)  # an int default of a float field (e.g. 0)
        except ValueError:
            raise SystemExit(f"--set {field}={text}: expected a number") from None


def plan_config(opt: ev.EvalOptions, rescue_rounds: int, sampler_overrides: dict, execute: int | None):
    """The PlanConfig of one tuning cell: the evaluation's default for ``opt`` (prediction margin,
    --samples / --steps) with the sampler overrides, the rescue rounds and (``execute``) K
    steps executed per horizon, the horizon count scaled to keep the same total time."""
    cfg = ev.eval_plan_config(opt)
    sampler = dataclasses.replace(cfg.sampler, **sampler_overrides)
    world = cfg.world
    if execute:
        total = world.execute * world.max_iterations
        world = dataclasses.replace(world, execute=execute, max_iterations=total // execute)
    return dataclasses.replace(cfg, sampler=sampler, world=world,
                               cbs=dataclasses.replace(cfg.cbs, rescue_rounds=rescue_rounds))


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
    ap.add_argument("--out", default=str(common.RESULTS / "tune_rescue.json"))
    ap.add_argument("--keep", default=None, help="keep each cell's run folder under this directory")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="SamplerConfig fields to override, e.g. smoothing_start_boost=30")
    args = ap.parse_args()
    if args.seed == 0:
        raise SystemExit("seed 0 is the evaluation seed: tune on another one")
    defaults = ev.eval_plan_config(ev.EvalOptions(predictor=args.predictor)).sampler
    overrides = {}
    for item in args.set:
        field, sep, text = item.partition("=")
        if not sep or not hasattr(defaults, field):
            raise SystemExit(f"--set {item}: expected FIELD=VALUE with FIELD a SamplerConfig field")
        overrides[field] = parse_value(field, text, getattr(defaults, field))
    machine = common.machine_info()  # at the start: its load average is the load before
    rows = []
    for n in args.robots:
        for r in args.rounds:
            with tempfile.TemporaryDirectory() as tmp:
                cell = Path(args.keep) / f"{args.map}_{n}_rescue{r}" if args.keep else Path(tmp) / "cell"
                opt = ev.EvalOptions(map=args.map, robots=n, trials=args.trials, seed=args.seed, predictor=args.predictor)
                load_before = common.load_average()
                s = ev.run_eval(opt, cell, config=plan_config(opt, r, overrides, args.execute))
                load_after = common.load_average()
                d = np.load(cell / "trials.npz")
                valid = d["planned_flag"][..., None] & (d["status"] != STATUS_INACTIVE)
                nf = float((d["status"][valid] == STATUS_NO_FEASIBLE).mean())
            row = {"robots": n, "predictor": args.predictor, "execute": args.execute or 16, "rescue_rounds": r,
                   "sampler_overrides": overrides, "acc": s["acc"], "seed": args.seed, "trials": args.trials,
                   "map": args.map, **{k: s[k] for k in ("rr", "rh", "ro", "sr", "gr", "tp", "tt", "arrival")},
                   "no_feasible_robot_horizons": nf,
                   "loadavg_start": load_before[0] if load_before else None,
                   "loadavg_end": load_after[0] if load_after else None}
            print(json.dumps(row), flush=True)
            rows.append(row)
    common.write_json(args.out, {"rows": rows, "command": " ".join(sys.argv), "machine": common.machine_with_load(machine)})


if __name__ == "__main__":
    main()
