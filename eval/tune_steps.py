"""Tuning cells for the sampler's step count, solver and x0 clip (never the evaluation seed 0).

    python eval/tune_steps.py [--seed 1000] [--trials 30] [--robots 15] [--predictor perfect]
                              [--variant NAME:FIELD=VALUE,FIELD=VALUE ...] [--keep DIR]
                              [--out eval/results/tune_steps.json]

Each variant is a `run_eval` cell (UCY crowds, empty map) with SamplerConfig fields overridden
from the evaluation's default for the predictor. The default variants compare the former
sampler (S = 10 ancestral steps, no x0 clip) with the candidates of the B x S sweep
(`eval/bench_sampler.py`). Rows hold R-R, R-H, SR, GR, T_P, Acc, all-arrived, the 1-minute
load before and after each cell; the machine is recorded once. ``--keep DIR`` keeps each cell's
folder (``DIR/<predictor>_<robots>_<name>``), and a rerun with the same options resumes it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import common
import mrrd_jax.evaluation as ev
from tune_rescue import parse_value

DEFAULT_VARIANTS = (
    "former:steps=10,x0_clip=0",
    "ddpm4_clip1.5:steps=4,x0_clip=1.5",
    "ddpm6_clip1.5:steps=6,x0_clip=1.5",
    "ddim4_clip0.75:steps=4,solver=ddim,x0_clip=0.75",
)


def parse_variant(text: str, defaults) -> tuple[str, dict]:
    """'name:field=value,...' -> (name, overrides) with values typed like the SamplerConfig defaults."""
    name, sep, body = text.partition(":")
    if not sep or not name:
        raise SystemExit(f"--variant {text}: expected NAME:FIELD=VALUE,...")
    overrides = {}
    for item in filter(None, body.split(",")):
        field, eq, value = item.partition("=")
        if not eq or not hasattr(defaults, field):
            raise SystemExit(f"--variant {text}: {item!r} is not FIELD=VALUE with FIELD a SamplerConfig field")
        current = getattr(defaults, field)
        overrides[field] = value if isinstance(current, str) else parse_value(field, value, 0.0 if current is None else current)
    return name, overrides


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--robots", type=int, default=15)
    ap.add_argument("--map", default="empty")
    ap.add_argument("--predictor", default="perfect", choices=("perfect", "constant_velocity"))
    ap.add_argument("--variant", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--keep", default=None, help="keep (and resume) each cell's run folder under this directory")
    ap.add_argument("--out", default=str(common.RESULTS / "tune_steps.json"))
    args = ap.parse_args()
    if args.seed == 0:
        raise SystemExit("seed 0 is the evaluation seed: tune on another one")
    opt = ev.EvalOptions(map=args.map, robots=args.robots, trials=args.trials, seed=args.seed, predictor=args.predictor)
    base = ev.eval_plan_config(opt)
    variants = [parse_variant(v, base.sampler) for v in args.variant]
    out = Path(args.out)
    previous = json.loads(out.read_text()).get("rows", []) if out.exists() else []
    machine = common.machine_info()  # at the start: its load average is the load before
    rows = []
    for name, overrides in variants:
        config = dataclasses.replace(base, sampler=dataclasses.replace(base.sampler, **overrides))
        with tempfile.TemporaryDirectory() as tmp:
            cell = (Path(args.keep) if args.keep else Path(tmp)) / f"{args.predictor}_{args.robots}_{name}"
            load_before = common.load_average()
            s = ev.run_eval(opt, cell, config=config)
            load_after = common.load_average()
        row = {"variant": name, "sampler_overrides": overrides, "robots": args.robots, "predictor": args.predictor,
               "map": args.map, "seed": args.seed, "trials": args.trials,
               **{k: s[k] for k in ("rr", "rh", "ro", "sr", "gr", "tp", "tt", "acc", "arrival")},
               "loadavg_start": load_before[0] if load_before else None,
               "loadavg_end": load_after[0] if load_after else None}
        print(json.dumps(row), flush=True)
        rows.append(row)
    # rows of other (predictor, robots, map, seed) cells already in the file are kept
    same = {(r["variant"], r["predictor"], r["robots"], r["map"], r["seed"]) for r in rows}
    kept = [r for r in previous if (r["variant"], r["predictor"], r["robots"], r["map"], r["seed"]) not in same]
    common.write_json(out, {"rows": kept + rows, "command": " ".join(sys.argv),
                            "machine": common.machine_with_load(machine)})


if __name__ == "__main__":
    main()
