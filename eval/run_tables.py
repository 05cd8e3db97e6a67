"""Reproduce the structure of the paper's Tables I-IV (and Fig. 4) with `mrrd-jax eval` cells.

    python eval/run_tables.py [--trials 50] [--predictor perfect] [--planner mrrd] [--tables 1 3]
                              [--safety on|off] [--execute 4|8|16] [--crowd ucy|social_force]
                              [--scene eth,hotel,univ,zara1,zara2] [--motion smooth|sharp|continuous]
                              [--replay-entry recorded|walk] [--finish on|off] [--side-step on|off]
                              [--model DIR] [--join-blend STEPS] [--gentle-acceleration A]
                              [--out eval/results/tables]

Results go to <out>/<planner>/<predictor>/<variant>/ (one folder per cell, RESULTS.md,
machine_load.json), variant = safety_<on|off>_k<K>_<crowd>[_smooth] for the MRRD planners and <crowd>
for the baselines. ``_smooth`` names the smooth motion, the default since December 2026; the sharp
motion before it (``--motion sharp``, :func:`mrrd_jax.config.sharp_motion`) keeps the unsuffixed
names its tables were made under. With ``--scene`` the crowd part names the scenes too
(``ucy_zara1+univ``), and ``--replay-entry walk`` adds ``_walk`` to it (``ucy_walk``: the replayed
walkers walk in and out); ``--finish off`` (the planner without its final approach) adds
``_finishoff`` to an MRRD variant, ``--side-step off`` (the safety layer without its side step)
``_sidestepoff``.
(Every unsuffixed MRRD variant folder ran the sharp motion, and its Reproduce line says
``--motion sharp``. Of those, every safety-on folder but ``safety_on_k16_ucy_walk`` and
``safety_on_k16_social_force`` (perfect and constant-velocity prediction) predates the side step:
a rerun of one with the side step is refused as another plan configuration. Those two made before
it are ``..._sidestepoff`` and ``..._finishoff``, the latter also without the final approach.)
(The MRRD variant folders of the recorded-entry UCY replay, ``safety_{on,off}_k16_ucy[_smooth]``,
the learned predictor's among them, predate the final approach: they ran without it, and a rerun with it
on is refused there as another plan configuration; ``--finish off`` names a new folder.
``safety_on_k16_ucy_smooth`` ran the first, opt-in smooth preset (the start retime and the gentle
return only): today's ``--motion smooth`` is another configuration, refused there. The walk-in
``..._ucy_walk_smooth`` folders, the learned predictor's included, ran the planner as it is.)
(The folders directly under <out>/<planner>/<predictor>/ are the earlier runs, before the safety
layer, --execute and the crowd capacity sized to the scene existed: 24 human slots, which dropped
the later walkers of busy windows.)

Table I/II: empty map, 6, 9, 12, 15 robots. Table III/IV: 10 robots on empty, simple,
spheres_sparse, spheres. UCY crowds (zara1, zara2, univ; never seen in training; ``--scene``
replays others, of which eth and hotel are in the bundled model's training data), perfect or
constant-velocity prediction (ORCA uses no predictor: perfect only), seed 0 for every cell (the
sampler was tuned on seeds 100, 500 and 900 of `eval/bench_sampler.py`, never on these). Each
cell is a resumable `run_eval` folder; the script then writes `<out>/<predictor>/RESULTS.md` with
the paper's MRRD rows beside ours and the
planning-time histogram `fig4_planning_times.png`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import common
from mrrd_jax.config import BUILTIN_PREDICTORS, MOTIONS, REPLAY_ENTRIES, WorldConfig
from mrrd_jax.evaluation import PREDICTOR_FREE_PLANNERS, EvalError, EvalOptions, replay_scenes, run_eval

# the scenes the bundled model trained on (mrrd_jax/assets/model/MODEL_CARD.md): a replay of these is not unseen
TRAINING_SCENES = ("eth", "hotel", "zara3", "uni_examples")

# The paper's MRRD ("Ours") rows: Tables I-IV.
PAPER_T1 = {6: (0.00, 0.00, 1.00, 0.29), 9: (0.00, 0.04, 0.96, 0.24), 12: (0.00, 0.08, 0.92, 0.34), 15: (0.00, 0.08, 0.92, 0.37)}
PAPER_T2 = {6: (2.9, 16.3, 0.046), 9: (3.3, 16.0, 0.051), 12: (4.3, 17.4, 0.046), 15: (8.8, 17.6, 0.046)}
PAPER_T3 = {"empty": (0.00, 0.04, 0.00, 0.96, 0.50), "simple": (0.00, 0.10, 0.18, 0.72, 0.42),
            "spheres_sparse": (0.00, 0.02, 0.12, 0.88, 0.54), "spheres": (0.00, 0.10, 0.30, 0.56, 0.52)}
PAPER_T4 = {"empty": (3.7, 17.6, 0.049), "simple": (3.5, 17.6, 0.051), "spheres_sparse": (4.3, 17.6, 0.054), "spheres": (5.1, 17.4, 0.065)}


def paper_rows(planner: str):
    """The paper's rows for ``planner`` as (T1, T2, T3, T4) dicts keyed like PAPER_T1..T4 (None: not in the paper)."""
    if planner == "mrrd":
        return PAPER_T1, PAPER_T2, PAPER_T3, PAPER_T4
    import compare_planners as cp

    label = {"cobl": "CoBL-Diffusion (paper)", "mrrd_sequential": "Ours, no parallelization (paper)"}.get(planner)
    if label is None:
        return None, None, None, None

    def by(keys, table):
        return dict(zip(keys, table[label])) if label in table else None

    robots, maps = (6, 9, 12, 15), ("empty", "simple", "spheres_sparse", "spheres")
    return by(robots, cp.PAPER_T1), by(robots, cp.PAPER_T2), by(maps, cp.PAPER_T3), by(maps, cp.PAPER_T4)


