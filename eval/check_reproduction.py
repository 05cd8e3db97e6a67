"""Rerun committed evaluation cells and check that their trials reproduce bit for bit.

    python eval/check_reproduction.py eval/results/tables/mrrd/perfect/t1_empty_6 [CELL ...] \
        [--trials N] [--out eval/results/reproduction.json]

For each cell folder (one written by ``mrrd-jax eval`` / ``eval/run_tables.py``), the options
are read from its ``options.json`` and its plan configuration from ``plan_config.json`` (or, in
folders older than that file, ``summary.json``), both read as a resume reads them
(:func:`mrrd_jax.evaluation.saved_options`, :func:`mrrd_jax.evaluation.upgraded_plan_config`: an
option or field added since counts as what that run did, e.g. the sharp motion); the
first N trials (default: all) are run again through :func:`mrrd_jax.evaluation.trial_runner`
(the same per-trial function ``mrrd-jax eval`` uses) and every stored array of the trial
(executed robot positions, humans, statuses, expansions, arrival steps, map) is compared
with the cell's ``trials.npz`` for exact equality. Planning times are wall-clock and are not
compared. Writes a JSON report with the machine and load; exits 1 if any trial differs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np
from tqdm.auto import tqdm

from common import RESULTS, load_average, machine_info, write_json
from mrrd_jax.data.eth_ucy import find_data_root
from mrrd_jax.evaluation import (MRRD_PLANNERS, EvalOptions, saved_options, trial_arrays, trial_runner,
                                 upgraded_plan_config)

NOT_COMPARED = ("planning_times",)  # wall-clock seconds
# sampler fields that older summaries record and that now come from elsewhere: the value each
# must have had for today's code to mean the same thing
RETIRED_SAMPLER_FIELDS = {"u_max": ("the model's ModelConfig.u_max", lambda planner: planner.config.model.u_max)}


def recorded_config(cell: Path, opt: EvalOptions):
    """The PlanConfig a committed MRRD cell ran with (its plan_config.json, else its summary.json's
    config), None for a baseline."""
    if opt.planner not in MRRD_PLANNERS:
        return None
    from mrrd_jax.segment import default_planner

    source = cell / "plan_config.json"
    if source.is_file():
        cfg = json.loads(source.read_text())
    else:
        source = cell / "summary.json"
        cfg = json.loads(source.read_text())["config"]
    sampler = dict(cfg["sampler"])
    for name, (now, value) in RETIRED_SAMPLER_FIELDS.items():
        if name in sampler and sampler.pop(name) != value(default_planner()):
            raise SystemExit(f"{cell}: sampler.{name} = {cfg['sampler'][name]} was recorded; it is now {now}, "
                             f"{value(default_planner())}: the cell cannot be reproduced with the bundled model")
    return upgraded_plan_config({**cfg, "sampler": sampler}, where=str(source))


def check_cell(cell: Path, trials: int | None, progress: bool = True) -> dict:
    opt = EvalOptions(**saved_options(json.loads((cell / "options.json").read_text())))
    stored = np.load(cell / "trials.npz")
    runner = trial_runner(opt, config=recorded_config(cell, opt), data_root=find_data_root(opt.data))
    n = opt.trials if trials is None else min(trials, opt.trials)
    first = jax.tree.map(lambda a: a[0], runner.scenarios)
    runner.warm_up(first, runner.keys[0])  # compile once, as the evaluation does
    identical, mismatches = 0, []
    t0 = time.perf_counter()
    for i in tqdm(range(n), desc=cell.name, unit="trial", disable=not progress):
        scenario = jax.tree.map(lambda a: a[i], runner.scenarios)
        result, times = runner.run(scenario, runner.keys[i])
        fresh = trial_arrays(scenario, result, times)
        differs = {}
        for name, value in fresh.items():
            if name in NOT_COMPARED:
                continue
            old = stored[name][i]
            if old.shape != value.shape or not np.array_equal(old, value):
                diff = (float(np.max(np.abs(old.astype(np.float64) - value.astype(np.float64))))
                        if old.shape == value.shape else f"shape {old.shape} vs {value.shape}")
                differs[name] = diff
        if differs:
            mismatches.append({"trial": i, "arrays": differs})
        else:
            identical += 1
    return {"cell": str(cell), "options": dataclasses.asdict(opt), "trials_checked": n, "identical": identical,
            "mismatches": mismatches, "bit_for_bit": not mismatches, "wall_s": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cells", nargs="+", type=Path, help="committed cell folders (options.json, summary.json, trials.npz)")
    ap.add_argument("--trials", type=int, default=None, help="check only the first N trials of each cell")
    ap.add_argument("--out", type=Path, default=RESULTS / "reproduction.json")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    for cell in args.cells:
        for name in ("options.json", "trials.npz"):
            if not (cell / name).is_file():
                raise SystemExit(f"{cell}: no {name}; not a finished evaluation cell")
    report = {"command": " ".join(["python", "eval/check_reproduction.py", *sys.argv[1:]]), "machine": machine_info(),
              "cells": []}
    for cell in args.cells:
        row = check_cell(cell, args.trials, progress=not args.no_progress)
        print(f"{cell}: {row['identical']}/{row['trials_checked']} trials identical"
              + ("" if row["bit_for_bit"] else f"; first mismatch {row['mismatches'][0]}"), flush=True)
        report["cells"].append(row)
    report["load_average_at_end"] = load_average()
    report["bit_for_bit"] = all(c["bit_for_bit"] for c in report["cells"])
    write_json(args.out, report)
    print(f"wrote {args.out}")
    return 0 if report["bit_for_bit"] else 1


if __name__ == "__main__":
    sys.exit(main())
