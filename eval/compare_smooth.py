"""Smooth motion (issue 14): the tables of the smooth motion (the default) beside the sharp one and ORCA.

    python eval/compare_smooth.py [--tables eval/results/tables] [--out eval/results/tables/COMPARISON_smooth.md]

Reads the finished cells of ``eval/run_tables.py`` (each cell's ``summary.json``), for perfect and
constant-velocity prediction:

* walk-in replay (``--replay-entry walk``), the acceptance tables: ``mrrd/<predictor>/safety_on_k16_ucy_walk_smooth/``
  (the planner as it is), ``mrrd/<predictor>/safety_on_k16_ucy_walk_continuous/`` (``--motion continuous``:
  the velocity-context model), ``mrrd/<predictor>/safety_on_k16_ucy_walk_continuous_blend8/`` (the same with
  ``--join-blend 8``), ``mrrd/<predictor>/safety_on_k16_ucy_walk/`` (the same cells and trials with
  ``--motion sharp``, :func:`mrrd_jax.config.sharp_motion`, the motion before), today's default
  (``after_bounds_fix/mrrd/<predictor>/safety_on_k16_ucy_walk_smooth_relief_yield/``: the arrival aids and the
  workspace fix), the same with ``--gentle-acceleration 2.5`` (``..._gentle2.5/``, the safety layer's gentle
  acceleration limit) and ``orca/perfect/ucy_walk/``,
  with issue 14's acceptance checked cell by cell (Acc <= 0.25 m/s^2 and <= ORCA's, p99 <= 3 m/s^2, max
  speed <= 1.8 m/s; R-H and SR no worse than the sharp motion's by more than 0.02, GR no more than
  0.02 m higher);
* the reactive social-force crowd: ``mrrd/<predictor>/safety_on_k16_social_force_smooth/`` beside
  ``mrrd/<predictor>/safety_on_k16_social_force/`` (sharp), no ORCA row;
* the recorded-entry replay, history: ``mrrd/<predictor>/safety_on_k16_ucy/`` (sharp) and
  ``mrrd/<predictor>/safety_on_k16_ucy_smooth/`` (the first smooth preset: retime and gentle return only,
  before the final approach and the side step).

Where a folder was written before the per-step convention and the 99th percentile existed, they are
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


def table(runs, cells=CELLS) -> list[str]:
    """One row per (cell, run): ``runs`` is a sequence of (name, folder)."""
    head = "| cell | run | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|---|---|" + "---:|" * len(COLUMNS)]
    for cell, label in cells:
        for name, folder in runs:
            s = load(folder, cell)
            lines.append(f"| {label} | {name} | " + " | ".join(fmt(s, k, nd) for k, _, nd in COLUMNS) + " |")
    return lines


SMOOTH, CONTINUOUS, BLENDED = "smooth (default)", "continuous", "continuous, join blend 8"
TODAY, GENTLE = "today's default", "today's, gentle layer 2.5"


def walk_runs(tables: Path, predictor: str):
    mrrd = tables / "mrrd" / predictor
    return ((SMOOTH, mrrd / "safety_on_k16_ucy_walk_smooth"),
            (CONTINUOUS, mrrd / "safety_on_k16_ucy_walk_continuous"),
            (BLENDED, mrrd / "safety_on_k16_ucy_walk_continuous_blend8"),
            (TODAY, tables / "after_bounds_fix" / "mrrd" / predictor / "safety_on_k16_ucy_walk_smooth_relief_yield"),
            (GENTLE, tables / "after_bounds_fix" / "mrrd" / predictor / "safety_on_k16_ucy_walk_smooth_relief_yield_gentle2.5"),
            ("sharp", mrrd / "safety_on_k16_ucy_walk"), ("ORCA", tables / "orca" / "perfect" / "ucy_walk"))


def _yes(text: str, ok: bool) -> str:
    return f"{text} {'yes' if ok else '**no**'}"


def acceptance(tables: Path, predictor: str, run: str = SMOOTH) -> tuple[list[str], dict]:
    """Issue 14's targets per cell on the walk-in replay for ``run`` (SMOOTH, CONTINUOUS, BLENDED, TODAY or GENTLE), against the
    sharp motion (before issue 14) and ORCA; (table lines, {target: cells met})."""
    folders = dict(walk_runs(tables, predictor))
    smooth_dir, sharp_dir, orca_dir = folders[run], folders["sharp"], folders["ORCA"]
    targets = ("Acc <= 0.25", "Acc <= ORCA's", "p99 <= 3", "max speed <= 1.8", "R-H within 0.02",
               "SR within 0.02", "GR within 0.02")
    met = dict.fromkeys(targets, 0)
    ran = 0
    lines = ["| cell | " + " | ".join(targets) + " |", "|---|" + "---|" * len(targets)]
    for cell, label in CELLS:
        s, b, o = load(smooth_dir, cell), load(sharp_dir, cell), load(orca_dir, cell)
        if s is None or b is None or o is None:
            lines.append(f"| {label} | " + " | ".join("-" for _ in targets) + " |")
            continue
        checks = (
            (f"{s['acc']:.2f}", s["acc"] <= 0.25 + 1e-9),
            (f"{s['acc']:.2f} vs {o['acc']:.2f}", s["acc"] <= o["acc"] + 1e-9),
            (f"{s['acc_p99']:.1f}", s["acc_p99"] <= 3.0 + 1e-9),
            (f"{s['max_speed']:.2f}", s["max_speed"] <= 1.8 + 1e-3),
            (f"{s['rh']:.2f} vs {b['rh']:.2f}", s["rh"] <= b["rh"] + 0.02 + 1e-9),
            (f"{s['sr']:.2f} vs {b['sr']:.2f}", s["sr"] >= b["sr"] - 0.02 - 1e-9),
            (f"{s['gr']:.2f} vs {b['gr']:.2f}", s["gr"] <= b["gr"] + 0.02 + 1e-9),
        )
        ran += 1
        for target, (_, ok) in zip(targets, checks):
            met[target] += int(ok)
        lines.append(f"| {label} | " + " | ".join(_yes(text, ok) for text, ok in checks) + " |")
    return lines, {target: f"{count} of {ran}" for target, count in met.items()}


def floor_section(tables: Path) -> list[str]:
    """Acc split into the speed floor and the excess above it (:func:`diagnose.acceleration_floor`),
    walk-in replay, smooth / sharp / ORCA."""
    from diagnose import acceleration_floor

    from mrrd_jax.config import SamplerConfig

    ramp = SamplerConfig().start_acceleration  # m/s^2, the start retime of the smooth motion
    split = {}  # folder / cell -> acceleration_floor: ORCA's folder serves both predictors' tables
    text = ["## Where Acc comes from (walk-in replay)", "",
            "Acc per robot is at least its speed floor: getting up to its top speed from its first step's speed "
            "and back down to its speed at arrival, over its trip, (2 s_max - s_first - s_last) / trip, whatever "
            "the path (the sum of |a_t| dt is at least the total variation of the speed). What is above it "
            "(excess) is turning, and speeding up or slowing down more than once. Averaged like Acc. The metric's "
            "first sample is centred at the first executed step, so the step from rest into it is not counted: "
            "ORCA's robots leave at full speed in one step (s_first near s_max) and pay only for the stop; "
            f"ours speed up from rest at {ramp:g} m/s^2 (the start retime) and pay for both. With Acc <= 0.25 m/s^2 the "
            "target is below the floor of the smooth motion's own speed profile in every cell. humans: the replayed "
            "humans of the same trials over their runs (the walk-in extension adds straight, unaccelerated "
            "entries and exits, so this is lower than the recorded-entry replay's 0.21 by the same definition). "
            "`python eval/diagnose.py acceleration-floor CELL ...`.", ""]
    for predictor in ("perfect", "constant_velocity"):
        text += [f"### {predictor.replace('_', ' ')} prediction", "",
                 "| cell | run | Acc (m/s^2) | floor | excess | top speed (m/s) | trip (s) | humans' Acc |",
                 "|---|---|---:|---:|---:|---:|---:|---:|"]
        for cell, label in CELLS:
            for name, folder in walk_runs(tables, predictor):
                if not (folder / cell / "trials.npz").exists():
                    text.append(f"| {label} | {name} | - | - | - | - | - | - |")
                    continue
                if folder / cell not in split:
                    split[folder / cell] = acceleration_floor(folder / cell)
                f = split[folder / cell]
                text.append(f"| {label} | {name} | {f['acc']:.2f} | {f['floor']:.2f} | {f['excess']:.2f} | "
                            f"{f['top_speed']:.2f} | {f['trip_s']:.1f} | {f['humans']['acc']:.2f} |")
        text.append("")
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tables", default=str(common.RESULTS / "tables"))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    tables = Path(args.tables)
    out = Path(args.out) if args.out else tables / "COMPARISON_smooth.md"
    text = ["# Smooth motion, cell by cell", "",
            "50 trials per cell, evaluation seed 0, the paper's Tables I-IV cells, UCY replay, safety layer on. "
            "smooth (default): the planner as it is (mrrd_jax.config: Whittaker smoothing 50, warm start from the "
            "previous plan, samples retimed to start at the robot's speed, a gentle return after the safety layer "
            "moved a robot, the layer's 1.8 m/s); sharp: the same "
            "trials with `--motion sharp` (`mrrd_jax.config.sharp_motion`, the motion before December 2026); "
            "continuous: the same trials with `--motion continuous` (the bundled velocity-context model "
            "`mrrd_jax/assets/model_velocity`, whose samples continue the robot's velocity, and the finish's "
            "pass-by rule; `mrrd_jax.config.continuous_motion`); continuous, join blend 8: the same with "
            "`--join-blend 8` (each new segment's first 8 waypoints executed along a cubic Hermite curve from the "
            "robot's velocity into the plan, `mrrd_jax.rolling.blend_join`); today's default: the planner as it is "
            "after the arrival aids (goal relief, parked yield) and the workspace fix (tables/after_bounds_fix); "
            "today's, gentle layer 2.5: the same with `--gentle-acceleration 2.5` (the safety layer solves each step "
            "with a 2.5 m/s^2 limit first and uses its 8 m/s^2 only where that cannot keep the robot safe, "
            "SafetyConfig.gentle_acceleration). "
            "Acc: mean |a| in m/s^2 (the humans' own: "
            f"{HUMANS_ACC}); Acc/step: mean |v_(t+1) - v_t| per step, the paper's code convention (the paper "
            f"reports {PAPER_ACC_STEP}); p99: 99th percentile of per-step |a| (per trial, then the mean); max speed: "
            "the mean of per-trial maxima. * computed from the folder's trials.npz (written before the column existed). "
            "T_P grows with the machine's load (each folder's machine_load.json; planning time is compared alone on "
            "the machine in eval/results/bench_smooth.json).", ""]
    text += ["## Walk-in replay (`--replay-entry walk`): issue 14's acceptance tables", ""]
    for predictor in ("perfect", "constant_velocity"):
        text += [f"### {predictor.replace('_', ' ')} prediction", ""] + table(walk_runs(tables, predictor)) + [""]
        for run in (SMOOTH, CONTINUOUS, BLENDED, TODAY, GENTLE):
            lines, met = acceptance(tables, predictor, run)
            text += [f"Issue 14's targets, {predictor.replace('_', ' ')} prediction ({run} against sharp and ORCA; "
                     "within 0.02: R-H no more than 0.02 above the sharp motion's, SR no more than 0.02 below, GR no "
                     "more than 0.02 m above):", ""] + lines + ["",
                     "Cells meeting each target (of the cells run): " + ", ".join(f"{k}: {v}" for k, v in met.items())
                     + ".", ""]
    text += floor_section(tables)
    text += ["## Reactive social-force crowd (`--crowd social_force`)", "",
             "The humans react to the robots inside the rollout; there is no ORCA row (ORCA runs the precomputed, "
             "non-reactive crowd).", ""]
    for predictor in ("perfect", "constant_velocity"):
        mrrd = tables / "mrrd" / predictor
        text += [f"### {predictor.replace('_', ' ')} prediction", ""] + table(
            (("smooth (default)", mrrd / "safety_on_k16_social_force_smooth"),
             ("sharp", mrrd / "safety_on_k16_social_force"))) + [""]
    text += ["## Recorded-entry replay (history)", "",
             "Before the walk-in replay, the final approach and the side step: sharp is the default motion of the "
             "time; 'first smooth preset' the opt-in `--motion smooth` of then (retime and gentle return only; "
             "today's `--motion smooth` is another configuration, and a rerun into that folder is refused).", ""]
    for predictor in ("perfect", "constant_velocity"):
        mrrd = tables / "mrrd" / predictor
        text += [f"### {predictor.replace('_', ' ')} prediction", ""] + table(
            (("sharp", mrrd / "safety_on_k16_ucy"), ("first smooth preset", mrrd / "safety_on_k16_ucy_smooth"),
             ("ORCA", tables / "orca" / "perfect" / "ucy"))) + [""]
    text += ["Regenerate: `python eval/compare_smooth.py`."]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(text) + "\n")
    print(out)


if __name__ == "__main__":
    main()