def _pair(ours, paper, nd=2):
    if nd == 1 and ours is not None and ours < 0.1:  # sub-0.1 s planning times (ORCA) keep 3 decimals
        return f"{ours:.3f} / " + ("-" if paper is None else f"{paper:.1f}")
    return f"{fmt(ours, nd)} / " + ("-" if paper is None else f"{paper:.{nd}f}")


def _table(title, first, names, keys, rows, summary_of, paper_safety, paper_timing, extra=()):
    """One Markdown table: a row per entry of ``rows`` that has a summary, each cell ours / paper.

    names/keys: the safety columns and their summary keys; paper_safety / paper_timing: the
    paper's rows keyed like ``rows`` (tuples in the order of ``keys`` / (T_P, T_T, Acc)) or None;
    extra: "arrived" and/or "halted" columns (ours only).
    """
    present = [(r, summary_of(r)) for r in rows if summary_of(r)]
    if not present:
        return []
    cols = [f"{n} ours / paper" for n in names] + ["T_P (s) ours / paper", "T_T (s) ours / paper", "Acc ours / paper"]
    cols += list(extra)
    lines = [f"## {title}", "", f"| {first} | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    field = {"arrived": "arrival", "halted": "halted", "R-H full": "rh_full", "SR full": "sr_full", "R-H seen": "rh_seen",
             "walkers": "walkers"}
    for r, s in present:
        ps = paper_safety[r] if paper_safety else (None,) * len(keys)
        pt = paper_timing[r] if paper_timing else (None,) * 3
        cells = [_pair(s[k], p) for k, p in zip(keys, ps)]
        cells += [_pair(s["tp"], pt[0], 1), _pair(s["tt"], pt[1], 1), _pair(s["acc"], pt[2], 3)]
        cells += [fmt(s.get(field[e]), 1 if e == "walkers" else 2) for e in extra]
        lines.append(f"| {r} | " + " | ".join(cells) + " |")
    return lines + [""]


