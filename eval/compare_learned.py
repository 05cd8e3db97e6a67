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

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import common  # noqa: E402
from compare_safety import CELLS  # noqa: E402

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
     "eval/results/tables/after_bounds_fix` (perfect prediction: the oracle, for reference, layer on and off).",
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


def figure(tables: Path, path: Path, crowd: str) -> bool:
    """Grouped bars: R-H (top) and all arrived (bottom), layer on (left) and off (right), one group per
    cell, one bar per predictor run there. Returns False (and draws nothing) when no cell is run."""
    metrics = (("rh", "R-H (paper's window)"), ("arrival", "all robots arrived"))
    data = {(s, p): [load(tables, p, s, cell, crowd) for cell, _ in CELLS] for s in ("on", "off") for p in PREDICTORS}
    if not any(r is not None for rows in data.values() for r in rows):
        return False
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True)
    width = 0.8 / len(PREDICTORS)
    for col, safety in enumerate(("on", "off")):
        for row, (key, label) in enumerate(metrics):
            ax = axes[row, col]
            for i, p in enumerate(PREDICTORS):
                rows = data[(safety, p)]
                if all(r is None or r.get(key) is None for r in rows):
                    continue  # not run with this layer setting
                values = [float("nan") if r is None or r.get(key) is None else r[key] for r in rows]
                ax.bar([c + (i - (len(PREDICTORS) - 1) / 2) * width for c in range(len(CELLS))], values, width,
                       label=p.replace("_", " "))
            ax.set_ylabel(label)
            # R-H with the layer on is a few hundredths: its own scale, or the bars vanish
            ax.set_ylim(0, 1 if key == "arrival" else max(0.1, ax.get_ylim()[1]))
            ax.grid(axis="y", alpha=0.3)
            if row == 0:
                ax.set_title(f"safety layer {safety}")
    for ax in axes[1]:
        ax.set_xticks(range(len(CELLS)))
        ax.set_xticklabels([label.replace(", ", "\n").replace("_", "\n") for _, label in CELLS], fontsize=8)
    axes[0, 0].legend(fontsize=8, loc="upper left")
    fig.suptitle("Seed 0, 50 trials per cell, walk-in UCY replay, today's default planner")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tables", default=str(common.RESULTS / "tables"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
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
    crowd0, _, _, sub0 = SECTIONS[0]
    picture = out.with_suffix(".png")
    if figure(tables / sub0 if sub0 else tables, picture, crowd0):
        text += [f"![R-H and all arrived per cell, today's default planner]({picture.name})", ""]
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
    return out


if __name__ == "__main__":
    main()
