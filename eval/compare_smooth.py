"""Smooth motion (issue 14): the tables before and after, cell by cell, beside ORCA.

    python eval/compare_smooth.py [--tables eval/results/tables] [--out eval/results/tables/COMPARISON_smooth.md]

Reads the finished cells of ``eval/run_tables.py`` (each cell's ``summary.json``):
``mrrd/<predictor>/safety_on_k16_ucy/`` (the default motion), ``mrrd/<predictor>/safety_on_k16_ucy_smooth/``
(the same cells and trials with ``--motion smooth``, :func:`mrrd_jax.config.smooth_motion`) and
``orca/perfect/ucy/``, for perfect and constant-velocity prediction. Where a
folder was written before the per-step convention and the 99th percentile existed, they are
computed from its ``trials.npz`` with :func:`mrrd_jax.metrics.smoothness` (the same definitions)
and marked with a star. A cell not run yet prints "-".
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import common
from compare_safety import CELLS

HUMANS_ACC = 0.19  # m/s^2, the replayed humans' own mean |acceleration| (issue 14)
PAPER_ACC_STEP = 0.046  # m/s per step, the paper's Acc in its public code's convention
COLUMNS = (("rh", "R-H", 2), ("rh_full", "R-H full", 2), ("sr", "SR", 2), ("gr", "GR (m)", 2), ("arrival", "arrived", 2),
           ("tp", "T_P (s)", 1), ("acc", "Acc (m/s^2)", 2), ("acc_step", "Acc/step (m/s)", 3),
           ("acc_p99", "p99 (m/s^2)", 2), ("jerk", "jerk (m/s^3)", 1), ("max_speed", "max speed (m/s)", 2))


def load(folder: Path, cell: str) -> dict | None:
    """The cell's summary with acc_step / acc_p99 filled from trials.npz when it lacks them ('*' marks those)."""
    f = folder / cell / "summary.json"
    if not f.exists():
        return None
    s = json.loads(f.read_text())
    if s.get("acc_p99") is None and (folder / cell / "trials.npz").exists():
        from mrrd_jax.metrics import smoothness

        d = np.load(folder / cell / "trials.npz")
        dt = s.get("config", {}).get("world", {}).get("dt", 0.1)
        p99 = [float(smoothness(d["positions"][i], d["robot_mask"][i], d["arrival_step"][i], dt)[2])
               for i in range(d["positions"].shape[0])]
        s["acc_p99"] = float(np.nanmean(p99))
        s["acc_step"] = s["acc"] * dt
        s["_filled"] = True
    return s


def fmt(s, key, nd):
    if s is None or s.get(key) is None:
        return "-"
    star = "*" if s.get("_filled") and key in ("acc_p99", "acc_step") else ""
    return f"{s[key]:.{nd}f}{star}"


def table(tables: Path, predictor: str) -> list[str]:
    runs = [("default", tables / "mrrd" / predictor / "safety_on_k16_ucy"),
            ("smooth", tables / "mrrd" / predictor / "safety_on_k16_ucy_smooth"),
            ("ORCA", tables / "orca" / "perfect" / "ucy")]
    head = "| cell | run | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|---|---|" + "---:|" * len(COLUMNS)]
    for cell, label in CELLS:
        for name, folder in runs:
            s = load(folder, cell)
            lines.append(f"| {label} | {name} | " + " | ".join(fmt(s, k, nd) for k, _, nd in COLUMNS) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tables", default=str(common.RESULTS / "tables"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    tables = Path(args.tables)
    out = Path(args.out) if args.out else tables / "COMPARISON_smooth.md"
    text = ["# Smooth motion, cell by cell", "",
            "50 trials per cell, evaluation seed 0, the paper's Tables I-IV cells, UCY replay, safety layer on. "
            "default: the default motion (the safety layer's tables of issue 12); smooth: the same trials with "
            "`--motion smooth` (`mrrd_jax.config.smooth_motion`: samples retimed to start at the robot's speed, "
            "`SamplerConfig.start_acceleration` = 2 m/s^2, and a gentle return after the safety layer moved a robot, "
            "`SafetyConfig.return_time` = 0.5 s; the warm start stays off, see eval/results/tune_smooth.json). "
            "Acc: mean |a| in m/s^2 (the humans' own: "
            f"{HUMANS_ACC}); Acc/step: mean |v_(t+1) - v_t| per step, the paper's code convention (the paper "
            f"reports {PAPER_ACC_STEP}); p99: 99th percentile of per-step |a| (per trial, then the mean); max speed: "
            "the mean of per-trial maxima. * computed from the folder's trials.npz (written before the column existed). "
            "T_P grows with the machine's load (each folder's machine_load.json).", ""]
    for predictor in ("perfect", "constant_velocity"):
        text += [f"## {predictor.replace('_', ' ')} prediction", ""] + table(tables, predictor) + [""]
    text += ["Regenerate: `python eval/compare_smooth.py`."]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(text) + "\n")
    print(out)


if __name__ == "__main__":
    main()
