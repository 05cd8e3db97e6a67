"""How the planner should use the learned predictor (issue 13), on a tuning seed (never seed 0).

    python eval/tune_learned.py [--seed 1000] [--trials 20] [--robots 10] [--map empty] [--safety on]
                                [--variant NAME:rule=samples,samples=6[,share=S][,model=DIR] ...] [--keep DIR]
                                [--out eval/results/tune_learned.json]

Each variant registers a predictor built with :func:`mrrd_jax.world.learned.make_learned_predictor`
(rule "samples": K hypotheses per human as extra rows, so guidance costs every hypothesis and
feasibility refuses a plan that meets any of them; rule "point": the point prediction only;
``model``: a predictor directory, default the bundled one; ``share``: a sample collides with a
human only when more than this share of its hypotheses are hit, ``SamplerConfig.human_collision_share``,
default 0 = any; ``margin``: ``SamplerConfig.prediction_margin_rate``, m/s, default the harness's
for the predictor) and runs one `run_eval` cell (UCY replay) with it. The variant ``constant_velocity`` runs the built-in predictor for reference.
Rows (R-R, R-H, full-timeline R-H, SR, GR, all-arrived, T_P, Acc, with the 1-minute load before and
after) replace earlier rows of the same (variant, robots, map, seed, safety).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import common
import jax

import mrrd_jax.evaluation as ev
from mrrd_jax.world.learned import BLEND_WEIGHT, BUNDLED_DIR, load_predictor, make_learned_predictor
from mrrd_jax.world.predictors import register_predictor

FIGURES = ("rr", "rh", "rh_full", "rh_seen", "ro", "sr", "sr_full", "gr", "arrival", "tp", "acc", "max_speed")
DEFAULT_VARIANTS = ("constant_velocity", "point:rule=point", "samples6:rule=samples,samples=6",
                    "samples3:rule=samples,samples=3")


def parse_variant(text: str) -> tuple[str, dict]:
    name, _, body = text.partition(":")
    fields = dict(item.partition("=")[::2] for item in filter(None, body.split(",")))
    unknown = set(fields) - {"rule", "samples", "model", "seed", "share", "margin", "blend"}
    if not name or unknown:
        raise SystemExit(f"--variant {text}: expected NAME:rule=samples|point|blend[,samples=K][,blend=A][,share=S]"
                         "[,margin=M][,model=DIR][,seed=S]")
    return name, fields


def register(name: str, fields: dict) -> str:
    """The predictor name a variant runs under (registered here for the learned ones)."""
    if name == "constant_velocity" and not fields:
        return name
    cfg, params = load_predictor(fields.get("model", BUNDLED_DIR))
    fn = make_learned_predictor(cfg, params, key=jax.random.PRNGKey(int(fields.get("seed", 0))),
                                samples=int(fields.get("samples", 6)), rule=fields.get("rule", "samples"),
                                blend=float(fields.get("blend", BLEND_WEIGHT)))
    registered = f"learned_{name}"
    register_predictor(registered, fn, overwrite=True)
    return registered


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--robots", type=int, default=10)
    ap.add_argument("--map", default="empty")
    ap.add_argument("--safety", default="on", choices=ev.SAFETY_CHOICES)
    ap.add_argument("--variant", nargs="+", default=list(DEFAULT_VARIANTS))
    ap.add_argument("--keep", default=None, help="keep (and resume) each cell's run folder under this directory")
    ap.add_argument("--out", default=str(common.RESULTS / "tune_learned.json"))
    args = ap.parse_args()
    if args.seed == 0:
        raise SystemExit("seed 0 is the evaluation seed: tune on another one")
    out = Path(args.out)
    machine = common.machine_info()
    for name, fields in (parse_variant(v) for v in args.variant):
        predictor = register(name, fields)
        opt = ev.EvalOptions(map=args.map, robots=args.robots, trials=args.trials, seed=args.seed, predictor=predictor,
                             safety=args.safety)
        config = ev.eval_plan_config(opt)
        if fields.get("rule", "samples") == "samples" and predictor != "constant_velocity":
            config = dataclasses.replace(config, sampler=dataclasses.replace(
                config.sampler, human_hypotheses=int(fields.get("samples", 6)),
                human_collision_share=float(fields.get("share", 0.0))))
        if "margin" in fields:
            config = dataclasses.replace(config, sampler=dataclasses.replace(
                config.sampler, prediction_margin_rate=float(fields["margin"])))
        s, load_before, load_after = common.run_cell(opt, f"{name}_{args.map}_{args.robots}_{args.safety}",
                                                     args.keep, config)
        row = {"variant": name, "fields": fields, "predictor": predictor, "robots": args.robots, "map": args.map,
               "seed": args.seed, "trials": args.trials, "safety": args.safety, **{k: s.get(k) for k in FIGURES},
               "loadavg_start": load_before[0] if load_before else None,
               "loadavg_end": load_after[0] if load_after else None}
        print(json.dumps(row), flush=True)
        common.upsert_row(out, row, ("variant", "robots", "map", "seed", "safety"), " ".join(sys.argv), machine)


if __name__ == "__main__":
    main()
