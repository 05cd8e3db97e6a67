"""MRRD with the reactive safety layer beside ORCA and beside MRRD without it, cell by cell.

    python eval/compare_safety.py [--tables eval/results/tables] [--out eval/results/tables/COMPARISON_safety.md]

Reads the finished cells of ``eval/run_tables.py`` (each cell's ``summary.json``):

* ``mrrd/<predictor>/safety_on_k16_<crowd>/`` for perfect and constant-velocity prediction, UCY
  replay and the reactive social-force crowd, the sharp motion (``--motion sharp``; the UCY ones,
  with the recorded entry, ran before the final approach and the side step existed; the
  social-force ones beside ``..._smooth``, the planner before 2026-12-25 (the arrival aids off),
  ``..._smooth_relief_yield``, the default configuration since (goal relief and parked yield on),
  ``..._sidestepoff``, without the side step, and
  ``..._finishoff``, without either);
* ``orca/perfect/ucy/`` (ORCA ignores the predictor; same UCY trials, every walker kept);
* ``mrrd/perfect/safety_off_k16_ucy/`` (MRRD without the layer on the same trials);
* ``mrrd/<predictor>/`` (the earlier runs without the layer, 24 human slots: the later walkers of
  busy windows were dropped, so those trials hold fewer people);
* ``mrrd/<predictor>/safety_on_k16_ucy_walk_smooth/`` and ``orca/perfect/ucy_walk/``: the same
  windows replayed with ``--replay-entry walk`` (walkers walk in from beyond the map's bounds
  instead of appearing where the recording first saw them), beside the recorded-entry runs, with
  issue 12's acceptance checked cell by cell; the planner before 2026-12-25 (the smooth motion, the
  layer's side step and the final approach on, the arrival aids off), ``..._walk`` (the sharp motion),
  ``..._sidestepoff`` (sharp, the layer before its side step) and ``..._finishoff`` (sharp, before both);
  ``..._smooth_relief`` is that planner with the goal relief (SamplerConfig.goal_relief),
  ``..._smooth_yield`` with the parked yield (SamplerConfig.parked_yield), ``..._smooth_relief_yield``
  with both: the default configuration since 2026-12-25.

and writes one Markdown table per crowd: R-H (the paper's window), R-H over the full timeline,
R-H counting only humans seen for more than 0.2 s, SR, SR full, all robots arrived, GR, walkers.
A cell not run yet prints "-".
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import common

CELLS = (("t1_empty_6", "empty, 6 robots"), ("t1_empty_9", "empty, 9 robots"), ("t1_empty_12", "empty, 12 robots"),
         ("t1_empty_15", "empty, 15 robots"), ("t3_empty_10", "10 robots, empty"), ("t3_simple_10", "10 robots, simple"),
         ("t3_spheres_sparse_10", "10 robots, spheres_sparse"), ("t3_spheres_10", "10 robots, spheres"))

# the walk-in constant-velocity folders of the default (the arrival aids on, since 2026-12-25), of the planner
# before (both off) and of either aid alone: (row label, folder)
SMOOTH_WALK_RUNS = (("smooth, goal relief and parked yield on (the default)",
                     "safety_on_k16_ucy_walk_smooth_relief_yield"),
                    ("smooth, parked yield on", "safety_on_k16_ucy_walk_smooth_yield"),
                    ("smooth, goal relief on", "safety_on_k16_ucy_walk_smooth_relief"),
                    ("smooth, neither (the default before 2026-12-25)", "safety_on_k16_ucy_walk_smooth"))


def _load(folder: Path, cell: str):
    f = folder / cell / "summary.json"
    return json.loads(f.read_text()) if f.exists() else None


def _fmt(s, key, nd=2):
    if s is None or s.get(key) is None:
        return "-"
    return f"{s[key]:.{nd}f}"


def table(tables: Path, crowd: str) -> list[str]:
    runs = [("MRRD + layer, constant velocity", tables / "mrrd" / "constant_velocity" / f"safety_on_k16_{crowd}"),
            ("MRRD + layer, perfect", tables / "mrrd" / "perfect" / f"safety_on_k16_{crowd}")]
    if crowd == "ucy_walk":
        runs = []
        for predictor in ("constant_velocity", "perfect"):
            name = predictor.replace("_", " ")
            runs += [(f"(the default: goal relief and parked yield on) MRRD + layer, {name}",
                      tables / "mrrd" / predictor / "safety_on_k16_ucy_walk_smooth_relief_yield"),
                     (f"(parked yield on) MRRD + layer, {name}",
                      tables / "mrrd" / predictor / "safety_on_k16_ucy_walk_smooth_yield"),
                     (f"(goal relief on) MRRD + layer, {name}",
                      tables / "mrrd" / predictor / "safety_on_k16_ucy_walk_smooth_relief"),
                     (f"(arrival aids off, the default before 2026-12-25) MRRD + layer, {name}",
                      tables / "mrrd" / predictor / "safety_on_k16_ucy_walk_smooth"),
                     (f"(sharp motion) MRRD + layer, {name}", tables / "mrrd" / predictor / "safety_on_k16_ucy_walk"),
                     (f"(sharp, side step off) MRRD + layer, {name}",
                      tables / "mrrd" / predictor / "safety_on_k16_ucy_walk_sidestepoff"),
                     (f"(sharp, final approach off, side step off) MRRD + layer, {name}",
                      tables / "mrrd" / predictor / "safety_on_k16_ucy_walk_finishoff"),
                     (f"(recorded entry, final approach off) MRRD + layer, {name}",
                      tables / "mrrd" / predictor / "safety_on_k16_ucy")]
        runs += [("ORCA", tables / "orca" / "perfect" / "ucy_walk"),
                 ("(recorded entry) ORCA", tables / "orca" / "perfect" / "ucy")]
    if crowd == "social_force":
        runs = [(f"(arrival aids off, the default before 2026-12-25) MRRD + layer, {p.replace('_', ' ')}",
                 tables / "mrrd" / p / "safety_on_k16_social_force_smooth") for p in ("constant_velocity", "perfect")]
        runs += [(f"(the default: goal relief and parked yield on) MRRD + layer, {p.replace('_', ' ')}",
                  tables / "mrrd" / p / "safety_on_k16_social_force_smooth_relief_yield")
                 for p in ("constant_velocity", "perfect")]
        runs += [(f"(sharp motion) MRRD + layer, {p.replace('_', ' ')}", tables / "mrrd" / p / "safety_on_k16_social_force")
                 for p in ("constant_velocity", "perfect")]
        runs += [(f"(sharp, {what}) MRRD + layer, {p.replace('_', ' ')}", tables / "mrrd" / p / f"safety_on_k16_social_force{suffix}")
                 for what, suffix in (("side step off", "_sidestepoff"), ("final approach off, side step off", "_finishoff"))
                 for p in ("constant_velocity", "perfect")]
    if crowd == "ucy":
        runs += [("ORCA", tables / "orca" / "perfect" / "ucy"),
                 ("MRRD, no layer, perfect", tables / "mrrd" / "perfect" / "safety_off_k16_ucy"),
                 ("MRRD, no layer, constant velocity (24 slots)", tables / "mrrd" / "constant_velocity"),
                 ("MRRD, no layer, perfect (24 slots)", tables / "mrrd" / "perfect")]
    lines = ["| cell | run | R-H | R-H full | R-H seen | SR | SR full | arrived | GR (m) | T_P (s) | walkers |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for cell, label in CELLS:
        for name, folder in runs:
            s = _load(folder, cell)
            lines.append(f"| {label} | {name} | {_fmt(s, 'rh')} | {_fmt(s, 'rh_full')} | {_fmt(s, 'rh_seen')} | "
                         f"{_fmt(s, 'sr')} | {_fmt(s, 'sr_full')} | {_fmt(s, 'arrival')} | {_fmt(s, 'gr')} | "
                         f"{_fmt(s, 'tp', 1)} | {_fmt(s, 'walkers', 1)} |")
    return lines


def missed(tables: Path) -> list[str]:
    """Why robots did not arrive, walk-in replay, constant velocity: the robots that never arrived
    in each cell sorted by ``eval/diagnose.py arrivals`` (goal taken by a human standing on it at
    the end / walked away, ending more than 1 m further from the goal than its closest approach /
    still on its way), with and without the side step."""
    from diagnose import ARRIVAL_KINDS, missed_arrivals, missing_by_trial, only_goals_taken

    runs = SMOOTH_WALK_RUNS + (("sharp", "safety_on_k16_ucy_walk"),
                               ("sharp, side step off", "safety_on_k16_ucy_walk_sidestepoff"))
    lines = ["| cell | run | all arrived | robots not arrived | " + " | ".join(ARRIVAL_KINDS)
             + " | all arrived or only goals taken missing |",
             "|---|---|---:|---:|" + "---:|" * (len(ARRIVAL_KINDS) + 1)]
    for cell, label in CELLS:
        for name, variant in runs:
            folder = tables / "mrrd" / "constant_velocity" / variant
            s = _load(folder, cell)
            if s is None or not (folder / cell / "trials.npz").exists():
                lines.append(f"| {label} | {name} | - | - | " + " | ".join("-" for _ in ARRIVAL_KINDS) + " | - |")
                continue
            found = missed_arrivals(folder / cell)
            rows = found["rows"]
            trials = missing_by_trial(rows)
            bound = (found["trials"] - len(trials) + only_goals_taken(trials)) / found["trials"]
            lines.append(f"| {label} | {name} | {_fmt(s, 'arrival')} | {len(rows)} | "
                         + " | ".join(str(sum(r["kind"] == k for r in rows)) for k in ARRIVAL_KINDS)
                         + f" | {bound:.2f} |")
    return lines


def crawls(tables: Path) -> list[str]:
    """Mid-trip crawl steps per cell by what stood there (``eval/diagnose.py stalls``), walk-in replay,
    constant velocity, the default, the planner before it and either arrival aid alone."""
    from diagnose import STALL_KINDS, stalls

    runs = SMOOTH_WALK_RUNS
    lines = ["| cell | run | crawl steps | " + " | ".join(STALL_KINDS) + " | missing, held up |",
             "|---|---|---:|" + "---:|" * (len(STALL_KINDS) + 1)]
    for cell, label in CELLS:
        for name, variant in runs:
            folder = tables / "mrrd" / "constant_velocity" / variant / cell
            if not (folder / "trials.npz").exists() or not (folder / "summary.json").exists():
                lines.append(f"| {label} | {name} | - | " + " | ".join("-" for _ in STALL_KINDS) + " | - |")
                continue
            st = stalls(folder)
            lines.append(f"| {label} | {name} | {sum(st['steps'].values())} | "
                         + " | ".join(str(st["steps"][k]) for k in STALL_KINDS) + f" | {len(st['blocked_missed'])} |")
    return lines


def _check(value, ok: bool) -> str:
    return f"{value} {'yes' if ok else '**no**'}"


def acceptance(tables: Path, crowd: str = "ucy_walk", suffix: str = "") -> list[str]:
    """Issue 12's targets cell by cell: constant velocity with the layer (R-H <= 0.05 and <= ORCA's on
    the same trials, SR >= 0.90, R-R = R-O = 0, all arrived >= 0.80); perfect prediction with the
    layer (R-H full <= 0.05; its R-H / SR within 0.02 of the same predictor's recorded-entry run is
    not a like-for-like check here, the trials differ, so it is not judged)."""
    cv = tables / "mrrd" / "constant_velocity" / f"safety_on_k16_{crowd}{suffix}"
    perfect = tables / "mrrd" / "perfect" / f"safety_on_k16_{crowd}{suffix}"
    orca = tables / "orca" / "perfect" / crowd
    lines = ["| cell | CV: R-H <= 0.05 | CV: R-H <= ORCA's | CV: SR >= 0.90 | CV: R-R = R-O = 0 | CV: arrived >= 0.80 "
             "| perfect: R-H full <= 0.05 |", "|---|---|---|---|---|---|---|"]
    for cell, label in CELLS:
        c, p, o = _load(cv, cell), _load(perfect, cell), _load(orca, cell)
        if c is None or o is None:
            lines.append(f"| {label} | - | - | - | - | - | - |")
            continue
        judged_p = "-" if p is None else _check(_fmt(p, 'rh_full'), p['rh_full'] <= 0.05 + 1e-9)
        lines.append(f"| {label} | {_check(_fmt(c, 'rh'), c['rh'] <= 0.05 + 1e-9)} | "
                     f"{_check(_fmt(c, 'rh') + ' vs ' + _fmt(o, 'rh'), c['rh'] <= o['rh'] + 1e-9)} | "
                     f"{_check(_fmt(c, 'sr'), c['sr'] >= 0.90 - 1e-9)} | "
                     f"{_check(_fmt(c, 'rr') + ' / ' + _fmt(c, 'ro'), c['rr'] == 0 and c['ro'] == 0)} | "
                     f"{_check(_fmt(c, 'arrival'), c['arrival'] >= 0.80 - 1e-9)} | "
                     f"{judged_p} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tables", default=str(common.RESULTS / "tables"))
    ap.add_argument("--out", default=str(common.RESULTS / "tables" / "COMPARISON_safety.md"))
    args = ap.parse_args()
    tables = Path(args.tables)
    lines = ["# The reactive safety layer, cell by cell", "",
             "50 trials per cell, evaluation seed 0, the paper's Tables I-IV cells. R-H / SR: robot-human collisions "
             "until the last robot arrives (the paper's window); full: over the whole 17.6 s timeline; R-H seen: only "
             "collisions that began more than 0.2 s after the human first appeared (a replayed walker appears where the "
             "recording first saw it). A '-' is a cell not run. Earlier runs without the layer replayed 24 human slots, "
             "which dropped the later walkers of busy windows (see `walkers`), and the earlier constant-velocity runs also "
             "used the former sampler (S = 10 unclipped) and a 0.2 m/s prediction margin (0 with the layer: "
             "mrrd_jax.evaluation.PREDICTION_MARGIN_RATE_WITH_SAFETY); every run with the layer keeps all walkers. "
             "T_P is wall-clock planning time per trial and grows with the machine's load (each folder's "
             "machine_load.json).", "",
             "## UCY replay", "", "These runs predate the final approach and the layer's side step.", ""] + table(
                 tables, "ucy") + [
             "", "## Reactive social-force crowd (humans pushed by the robots inside the rollout)", "",
             "The first two rows run the planner before 2026-12-25 (the smooth motion, the final approach and the "
             "layer's side step on, the arrival aids off: `--goal-relief off --parked-yield off`); '(sharp motion)' is "
             "`--motion sharp`, the motion before the smooth default; '(sharp, side step off)' also `--side-step off`, "
             "'(sharp, final approach off, side step off)' also `--finish off`; '(goal relief and parked yield on)' is "
             "the default configuration since 2026-12-25.",
             ""] + table(
                 tables, "social_force") + [
             "", "## UCY replay, walkers walking in and out (`--replay-entry walk`)", "",
             "The same windows, robots' starts and goals drawn the same way (against the humans present at the first "
             "step, walkers walking in included, so some trials' starts and goals differ): every walker is extended "
             "at its recorded "
             "entry (exit) velocity before (after) the recording, from (to) up to 2 m beyond the map's bounds or an "
             "obstacle, for at most 20 s (mrrd_jax.config.ReplayEntryConfig), instead of appearing where the "
             "annotation starts. The '(recorded entry, final approach off)' rows are the sections above, for "
             "reference (they ran before the side step too); 'sharp motion' is `--motion sharp` (the motion before the "
             "smooth default, mrrd_jax.config.sharp_motion); 'side step off' is `--side-step off` "
             "(SafetyConfig.side_step_speed = 0, the layer before it), 'final approach off' is `--finish off` "
             "(SamplerConfig.finish_speed = 0, the planner before the final approach existed); 'goal relief on' is "
             "`--goal-relief on` (near a robot's goal the guidance's human radius shrinks to each human's distance "
             "from the goal, not below the layer's 0.55 m: SamplerConfig.goal_relief); 'parked yield on' is `--parked-yield "
             "on` (a robot parked at its goal steps aside for one that needs its place: SamplerConfig.parked_yield).",
             ""] + table(
                 tables, "ucy_walk") + [
             "", "### Issue 12's acceptance on the walk-in replay, the default configuration (since 2026-12-25: the "
             "smooth motion, side step, final approach, goal relief and parked yield on)", ""] + acceptance(
                 tables, suffix="_smooth_relief_yield") + [
             "", "### The same, the default before 2026-12-25 (the arrival aids off: `--goal-relief off "
             "--parked-yield off`)", ""] + acceptance(tables, suffix="_smooth") + [
             "", "### The same, goal relief alone (`--parked-yield off`; SamplerConfig.goal_relief = the layer's "
             "human_margin, 0.1 m)", ""] + acceptance(tables, suffix="_smooth_relief") + [
             "", "### The same, parked yield alone (`--goal-relief off`; SamplerConfig.parked_yield; a '-' in the "
             "perfect column: not run)", ""] + acceptance(tables, suffix="_smooth_yield") + [
             "", "### The same, sharp motion", ""] + acceptance(tables) + [
             "", "### The same, sharp motion, side step off", ""] + acceptance(tables, suffix="_sidestepoff") + [
             "", "### Why robots did not arrive (walk-in replay, constant velocity)", "",
             "`python eval/diagnose.py arrivals CELL` per cell: 'goal taken': at the last step a human stands "
             "closer to the goal than the clearance the layer keeps (0.55 m) minus the goal tolerance (0.2 m), so no "
             "place within the tolerance can be reached; 'walked away': the robot ended more than 1 m further from its "
             "goal than its closest approach (before the side step: pushed ahead of walkers coming at it); 'on its "
             "way': neither. The last column counts a trial as arrived when every robot missing from it had its goal "
             "taken (no place within the tolerance was reachable at the end): a bound on what the planner could "
             "have done, not the metric.", ""] + missed(tables) + [
             "", "### What held up robots crawling mid-trip (walk-in replay, constant velocity)", "",
             "`python eval/diagnose.py stalls CELL` per cell: the steps at which a robot moved slower than 0.3 m/s "
             "after its first 5 steps, more than 0.5 m from its goal and before arriving, sorted by what stood there: "
             "a robot parked at its goal ahead of it (within 2 m along its way and 0.6 m across), else a human within "
             "1 m, else neither; 'missing, held up' counts the robots that never arrived and crawled 2 s or more "
             "behind a parked robot.", ""] + crawls(tables) + [
             "", "### The same, sharp motion, final approach and side step off", ""] + acceptance(
                 tables, suffix="_finishoff") + [
             "", "Regenerate: `python eval/compare_safety.py`.", ""]
    Path(args.out).write_text("\n".join(lines))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