def cells(tables):
    if 1 in tables:
        for n in (6, 9, 12, 15):
            yield f"t1_empty_{n}", "empty", n
    if 3 in tables:
        for m in ("empty", "simple", "spheres_sparse", "spheres"):
            yield f"t3_{m}_10", m, 10


def fmt(x, nd=2):
    return "-" if x is None else f"{x:.{nd}f}"


def _human_acceleration(files) -> tuple[float, float]:
    """(mean, median) |second difference| / dt^2 of the replayed humans, where present 3 steps running."""
    import numpy as np

    from mrrd_jax.metrics import acceleration_norms

    vals = []
    for f in files:
        if not Path(f).exists():
            continue
        d = np.load(f)
        h, p = d["human_positions"], d["human_present"]  # (T, M, S, 2), (T, M, S)
        a = acceleration_norms(h, WorldConfig().dt)
        vals.append(a[p[:, :, 2:] & p[:, :, 1:-1] & p[:, :, :-2]])
    if not vals:
        return float("nan"), float("nan")
    v = np.concatenate(vals)
    return float(v.mean()), float(np.median(v))


def machine_line(summaries: dict, loads: dict) -> str:
    """The machine the cells ran on, from each cell's recorded machine block (summary.json; the
    CPU count from machine_load.json where an older block has none); this machine where no cell
    recorded one. Cells on different machines are named per machine."""
    by_machine = {}
    for name, s in summaries.items():
        info = s.get("machine")
        if info:
            by_machine.setdefault(common.describe_machine(info, loads.get(name, {}).get("cpus")), []).append(name)
    if not by_machine:
        return common.describe_machine(common.machine_info()) + " (this machine: the cells record none)"
    if len(by_machine) == 1:
        return next(iter(by_machine))
    return "; ".join(f"{desc} ({', '.join(names)})" for desc, names in by_machine.items())


def variant_name(planner: str, safety: str | None, execute: int, crowd: str, scene: str | None = None,
                 motion: str | None = "smooth", replay_entry: str = "recorded", finish: str = "on",
                 side_step: str = "on", goal_relief: str = "on", parked_yield: str = "on",
                 model: str | None = None, join_blend: int = 0, gentle_acceleration: float | None = None) -> str:
    """The folder of one table set under <out>/<planner>/<predictor>/ (``scene``: the --scene of a
    replay, None for the evaluation mix; ``motion``: the MRRD planners' --motion, named unless sharp (the
    motion of every table made before the smooth one became the default, named as they were then);
    ``replay_entry``: the --replay-entry of a replay, named unless recorded; ``finish``: the MRRD
    planners' --finish, named when off; ``side_step``: their --side-step, named when off; ``goal_relief``: their
    --goal-relief, named ``_relief`` when on (the default since 2026-12-25; every folder before it ran without);
    ``parked_yield``: their --parked-yield, named ``_yield`` when on (the same);
    ``model``: their --model, named by the directory's own name when given; ``join_blend``: their
    --join-blend, named ``_blend<N>`` when on; ``gentle_acceleration``: their --gentle-acceleration, named
    ``_gentle<A>`` when set)."""
    crowd = crowd if scene is None else f"{crowd}_{'+'.join(replay_scenes(scene))}"
    crowd += "" if replay_entry == "recorded" else f"_{replay_entry}"
    if planner.startswith("mrrd"):
        return (f"safety_{safety or 'on'}_k{execute}_{crowd}" + ("" if motion in ("sharp", None) else f"_{motion}")
                + ("" if finish == "on" else "_finishoff") + ("" if side_step == "on" else "_sidestepoff")
                + ("_relief" if goal_relief == "on" else "") + ("_yield" if parked_yield == "on" else "")
                + ("" if model is None else f"_{Path(model).name}") + (f"_blend{join_blend}" if join_blend else "")
                + ("" if gentle_acceleration is None else f"_gentle{gentle_acceleration:g}"))
    return crowd


