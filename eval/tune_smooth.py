"""Tuning cells for smooth motion (issue 14) on a tuning seed (never the evaluation seed 0).

    python eval/tune_smooth.py [--seed 1000] [--trials 20] [--robots 10] [--map empty]
                               [--predictor constant_velocity] [--safety on] [--replay-entry recorded|walk]
                               [--variant NAME:SECTION.FIELD=VALUE,... ...] [--keep DIR] [--model DIR]
                               [--out eval/results/tune_smooth.json]

Each variant is a `run_eval` cell (UCY replay) with fields of the evaluation's default
PlanConfig overridden; SECTION is ``sampler`` (the default when omitted), ``safety`` or
``world``; VALUE ``none`` sets a field to None. Rows hold the safety figures (R-R, R-H in the paper's window and over the full
timeline, SR, GR, all-arrived), T_P, and the smoothness figures: Acc (m/s^2), Acc per step in
the paper's code convention (m/s), p99 per-step |a| (m/s^2), mean jerk (m/s^3) and the mean of
per-trial maximum speeds (m/s), with the 1-minute load before and after each cell. Rows of the
same (variant, predictor, robots, map, seed, safety, replay entry, model) replace earlier ones in
the output file. ``--model DIR`` plans with another planner directory (a retrained model): its rows
carry ``model`` (the directory as given), rows without it used the bundled model.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import common
import mrrd_jax.evaluation as ev
from tune_rescue import parse_value

SECTIONS = ("sampler", "safety", "world")
FIGURES = ("rr", "rh", "rh_full", "ro", "sr", "sr_full", "gr", "arrival", "arrival_rate", "tp", "acc", "acc_step", "acc_p99",
           "jerk", "max_speed")
DEFAULT_VARIANTS = ("default:",)


def parse_variant(text: str, base) -> tuple[str, dict]:
    """'name:[section.]field=value,...' -> (name, {section: {field: value}}), values typed like the defaults."""
    name, sep, body = text.partition(":")
    if not sep or not name:
        raise SystemExit(f"--variant {text}: expected NAME:[SECTION.]FIELD=VALUE,...")
    overrides: dict = {}
    for item in filter(None, body.split(",")):
        key, eq, value = item.partition("=")
        section, dot, field = key.rpartition(".")
        section = section if dot else "sampler"
        if not eq or section not in SECTIONS or not hasattr(getattr(base, section), field):
            raise SystemExit(f"--variant {text}: {item!r} is not [SECTION.]FIELD=VALUE with SECTION one of "
                             f"{', '.join(SECTIONS)} and FIELD one of its fields")
        current = getattr(getattr(base, section), field)
        if value.lower() == "none":
            typed = None
        else:
            typed = value if isinstance(current, str) else parse_value(field, value, 0.0 if current is None else current)
        overrides.setdefault(section, {})[field] = typed
    return name, overrides


def apply(base, overrides: dict):
    return dataclasses.replace(base, **{s: dataclasses.replace(getattr(base, s), **f) for s, f in overrides.items()})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--map", default="empty")
    ap.add_argument("--predictor", default="constant_velocity", choices=("perfect", "constant_velocity"))
    ap.add_argument("--safety", default="on", choices=ev.SAFETY_CHOICES)
    ap.add_argument("--variant", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--replay-entry", default="recorded", choices=ev.REPLAY_ENTRIES,
                    help="how the replayed walkers enter (walk: from beyond the map's bounds; rows name it)")
    ap.add_argument("--keep", default=None, help="keep (and resume) each cell's run folder under this directory")
    ap.add_argument("--out", default=str(common.RESULTS / "tune_smooth.json"))
    ap.add_argument("--model", default=None, help="planner directory to plan with (default: the bundled model)")
    args = ap.parse_args()
    if args.seed == 0:
        raise SystemExit("seed 0 is the evaluation seed: tune on another one")
    opt = ev.EvalOptions(map=args.map, robots=args.robots, trials=args.trials, seed=args.seed,
                         predictor=args.predictor, safety=args.safety, replay_entry=args.replay_entry)
    base = ev.eval_plan_config(opt)
    variants = [parse_variant(v, base) for v in args.variant]
    out = Path(args.out)
    planner = None
    if args.model is not None:
        from mrrd_jax.planner import load_planner

        planner = load_planner(args.model)
    model_tag = "" if args.model is None else f"_{Path(args.model).name}"
    machine = common.machine_info()  # at the start: its load average is the load before
    for name, overrides in variants:
        config = apply(base, overrides)
        entry = "" if args.replay_entry == "recorded" else f"_{args.replay_entry}"
        s, load_before, load_after = common.run_cell(opt, f"{args.predictor}_{args.map}_{args.robots}_{name}{entry}{model_tag}"
                                                     f"_s{args.seed}", args.keep, config, planner)
        row = {"variant": name, "overrides": overrides, "robots": args.robots, "predictor": args.predictor,
               "map": args.map, "seed": args.seed, "trials": args.trials, "safety": args.safety,
               **({} if args.replay_entry == "recorded" else {"replay_entry": args.replay_entry}),  # older rows: recorded
               **({} if args.model is None else {"model": args.model}),  # rows without: the bundled model
               **{k: s.get(k) for k in FIGURES},
               "loadavg_start": load_before[0] if load_before else None,
               "loadavg_end": load_after[0] if load_after else None}
        print(json.dumps(row), flush=True)
        common.upsert_row(out, row, ("variant", "predictor", "robots", "map", "seed", "safety", "replay_entry", "model"),
                          " ".join(sys.argv),
                          machine)


if __name__ == "__main__":
    main()
