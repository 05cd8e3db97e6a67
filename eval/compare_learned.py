"""Learned vs constant-velocity prediction (issue 13), cell by cell, at the same safety setting.

    python eval/compare_learned.py [--tables eval/results/tables] [--out eval/results/tables/COMPARISON_learned.md]

Reads the finished cells of ``eval/run_tables.py`` (each cell's ``summary.json``):
``after_bounds_fix/mrrd/<predictor>/safety_<on|off>_k16_ucy_walk_smooth_relief_yield/`` (the walk-in
replay with today's default planner), ``mrrd/<predictor>/safety_<on|off>_k16_ucy_walk_smooth/`` (the
same before the arrival aids and the workspace fix) and ``mrrd/<predictor>/safety_<on|off>_k16_ucy/``
(the recorded-entry replay, history) for the
learned, learned-blend, constant-velocity and perfect predictors, and marks for each learned cell whether the
issue's planning target holds there (R-H lower than with constant velocity and SR not lower). A
cell not run yet prints "-".
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import common
from compare_safety import CELLS

COLUMNS = (("rh", "R-H", 2), ("rh_full", "R-H full", 2), ("rh_seen", "R-H seen", 2), ("sr", "SR", 2), ("rr", "R-R", 2),
           ("ro", "R-O", 2), ("gr", "GR (m)", 2), ("arrival", "arrived", 2), ("tp", "T_P (s)", 2),
           ("frac_over_budget", "over budget", 2))
PREDICTORS = ("learned", "learned_blend", "constant_velocity", "perfect")
LEARNED = ("learned", "learned_blend")  # the rows the target is checked on
# (variant suffix, heading, about, sub-folder of --tables holding the sets)
SECTIONS = (
    ("ucy_walk_smooth_relief_yield", "Walk-in replay, today's default planner",
     "The walk-in replay with the planner as it is now: the smooth motion, the final approach, the side step, "
     "the goal relief and the parked yield (the arrival aids, default since 2026-12-25) and the workspace fix "
     "(5ecf1d6). Folders under `after_bounds_fix/`: `python eval/run_tables.py --predictor "
     "{learned,learned_blend,constant_velocity,perfect} --replay-entry walk [--safety off] --out "
     "eval/results/tables/after_bounds_fix` (perfect prediction was run with the layer on only).",
     "after_bounds_fix"),
    ("ucy_walk_smooth", "Walk-in replay, the planner before the arrival aids",
     "`--replay-entry walk` (walkers enter from beyond the map's bounds or from behind an obstacle), the smooth "
     "motion, the final approach and the side step, without the arrival aids and before the workspace fix "
     "(the default until 2026-12-25): `python eval/run_tables.py --predictor {learned,constant_velocity,perfect} "
     "--replay-entry walk --goal-relief off --parked-yield off [--safety off]`.", ""),
    ("ucy", "Recorded-entry replay (history)",
     "Walkers appear where the recording first saw them; the sharp motion, before the final approach and the "
     "side step (folders `safety_{on,off}_k16_ucy`).", ""),
)


def load(tables: Path, predictor: str, safety: str, cell: str, crowd: str = "ucy") -> dict | None:
    f = tables / "mrrd" / predictor / f"safety_{safety}_k16_{crowd}" / cell / "summary.json"
    return json.loads(f.read_text()) if f.exists() else None


def fmt(s, key, nd):
    return "-" if s is None or s.get(key) is None else f"{s[key]:.{nd}f}"


def verdict(learned, cv) -> str:
    if learned is None or cv is None:
        return "-"
    return "yes" if learned["rh"] < cv["rh"] and learned["sr"] >= cv["sr"] else "no"


def table(tables: Path, safety: str, crowd: str = "ucy") -> tuple[list[str], dict[str, tuple[int, int]]]:
    """The section's rows and, per learned predictor, (cells where the target is met, cells run)."""
    lines = ["| cell | predictor | " + " | ".join(c[1] for c in COLUMNS) + " | target met |",
             "|---|---|" + "---:|" * len(COLUMNS) + "---|"]
    counts = {p: [0, 0] for p in LEARNED}
    for cell, label in CELLS:
        rows = {p: load(tables, p, safety, cell, crowd) for p in PREDICTORS}
        verdicts = {p: verdict(rows[p], rows["constant_velocity"]) for p in LEARNED}
        for p, v in verdicts.items():
            counts[p][0] += v == "yes"
            counts[p][1] += v != "-"
        for p in PREDICTORS:
            if rows[p] is None and p == "learned_blend":
                continue  # a section run before the blend existed: no empty row
            lines.append(f"| {label} | {p.replace('_', ' ')} | " + " | ".join(fmt(rows[p], k, nd) for k, _, nd in COLUMNS)
                         + f" | {verdicts.get(p, '')} |")
    return lines, {p: tuple(c) for p, c in counts.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tables", default=str(common.RESULTS / "tables"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    tables = Path(args.tables)
    out = Path(args.out) if args.out else tables / "COMPARISON_learned.md"
    text = ["# Learned vs constant-velocity prediction, cell by cell", "",
            "50 trials per cell, evaluation seed 0, the paper's Tables I-IV cells, UCY replay (zara1, zara2, univ: "
            "scenes the bundled predictor never trained on), K = 16 steps executed per plan. learned: "
            "`--predictor learned` (the bundled predictor's point prediction, mrrd_jax.world.learned; prediction "
            "margin 0.2 m/s with the safety layer off, 0 with it on, as for constant velocity: "
            "mrrd_jax.evaluation.PREDICTION_MARGIN_RATE[_WITH_SAFETY]); learned blend: `--predictor learned_blend` "
            "(constant velocity + 0.5 x (the point prediction - constant velocity), the share chosen on held-out "
            "training scenes by eval/predictor_holdout.py; the same margins); perfect: the oracle, for reference. R-H / SR in the paper's window (until the "
            "last robot arrives), R-H full over the whole timeline, R-H seen: collisions with humans seen for more "
            "than 0.2 s. Target met: R-H lower than with constant velocity and SR not lower (issue 13). T_P grows "
            "with the machine's load (each folder's machine_load.json).", ""]
    for crowd, heading, about, sub in SECTIONS:
        text += [f"## {heading}", "", about, ""]
        for safety in ("on", "off"):
            lines, counts = table(tables / sub if sub else tables, safety, crowd)
            met = "; ".join(f"{p.replace('_', ' ')}: {m} of {d} cells run" for p, (m, d) in counts.items() if d)
            text += [f"### Safety layer {safety}", "", f"Target met: {met or 'no cell run'}.", ""] + lines + [""]
    text += ["Regenerate: `python eval/compare_learned.py`."]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(text) + "\n")
    print(out)


if __name__ == "__main__":
    main()
