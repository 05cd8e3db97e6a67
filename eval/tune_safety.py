"""Tuning cells for the reactive safety layer (never the evaluation seed 0).

    python eval/tune_safety.py [--seed 1000] [--trials 16] [--robots 15] [--predictor constant_velocity]
                               [--variant NAME:FIELD=VALUE,FIELD=VALUE ...] [--keep DIR]
                               [--out eval/results/tune_safety.json]

Each variant is a `run_eval` cell (UCY crowds, empty map) with SafetyConfig fields overridden
(``sampler.FIELD=VALUE`` overrides a SamplerConfig field; a name starting with "off" runs
without the layer). Rows hold R-R, R-H (the paper's window and the full timeline),
SR, GR, all-arrived, T_P, Acc, and ``rh_seen`` (:data:`mrrd_jax.metrics.SEEN_STEPS`: only the
collisions that began more than 0.2 s after the human first appeared; the UCY replay's walkers
appear where the recording first saw them, some right next to a robot, and no reactive method
can avoid those). Load before and after each cell is recorded.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import common
import mrrd_jax.evaluation as ev
from tune_rescue import parse_value

DEFAULT_VARIANTS = (  # the cells behind SafetyConfig.max_acceleration and PREDICTION_MARGIN_RATE_WITH_SAFETY
    "off:",
    "accel5_margin0.2:max_acceleration=5.0,sampler.prediction_margin_rate=0.2",
    "margin0.2:sampler.prediction_margin_rate=0.2",
    "accel5_tau1.5_margin0.2:max_acceleration=5.0,look_ahead=1.5,sampler.prediction_margin_rate=0.2",
    "tau1.5_margin0.2:look_ahead=1.5,sampler.prediction_margin_rate=0.2",
    "margin0.1:sampler.prediction_margin_rate=0.1",
    "default:",
    "neigh12:human_neighbours=12",
    "hmargin0.2:human_margin=0.2",
)


def parse_variant(text: str, defaults, sampler_defaults) -> tuple[str, dict | None, dict]:
    """'name:field=value,...' -> (name, SafetyConfig overrides, SamplerConfig overrides); a field
    'sampler.X' sets SamplerConfig.X; a name starting with 'off' runs without the layer (overrides None)."""
    name, sep, body = text.partition(":")
    if not sep or not name:
        raise SystemExit(f"--variant {text}: expected NAME:FIELD=VALUE,...")
    overrides, sampler = {}, {}
    for item in filter(None, body.split(",")):
        field, eq, value = item.partition("=")
        target, source, field = ((sampler, sampler_defaults, field[len("sampler."):]) if field.startswith("sampler.")
                                 else (overrides, defaults, field))
        if not eq or not hasattr(source, field):
            raise SystemExit(f"--variant {text}: {item!r} is not FIELD=VALUE with FIELD a SafetyConfig field "
                             "(or sampler.FIELD a SamplerConfig field)")
        current = getattr(source, field)
        target[field] = parse_value(field, value, 0.0 if current is None else current)
    return name, (None if name.startswith("off") else overrides), sampler


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=16)
    ap.add_argument("--robots", type=int, default=15)
    ap.add_argument("--map", default="empty")
    ap.add_argument("--predictor", default="constant_velocity", choices=("perfect", "constant_velocity"))
    ap.add_argument("--variant", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--keep", default=None, help="keep (and resume) each cell's run folder under this directory")
    ap.add_argument("--out", default=str(common.RESULTS / "tune_safety.json"))
    ap.add_argument("--report-only", action="store_true", help="with --keep: recompute the rows from the kept cells")
    args = ap.parse_args()
    if args.report_only and not args.keep:
        ap.error("--report-only needs --keep DIR")
    if args.seed == 0:
        ap.error("--seed 0 is the evaluation seed; tune on another")
    info = common.machine_info()
    rows = []
    keep = Path(args.keep) if args.keep else None
    with tempfile.TemporaryDirectory() as tmp:
        for text in args.variant:
            base_opt = ev.EvalOptions(map=args.map, robots=args.robots, trials=args.trials, crowd="ucy",
                                      predictor=args.predictor, seed=args.seed)
            base = ev.eval_plan_config(base_opt)
            name, overrides, sampler = parse_variant(text, base.safety, base.sampler)
            opt = dataclasses.replace(base_opt, safety="off" if overrides is None else "on")
            config = ev.eval_plan_config(opt)
            if overrides:
                config = dataclasses.replace(config, safety=dataclasses.replace(config.safety, **overrides))
            if sampler:
                config = dataclasses.replace(config, sampler=dataclasses.replace(config.sampler, **sampler))
            folder = (keep if keep else Path(tmp)) / f"{args.predictor}_{args.robots}_{name}"
            before = common.load_average()
            t0 = time.perf_counter()
            if not args.report_only:
                ev.run_eval(opt, folder, config=config, progress=False)
            elif not (folder / "trials.npz").exists():
                raise SystemExit(f"--report-only: {folder} holds no finished run")
            elif ev._comparable(ev._saved_plan_config(folder / "plan_config.json")) != ev._comparable(config):
                raise SystemExit(f"--report-only: {folder} ran another configuration than variant {text!r}")
            # from the stored trajectories, so metrics added since a kept cell ran are included
            s = ev.recompute_summary(folder / "trials.npz")
            ran = json.loads((folder / "plan_config.json").read_text())  # what the cell actually ran with
            row = {"variant": name, "overrides": overrides, "sampler_overrides": sampler,
                   "ran_with": {"safety": ran.get("safety"),
                                "prediction_margin_rate": ran["sampler"]["prediction_margin_rate"]},
                   "wall_s": None if args.report_only else time.perf_counter() - t0,
                   "loadavg_before": before, "loadavg_after": common.load_average(),
                   **{k: s.get(k) for k in ("rr", "rh", "rh_full", "rh_seen", "ro", "sr", "sr_full", "gr", "tp", "acc",
                                            "arrival", "walkers", "min_human_distance")}}
            rows.append(row)
            print(json.dumps(common.clean(row)), flush=True)
    result = {"seed": args.seed, "trials": args.trials, "robots": args.robots, "map": args.map,
              "predictor": args.predictor, "rows": rows,
              "machine": common.machine_with_load(info), "command": "python eval/tune_safety.py " + " ".join(sys.argv[1:])}
    common.write_json(args.out, common.clean(result))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