def crowd_description(crowd: str, scene: str | None, planner: str, replay_entry: str = "recorded") -> str:
    """How RESULTS.md names the crowds of its cells."""
    entry = ("" if replay_entry == "recorded" else "; every walker walks in from beyond the map's bounds or from "
             "behind an obstacle and out again, at its recorded entry and exit velocity: --replay-entry walk")
    if crowd != "ucy":
        return "social-force crowds (10-20 humans" + (", reacting to the robots inside the rollout)"
                                                     if planner.startswith("mrrd") else ", precomputed, non-reactive)")
    if scene is None:
        return f"UCY crowds replayed (zara1, zara2, univ; every walker of a window kept{entry})"
    scenes = replay_scenes(scene)
    seen = [name for name in scenes if name in TRAINING_SCENES]
    note = f"; {', '.join(seen)} in the bundled model's training data" if seen and planner.startswith("mrrd") else ""
    return f"ETH/UCY crowds replayed ({', '.join(scenes)}; every walker of a window kept{note}{entry})"


def write_results(out: Path, summaries: dict, predictor: str, trials: int, planner: str = "mrrd",
                  safety: str | None = None, execute: int = 16, crowd: str = "ucy", scene: str | None = None,
                  motion: str | None = "smooth", replay_entry: str = "recorded", finish: str = "on",
                  side_step: str = "on", goal_relief: str = "on", parked_yield: str = "on",
                  model: str | None = None, join_blend: int = 0, gentle_acceleration: float | None = None) -> None:
    import numpy as np

    load_file = out / "machine_load.json"
    loads = json.loads(load_file.read_text()) if load_file.exists() else {}

    lines = [f"# Tables I-IV: planner `{planner}`, {predictor} prediction", "",
             "Each cell: ours / the paper's row for the same planner (\"-\": not in the paper). "
             "All planners side by side: ../../../COMPARISON_perfect.md (earlier runs).", ""]
    if predictor != "perfect" and planner.startswith("mrrd"):
        table = ("PREDICTION_MARGIN_RATE_WITH_SAFETY" if (safety or "on") == "on" else "PREDICTION_MARGIN_RATE")
        from mrrd_jax import evaluation

        rate = getattr(evaluation, table).get(predictor, 0.0)
        lines += ["The paper reports perfect prediction only: its rows are shown for reference, not as a like-for-like "
                  f"comparison. The harness sets SamplerConfig.prediction_margin_rate = {rate} m/s for this predictor "
                  f"(mrrd_jax.evaluation.{table}).", ""]
    crowd_text = crowd_description(crowd, scene, planner, replay_entry)
    setting = (f" Safety layer {safety or 'on'}, K = {execute} steps executed per plan "
               f"({execute * WorldConfig().dt:.1f} s), final approach {finish}"
               + (f", side step {side_step}" if (safety or "on") == "on" else "")
               + f", goal relief {goal_relief}, parked yield {parked_yield}"
               + (f", the join blended over {join_blend} steps (--join-blend)" if join_blend else "")
               + (f", the layer's gentle acceleration {gentle_acceleration:g} m/s^2 (--gentle-acceleration)"
                  if gentle_acceleration is not None else "")
               + "." if planner.startswith("mrrd") else "")
    lines += [
             f"{trials} trials per cell, {crowd_text}, seed 0, "
             + (("the bundled velocity-context model (`mrrd_jax/assets/model_velocity`)" if model is None else
                 f"the model in `{model}`") + ", the smooth motion with the finish's pass-by rule (--motion "
                "continuous, mrrd_jax.config.continuous_motion: SamplerConfig.finish_reach 0.5 m, finish_pass)."
                if motion == "continuous" and planner.startswith("mrrd") else
                (("bundled model, " if model is None else f"the model in `{model}`, ")
                + ("default PlanConfig (the smooth motion)." if motion in ("smooth", None) else
                 "default PlanConfig with the sharp motion of the planner before December 2026 "
                 "(--motion sharp, mrrd_jax.config.sharp_motion)."))
                if planner.startswith("mrrd") else
                "the baseline's default configuration (recorded in each cell's summary.json).") + setting,
             "R-H and SR count robot-human collisions until the last robot arrives (the paper's window); "
             "R-H full and SR full over the full recorded timeline (17.6 s), robots parked at their goals included. "
             "R-H seen: only the collisions that began more than 0.2 s after the human first appeared (a replayed "
             "walker appears where the recording first saw it, sometimes right next to a robot). "
             "walkers: people who walk through the trial (mean per trial).",
             f"Machine: {machine_line(summaries, loads)}. Paper: AMD Threadripper 3990X + RTX 3090 Ti.", ""]
    any_s = next(iter(summaries.values()), None)
    if any_s:
        lines += [f"Collision semantics: {any_s.get('collision_semantics', '')}", ""]
    paper = paper_rows(planner)
    extra = ("R-H full", "SR full", "R-H seen", "arrived", "halted", "walkers")
    lines += _table("Table I/II: empty map", "robots", ("R-R", "R-H", "SR", "GR (m)"), ("rr", "rh", "sr", "gr"), (6, 9, 12, 15),
                    lambda n: summaries.get(f"t1_empty_{n}"), paper[0], paper[1], extra=extra)
    lines += _table("Table III/IV: 10 robots, obstacle maps", "map", ("R-R", "R-H", "R-O", "SR", "GR (m)"),
                    ("rr", "rh", "ro", "sr", "gr"), ("empty", "simple", "spheres_sparse", "spheres"),
                    lambda m: summaries.get(f"t3_{m}_10"), paper[2], paper[3], extra=extra)
    human_acc = _human_acceleration([out / name / "trials.npz" for name in summaries])
    lines += ["Acc here is the mean |second difference| / dt^2 of executed positions at dt = 0.1 s up to each robot's "
              "arrival (m/s^2); the paper does not define its finite difference, and its public code differentiates at "
              "dt = 5/32 s, so the two are not directly comparable. For scale, the replayed UCY "
              f"humans of these same trials, on the same definition: mean {human_acc[0]:.3f} m/s^2, median "
              f"{human_acc[1]:.3f} m/s^2.", ""]
    hist = {}
    for name, s in summaries.items():
        if name.startswith("t1_"):
            times = [t for rec in (out / name / "trials.jsonl").read_text().splitlines() if rec.strip()
                     for t in json.loads(rec)["planning_times"] if t is not None]
            hist[f"{name.split('_')[-1]} robots"] = np.asarray(times)
    budget = execute * WorldConfig().dt  # s: the next plan is due after K executed steps
    if hist:
        from mrrd_jax.viz import planning_time_histogram

        planning_time_histogram(hist, out / "fig4_planning_times.png", budget=budget)
        lines += ["![planning times per horizon](fig4_planning_times.png)", ""]
        for k, v in hist.items():
            lines.append(f"- {k}: per-horizon planning time median {np.median(v):.2f} s, p95 {np.percentile(v, 95):.2f} s, "
                         f"{np.mean(v > budget):.1%} of horizons over the {budget:.1f} s budget (K x dt; {v.size} horizons)")
        lines.append("")
    if loads:
        cpus = sorted({v["cpus"] for v in loads.values() if v.get("cpus")})
        cores = "/".join(str(c) for c in cpus) if cpus else "?"
        lines += [f"Machine load (1-min load average before/after each cell, {cores} cores): "
                  + ", ".join(f"{k} {v['loadavg_before'][0]:.1f}/{v['loadavg_after'][0]:.1f}" for k, v in loads.items())
                  + ". T_P is wall-clock planning time and grows with load.", ""]
    flags = (f" --safety {safety or 'on'} --execute {execute}" if planner.startswith("mrrd") else "") + f" --crowd {crowd}"
    flags += "" if scene is None else f" --scene {','.join(replay_scenes(scene))}"
    flags += f" --motion {motion}" if motion not in ("smooth", None) and planner.startswith("mrrd") else ""
    flags += "" if replay_entry == "recorded" else f" --replay-entry {replay_entry}"
    flags += "" if finish == "on" or not planner.startswith("mrrd") else f" --finish {finish}"
    flags += "" if side_step == "on" or not planner.startswith("mrrd") else f" --side-step {side_step}"
    flags += "" if goal_relief == "on" or not planner.startswith("mrrd") else f" --goal-relief {goal_relief}"
    flags += "" if parked_yield == "on" or not planner.startswith("mrrd") else f" --parked-yield {parked_yield}"
    flags += "" if model is None or not planner.startswith("mrrd") else f" --model {model}"
    flags += f" --join-blend {join_blend}" if join_blend and planner.startswith("mrrd") else ""
    flags += (f" --gentle-acceleration {gentle_acceleration:g}"
              if gentle_acceleration is not None and planner.startswith("mrrd") else "")
    lines += ["Reproduce: `python eval/run_tables.py --trials %d --predictor %s --planner %s%s`." % (
        trials, predictor, planner, flags), ""]
    (out / "RESULTS.md").write_text("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--predictor", default="perfect", choices=BUILTIN_PREDICTORS)
    ap.add_argument("--planner", default="mrrd")
    ap.add_argument("--tables", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--safety", default=None, choices=("on", "off"), help="MRRD planners' safety layer (default on)")
    ap.add_argument("--execute", type=int, default=16, choices=(4, 8, 16), help="K, steps executed per plan")
    ap.add_argument("--crowd", default="ucy", choices=("ucy", "social_force"))
    ap.add_argument("--scene", default=None, help="--crowd ucy: the replayed scenes, comma-separated, from eth, hotel, "
                                                  "univ, zara1, zara2 (default: zara1,zara2,univ)")
    ap.add_argument("--motion", default=None, choices=MOTIONS,
                    help="MRRD planners' motion (default smooth; sharp: mrrd_jax.config.sharp_motion, the motion "
                         "before December 2026, whose tables keep the unsuffixed folder names)")
    ap.add_argument("--replay-entry", default="recorded", choices=REPLAY_ENTRIES,
                    help="--crowd ucy: recorded (walkers appear where the recording first saw them) or walk "
                         "(they walk in from beyond the map's bounds); the same windows")
    ap.add_argument("--finish", default="on", choices=("on", "off"),
                    help="MRRD planners' final approach (off: SamplerConfig.finish_speed = 0, the planner before it)")
    ap.add_argument("--side-step", default=None, choices=("on", "off"),
                    help="MRRD planners' safety-layer side step (off: SafetyConfig.side_step_speed = 0, the layer "
                         "before it)")
    ap.add_argument("--goal-relief", default=None, choices=("on", "off"),
                    help="MRRD planners' goal relief (SamplerConfig.goal_relief = the safety layer's human_margin; "
                         "default on since 2026-12-25; folders end in _relief when on)")
    ap.add_argument("--parked-yield", default=None, choices=("on", "off"),
                    help="MRRD planners' search lets a robot parked at its goal step aside (SamplerConfig."
                         "parked_yield; default on since 2026-12-25; folders end in _yield when on)")
    ap.add_argument("--model", default=None, help="MRRD planners: a planner directory (default: the bundled model; "
                                                  "folders end in _<its name>)")
    ap.add_argument("--join-blend", type=int, default=0, metavar="STEPS",
                    help="MRRD planners: a new segment's first STEPS waypoints follow a cubic Hermite curve from the "
                         "robot's velocity into the plan (WorldConfig.join_blend; folders end in _blend<STEPS>)")
    ap.add_argument("--gentle-acceleration", type=float, default=None, metavar="A",
                    help="MRRD planners: the safety layer's gentle acceleration limit, m/s^2 (SafetyConfig."
                         "gentle_acceleration; default off; folders end in _gentle<A>)")
    ap.add_argument("--out", default=str(common.RESULTS / "tables"))
    ap.add_argument("--report-only", action="store_true", help="rewrite RESULTS.md from the finished cells' summary.json")
    args = ap.parse_args()
    mrrd = args.planner.startswith("mrrd")
    safety = (args.safety or "on") if mrrd else args.safety
    side_step = args.side_step or "on"  # the folder name and RESULTS.md; the options keep None (resolved by run_eval)
    # the arrival aids, on by default for the MRRD planners; folder names say when on (as before they were default)
    goal_relief = args.goal_relief or ("on" if mrrd else "off")
    parked_yield = args.parked_yield or ("on" if mrrd else "off")
    motion = (args.motion or "smooth") if mrrd else args.motion  # a baseline's --motion is refused by run_eval
    if args.planner in PREDICTOR_FREE_PLANNERS and args.predictor != "perfect":
        ap.error(f"--predictor {args.predictor}: --planner {args.planner} uses no predictor; its cells are "
                 f"<out>/{args.planner}/perfect/ only")
    if args.scene is not None and args.crowd != "ucy":
        ap.error(f"--scene picks the recordings of a replay (--crowd ucy); --crowd {args.crowd} replays none")
    if args.replay_entry != "recorded" and args.crowd != "ucy":
        ap.error(f"--replay-entry sets how a replay's walkers enter (--crowd ucy); --crowd {args.crowd} replays none")
    try:
        variant = variant_name(args.planner, safety, args.execute, args.crowd, args.scene, motion,
                               args.replay_entry, args.finish, side_step, goal_relief, parked_yield,
                               args.model, args.join_blend, args.gentle_acceleration)
    except EvalError as exc:
        ap.error(str(exc))
    out = Path(args.out) / args.planner / args.predictor / variant
    report = dict(safety=safety, execute=args.execute, crowd=args.crowd, scene=args.scene, motion=motion,
                  replay_entry=args.replay_entry, finish=args.finish, side_step=side_step,
                  goal_relief=goal_relief, parked_yield=parked_yield, model=args.model,
                  join_blend=args.join_blend, gentle_acceleration=args.gentle_acceleration)
    out.mkdir(parents=True, exist_ok=True)
    summaries = {}
    loads_file = out / "machine_load.json"
    loads = json.loads(loads_file.read_text()) if loads_file.exists() else {}
    if args.report_only:
        done = {name: json.loads((out / name / "summary.json").read_text())
                for name, _, _ in cells(args.tables) if (out / name / "summary.json").exists()}
        write_results(out, done, args.predictor, args.trials, args.planner, **report)
        print(f"wrote {out / 'RESULTS.md'} ({len(done)} cells)")
        return
    for name, m, n in cells(args.tables):
        opt = EvalOptions(map=m, robots=n, trials=args.trials, crowd=args.crowd, predictor=args.predictor,
                          planner=args.planner, seed=0, safety=safety, execute=args.execute, scene=args.scene,
                          motion=args.motion, replay_entry=args.replay_entry, finish=args.finish,
                          side_step=args.side_step, goal_relief=args.goal_relief,
                          parked_yield=args.parked_yield, model=args.model, join_blend=args.join_blend,
                          gentle_acceleration=args.gentle_acceleration)
        load_before = common.load_average()
        t0 = time.perf_counter()
        try:
            summaries[name] = run_eval(opt, out / name)
        except EvalError as exc:  # a refused option (e.g. --predictor with ORCA): before any work of the cell
            ap.error(str(exc))
        wall = time.perf_counter() - t0
        ran = summaries[name]["trials_run"]
        if ran or name not in loads:  # a finished cell that only resumed keeps the record of the run that computed it
            # wall_s: this run's evaluation of the cell (compile included) and the trials it computed
            loads[name] = {"loadavg_before": load_before, "loadavg_after": common.load_average(),
                           "cpus": common.machine_info()["cpu_count"], "wall_s": wall, "trials_run": ran}
        common.write_json(loads_file, loads)
        keys = ("rr", "rh", "ro", "sr", "rh_full", "sr_full", "gr", "tp", "tt", "acc", "arrival")
        print(name, json.dumps({k: summaries[name][k] for k in keys}, default=float), flush=True)
        write_results(out, summaries, args.predictor, args.trials, args.planner, **report)


if __name__ == "__main__":
    main()
