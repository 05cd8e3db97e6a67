"""Diagnostics behind the evaluation notes, from a finished `mrrd-jax eval` folder.

    python eval/diagnose.py collisions CELL       # first robot-human collision of every R-H trial
    python eval/diagnose.py collision-causes CELL ... [--out F]  # why the safety layer did not keep it away
    python eval/diagnose.py acceleration CELL     # mean |acc| by step within the 16-step execution
    python eval/diagnose.py acceleration-floor CELL ... [--out F]  # Acc = speed floor + excess
    python eval/diagnose.py arrivals CELL         # why each robot that never arrived did not
    python eval/diagnose.py stalls CELL           # what stands ahead of robots crawling mid-trip
    python eval/diagnose.py sample-acceleration [--model DIR --out F]  # |acc| along fresh samples
    python eval/diagnose.py join-speed [--seed 1000 --trials 2 --robots 10]  # speeds at the joins, plan vs executed
    python eval/diagnose.py window-acceleration [--data D]  # |acc| of the training windows at the join
    python eval/diagnose.py goal-reach [--model DIR]  # where raw samples of urgency H end, by pinned speed

``collisions`` prints, per trial with a robot-human collision, the first colliding (robot, human,
step) at the waypoints (sub-step-only contacts are reported as such), the horizon and the robot's
segment status then, whether the human was present when that segment was planned, and (for the
constant-velocity predictor) how far the human was from its straight-line extrapolation at the
contact. ``collision-causes`` rebuilds the safety layer's problem in the second before each trial's
first contact (over the whole recorded timeline) and says whether a velocity could have kept every
constraint, or would have without the other robots or the obstacles, or not even against the
humans alone (trapped). ``acceleration`` groups |second difference| / dt^2 of the executed positions (up to
each robot's arrival) by the step's phase t mod K, and splits it into the steps the safety
layer changed, the untouched join phases and the rest (share, mean and 99th percentile of each).
``acceleration-floor`` splits Acc into the speed
floor no path with the same top speed, first-step speed and arrival speed can go below, and the
excess above it (with the humans' own, and each folder's mean top speed and trip), for one or more
folders. ``arrivals`` sorts every robot that never
arrived into: goal taken (at the last step a present human stands closer to the goal than the
clearance the robot keeps from humans, minus the goal tolerance, so no place within the tolerance
is reachable), walked away (it ended more than 1 m further from its goal than its closest
approach), or on its way; with the robot's no-feasible horizons, and the trials whose only
missing robots had their goal taken. ``stalls`` counts the steps at which a robot crawls (slower
than 0.3 m/s) mid-trip (after its first 5 steps, more than 0.5 m from its goal, not yet arrived)
and sorts them: a robot already parked at its goal stands ahead of it (within 2 m along the
direction to its goal and 0.6 m across it), else a present human within 1 m, else neither; with
the robots that never arrived and crawled at least 2 s with a parked robot ahead, and how many crawl
steps of each kind the safety layer changed (the others are the plan's own pace), and how many of the
human-within-1-m steps have one standing still (slower than 0.1 m/s over the step) ahead of the robot
(on its way, within 1 m across).
``sample-acceleration`` draws 12 robots x B
samples at 1 m/s, heading off the goal direction by ~0.5 rad or straight at it, with the default
sampler, without its smoother, and raw (no smoother, warm start or retiming), and prints |acc|
at the first waypoints and the speed of the sample each robot would take, step by step (of the bundled
model or ``--model DIR``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mrrd_jax.config import WorldConfig
from mrrd_jax.evaluation import recorded_world
from mrrd_jax.metrics import acceleration_norms
from mrrd_jax.status import STATUS_NAMES, STATUS_NO_FEASIBLE

WORLD = WorldConfig()  # sample-acceleration only; the cell commands use the world the cell recorded


def _records(cell: Path):
    return [json.loads(line) for line in (cell / "trials.jsonl").read_text().splitlines() if line.strip()]


def collisions(cell: Path) -> None:
    world = recorded_world(cell)
    k, dt = world.execute, world.dt
    rows = []
    with np.load(cell / "trials.npz") as npz:  # every trial, stacked in trial order (trials/ is not committed)
        stacked = {k: npz[k] for k in ("positions", "human_positions", "human_present", "status", "arrival_step")}
    for rec in _records(cell):
        if not rec["rh"]:
            continue
        d = {k: v[rec["trial"]] for k, v in stacked.items()}
        pos, hp, pres, status = d["positions"], d["human_positions"], d["human_present"], d["status"]
        steps = pos.shape[1]
        dist = np.linalg.norm(pos[:, None] - hp[None, :, :steps], axis=-1)
        dist = np.where(pres[None, :, :steps], dist, np.inf)
        hits = np.argwhere(dist < world.robot_human_distance)
        if len(hits) == 0:
            print(f"trial {rec['trial']}: contact between waypoints only (min {rec['min_human_distance']:.2f} m)")
            continue
        i, j, t = hits[np.argmin(hits[:, 2])]
        it = (t - 1) // k
        t0 = it * k
        seen = bool(pres[j, t0])
        err = float("nan")
        if seen:
            a, b = (t0 - 1, t0) if t0 > 0 else (0, 1)
            v = (hp[j, b] - hp[j, a]) / dt if pres[j, a] and pres[j, b] else np.zeros(2)
            err = float(np.linalg.norm(hp[j, t0] + v * (t - t0) * dt - hp[j, t]))
        rows.append(seen)
        print(f"trial {rec['trial']}: robot {i} human {j} step {t} horizon {it} "
              f"status {STATUS_NAMES[int(status[it, i])]} arrived_at {int(d['arrival_step'][i])} "
              f"human_present_at_plan {seen} cv_extrapolation_error_m {err:.2f} min_distance_m {dist[i, j].min():.2f}")
    print(f"{len(rows)} trials with a waypoint contact; human absent when planned: {rows.count(False)}")


CAUSES = ("trapped", "robots", "obstacles", "robots and obstacles", "kept")  # collision_causes' step kinds


def recorded_safety(cell: Path):
    """The SafetyConfig a folder's layer ran with: its summary.json's config read as the run that wrote it
    (:func:`mrrd_jax.evaluation.upgraded_plan_config`: a field it predates has the value of its time) and
    resolved as the rollout does (:func:`mrrd_jax.rolling.resolved_safety`); None where the layer was off."""
    from mrrd_jax.evaluation import upgraded_plan_config
    from mrrd_jax.rolling import resolved_safety

    summary = cell / "summary.json"
    return resolved_safety(upgraded_plan_config(json.loads(summary.read_text())["config"], str(summary)))


def _layer_checks(world, safety):
    """jitted (positions (N, 2), velocities (N, 2), robot_mask (N,), robot i, humans (M, S, 2), present
    (M, S), step, map) -> (4,) bool: can the layer's QP keep every constraint at that step for robot i
    with everything, without the other robots, without the obstacles, and with the humans alone?"""
    import jax
    import jax.numpy as jnp

    from mrrd_jax.safety import observe_crowd, safe_step

    def check(positions, velocities, robot_mask, i, humans, present, step, world_map):
        seen = observe_crowd(humans, present, step, world.dt)
        alone = jnp.arange(positions.shape[0]) == i
        no_obstacles = world_map.replace(circle_mask=jnp.zeros_like(world_map.circle_mask),
                                         box_mask=jnp.zeros_like(world_map.box_mask))
        kept = []
        for mask, m in ((robot_mask, world_map), (alone, world_map), (robot_mask, no_obstacles),
                        (alone, no_obstacles)):
            _, viol = safe_step(positions, velocities, positions + velocities * world.dt, mask, seen, m, safety,
                                world, safety.max_speed)
            kept.append(jnp.all(viol[i] <= 1e-4))
        return jnp.stack(kept)

    return jax.jit(check)


def collision_causes(cell: Path, window: int = 10) -> dict:
    """Why the safety layer did not keep each robot-human collision of a folder away.

    For every trial with a robot-human contact at the waypoints of its recorded timeline, the first
    one (robot i, human j, step t) is taken, and the layer's problem is rebuilt for robot i at each of
    the ``window`` steps before it, from the recorded state: every robot's position and its velocity
    over the last step, the humans as the layer observed them, the map, and the folder's
    SafetyConfig. Each step is sorted into the first of: "kept" (a velocity keeps every constraint),
    "robots" (one does once the other robots are taken away), "obstacles" (once the obstacles are),
    "robots and obstacles" (only with both gone), "trapped" (not even against the humans alone,
    within the speed and acceleration limits), with the number of steps it had been trapped right
    before the contact. A trial is labelled by its most frequent kind (ties:
    the order of :data:`CAUSES`), with ``appeared`` when the human was absent at a step of the window.
    Among a reactive social-force crowd the layer saw the simulator's velocities; the rebuild takes the
    recorded track's last-step velocities instead (``reactive_crowd`` in the result says which).
    """
    import jax.numpy as jnp

    from mrrd_jax.world.maps import Map

    world, safety = recorded_world(cell), recorded_safety(cell)
    if safety is None:
        raise SystemExit(f"{cell}: the safety layer was off (no layer to diagnose)")
    check = _layer_checks(world, safety)
    with np.load(cell / "trials.npz") as stacked:  # read each array once, not once per trial
        d = {k: stacked[k] for k in ("positions", "human_positions", "human_present", "robot_mask", "circles",
                                     "circle_mask", "boxes", "box_mask", "bounds")}
    in_window = {rec["trial"]: bool(rec["rh"]) for rec in _records(cell)}
    rows = []
    for trial in range(d["positions"].shape[0]):
        pos, hp, pres, mask = (d[k][trial] for k in ("positions", "human_positions", "human_present", "robot_mask"))
        steps = pos.shape[1]
        dist = np.linalg.norm(pos[:, None] - hp[None, :, :steps], axis=-1)
        hits = np.argwhere((dist < world.robot_human_distance) & pres[None, :, :steps] & mask[:, None, None])
        if len(hits) == 0:
            continue
        i, j, t = (int(x) for x in hits[np.argmin(hits[:, 2])])
        world_map = Map(circles=jnp.asarray(d["circles"][trial]), circle_mask=jnp.asarray(d["circle_mask"][trial]),
                        boxes=jnp.asarray(d["boxes"][trial]), box_mask=jnp.asarray(d["box_mask"][trial]),
                        bounds=jnp.asarray(d["bounds"][trial]))
        kinds = []
        for s in range(max(1, t - window), t):
            vel = (pos[:, s] - pos[:, s - 1]) / world.dt
            everything, no_robots, no_obstacles, humans_alone = np.asarray(check(
                pos[:, s], vel, mask, i, hp, pres, s, world_map))
            kinds.append("kept" if everything else "robots" if no_robots else "obstacles" if no_obstacles
                         else "robots and obstacles" if humans_alone else "trapped")
        counts = {k: kinds.count(k) for k in CAUSES}
        trapped_run = next((n for n, k in enumerate(reversed(kinds)) if k != "trapped"), len(kinds))
        label = (max(CAUSES, key=lambda k: (counts[k] > 0 and k != "kept", counts[k], -CAUSES.index(k)))
                 if kinds else "at the start")  # a contact at step 0 or 1 has no step before it to rebuild
        rows.append({"trial": trial, "robot": i, "human": j, "step": t, "in_paper_window": in_window.get(trial),
                     "label": label, "steps": counts, "trapped_before_contact": trapped_run,
                     "appeared": bool(not pres[j, max(0, t - window):t].all())})
    reactive = bool(json.loads((cell / "summary.json").read_text()).get("reactive_crowd", False))
    return {"cell": str(cell), "window_steps": window, "reactive_crowd": reactive, "trials": rows,
            "labels": {k: sum(r["label"] == k for r in rows) for k in CAUSES}}


def print_collision_causes(cells: list[Path], out: Path | None = None, window: int = 10) -> None:
    results = []
    for cell in cells:
        r = collision_causes(cell, window)
        results.append(r)
        for row in r["trials"]:
            kinds = ", ".join(f"{k} {v}" for k, v in row["steps"].items() if v)
            print(f"{cell.name} trial {row['trial']}: robot {row['robot']} human {row['human']} step {row['step']} "
                  f"{row['label']} (steps {kinds}; trapped for the last {row['trapped_before_contact']})"
                  + (" human appeared in the window" if row["appeared"] else "")
                  + ("" if row["in_paper_window"] else " after the paper's window"))
        labels = ", ".join(f"{k} {v}" for k, v in r["labels"].items())
        print(f"{cell}: {len(r['trials'])} trials with a contact; {labels}"
              + ("; reactive crowd: velocities from the recorded track, not the simulator's" if r["reactive_crowd"] else ""))
    if out is not None:
        command = f"python eval/diagnose.py collision-causes --window {window} " + " ".join(map(str, cells))
        out.write_text(json.dumps({"command": command, "cells": results}, indent=1) + "\n")


JOIN_PHASES = (1, 2, 3)  # phases of the execution counted as the join in acceleration()'s split


def acceleration(cell: Path) -> dict:
    """|acc| of the arrived robots' executed steps by phase t mod K, and where the sum of |acc| sits.

    A second difference centred at step t counts as the layer's when the safety layer changed step
    t - 1 or step t (``safety_adjusted``; a folder without it has no split). Returns ``phases``
    (per phase: mean, median, p99, ``speed_change``: the mean signed rate of change of the speed,
    m/s^2, the second difference along the mean velocity of its two steps; ``speed_part``: the mean
    of its absolute value, the part of the mean |acc| that changes the speed, not the heading;
    ``turn_part``: the mean |component across the mean velocity|, the part that turns it; the
    share of steps the layer changed, the mean of the others) and ``split`` (steps the layer changed; join phases JOIN_PHASES untouched; every other untouched
    step: each with its share of the steps, of sum |acc|, its mean, its 99th percentile (None without
    steps) and its speed and turn parts), both
    None where unknown, and ``acc``, ``speed_part``, ``turn_part``: the same over every step pooled (not
    Acc's per-robot, per-trial average, so a little different from the table's)."""
    world = recorded_world(cell)
    d = np.load(cell / "trials.npz")
    pos, arrival, mask = d["positions"], d["arrival_step"], d["robot_mask"]
    acc = acceleration_norms(pos, world.dt)
    velocity = np.diff(pos.astype(np.float64), axis=2) / world.dt  # (T, N, S-1, 2)
    mean_v = 0.5 * (velocity[:, :, 1:] + velocity[:, :, :-1])
    along = mean_v / np.maximum(np.linalg.norm(mean_v, axis=-1), 1e-9)[..., None]
    change = (velocity[:, :, 1:] - velocity[:, :, :-1]) / world.dt  # (T, N, S-2, 2) m/s^2
    speeding = np.sum(change * along, axis=-1)  # (T, N, S-2)
    turning = np.abs(change[..., 1] * along[..., 0] - change[..., 0] * along[..., 1])  # (T, N, S-2)
    centre = np.arange(acc.shape[-1]) + 1  # step index of each second difference
    changed = d["safety_adjusted"] if "safety_adjusted" in d.files else None  # (T, N, S-1)
    if changed is not None:  # (T, N, S-2): the layer changed a step this second difference spans
        changed = changed[..., :-1] | changed[..., 1:]
    values, phases, layer, tangential, normal = [], [], [], [], []
    for trial in range(pos.shape[0]):
        for r in range(pos.shape[1]):
            if not mask[trial, r] or arrival[trial, r] < 0:
                continue
            n = arrival[trial, r] - 1
            values.append(acc[trial, r, :n])
            tangential.append(speeding[trial, r, :n])
            normal.append(turning[trial, r, :n])
            phases.append(centre[:n] % world.execute)
            layer.append(np.zeros(n, bool) if changed is None else changed[trial, r, :n])
    a, phase, layer = np.concatenate(values), np.concatenate(phases), np.concatenate(layer)
    tangential, normal = np.concatenate(tangential), np.concatenate(normal)
    rows = []
    print("phase (step mod K) | mean |acc| m/s^2 | median | p99 | speed change m/s^2 | its |mean| | turn part" + (" | layer-changed steps | mean of the others"
                                                                    if changed is not None else ""))
    for p in range(world.execute):
        x, lx = a[phase == p], layer[phase == p]
        row = {"phase": p, "mean": float(x.mean()), "median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
               "speed_change": float(tangential[phase == p].mean()),
               "speed_part": float(np.abs(tangential[phase == p]).mean()),
               "turn_part": float(normal[phase == p].mean()),
               "layer_share": None if changed is None else float(lx.mean()),
               "untouched_mean": None if changed is None else float(x[~lx].mean())}
        rows.append(row)
        print(f"{p:2d} | {row['mean']:.3f} | {row['median']:.3f} | {row['p99']:.2f} | {row['speed_change']:+.3f} | {row['speed_part']:.3f} | {row['turn_part']:.3f}"
              + ("" if changed is None else f" | {row['layer_share']:.2f} | {row['untouched_mean']:.3f}"))
    overall = (f"Acc over these steps {a.mean():.3f} m/s^2 (speed part {np.abs(tangential).mean():.3f}, turn part "
               f"{normal.mean():.3f})")
    split = None
    if changed is None:
        print(overall)
    else:
        join = np.isin(phase, JOIN_PHASES)
        split = {}
        for name, sel in (("layer", layer), ("join", join & ~layer), ("other", ~join & ~layer)):
            split[name] = {"steps": float(sel.mean()), "sum_abs_acc": float(a[sel].sum() / a.sum()),
                           "mean": float(a[sel].mean()), "p99": float(np.percentile(a[sel], 99)) if sel.any() else None,
                           "speed_part": float(np.abs(tangential[sel]).mean()),
                           "turn_part": float(normal[sel].mean())}
        print(overall + "; of its steps and its sum |acc|: "
              + "; ".join(f"{label} {split[name]['steps']:.0%} of the steps, {split[name]['sum_abs_acc']:.0%} of |acc|, "
                          f"mean {split[name]['mean']:.2f}, p99 {_fmt(split[name]['p99'])} (speed part {split[name]['speed_part']:.2f}, "
                          f"turn part {split[name]['turn_part']:.2f})"
                          for name, label in (("layer", "the layer changed"),
                                              ("join", f"join phases {JOIN_PHASES[0]}-{JOIN_PHASES[-1]} untouched"),
                                              ("other", "every other step"))))
    return {"phases": rows, "split": split, "acc": float(a.mean()), "speed_part": float(np.abs(tangential).mean()),
            "turn_part": float(normal.mean())}


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _speed_floor(p: np.ndarray, dt: float) -> tuple[float, float, float] | None:
    """(mean |a| m/s^2, its speed floor m/s^2, top speed m/s) along positions p (T, 2) at dt, or None
    under 3 steps.

    The samples are Acc's: a_t = (p_{t+1} - 2 p_t + p_{t-1}) / dt^2, t = 1 .. T-2. Their sum times dt
    is at least the total variation of the speed, which is at least (s_max - s_first) + (s_max -
    s_last) for the step speeds s_t = |p_{t+1} - p_t| / dt: the floor is that divided by the span."""
    if len(p) < 3:
        return None
    s = np.linalg.norm(p[1:] - p[:-1], axis=-1) / dt
    a = acceleration_norms(p, dt)
    return float(a.mean()), float((2 * s.max() - s[0] - s[-1]) / (len(a) * dt)), float(s.max())


def acceleration_floor(cell: Path) -> dict:
    """Acc of a finished eval folder split into the part no path of the same speed profile can avoid
    and the rest.

    Per robot (up to its arrival, as Acc counts), Acc is at least the speed floor of
    :func:`_speed_floor`: getting up to its top speed from its first step's and down to its speed at
    arrival, spread over its trip. What is above the floor (``excess``) is turning and speeding up /
    slowing down more than once: the wiggle a smoother path removes. Averaged like Acc (per robot,
    per trial, then over trials). ``humans``: the same for every replayed or simulated human over
    its run in the recorded timeline (they enter the window already walking, so their floor is
    small). Also: the mean top speed and trip (s) of the robots."""
    world = recorded_world(cell)
    d = np.load(cell / "trials.npz")
    pos, arrival, mask = d["positions"], d["arrival_step"], d["robot_mask"]
    hp, present = d["human_positions"], d["human_present"]
    t_len = pos.shape[2]
    per_trial, humans, peaks, trips = [], [], [], []
    for trial in range(pos.shape[0]):
        rows = []
        for r in np.flatnonzero(mask[trial]):
            last = arrival[trial, r] if arrival[trial, r] >= 0 else t_len - 1
            got = _speed_floor(pos[trial, r, : last + 1], world.dt)
            if got is not None:
                rows.append(got[:2])
                peaks.append(got[2])
                trips.append(last * world.dt)
        if rows:
            per_trial.append(np.mean(rows, axis=0))
        for h in range(hp.shape[1]):
            seen = np.flatnonzero(present[trial, h])
            if len(seen) and np.all(present[trial, h, seen[0] : seen[-1] + 1]):  # one unbroken run
                got = _speed_floor(hp[trial, h, seen[0] : seen[-1] + 1], world.dt)
                if got is not None:
                    humans.append(got[:2])
    nothing = np.full(2, np.nan)  # no robot (or human) moved for 3 steps: no sample, as Acc's NaN
    robots = np.mean(per_trial, axis=0) if per_trial else nothing
    people = np.mean(humans, axis=0) if humans else nothing
    return {"acc": float(robots[0]), "floor": float(robots[1]), "excess": float(robots[0] - robots[1]),
            "top_speed": float(np.mean(peaks)) if peaks else float("nan"),
            "trip_s": float(np.mean(trips)) if trips else float("nan"),
            "humans": {"acc": float(people[0]), "floor": float(people[1]), "excess": float(people[0] - people[1]),
                       "count": len(humans)}}


def print_acceleration_floor(cells: list[Path], out: Path | None = None) -> None:
    rows = {}
    print("cell | Acc | floor | excess | top speed m/s | trip s | humans: Acc | floor | excess")
    for cell in cells:
        f = acceleration_floor(cell)
        rows[str(cell)] = f
        h = f["humans"]
        print(f"{cell} | {f['acc']:.3f} | {f['floor']:.3f} | {f['excess']:.3f} | {f['top_speed']:.2f} | "
              f"{f['trip_s']:.1f} | {h['acc']:.3f} | {h['floor']:.3f} | {h['excess']:.3f}")
    if out is not None:
        about = ("python eval/diagnose.py acceleration-floor CELL ... --out FILE: Acc (m/s^2, per robot up to "
                 "arrival, as summary.json) split into the speed floor (top speed reached from the first step's "
                 "speed and back to the speed at arrival, over the trip) and the excess above it; the same "
                 "for the humans of the recorded timeline")
        out.write_text(json.dumps({"about": about, "cells": rows}, indent=1) + "\n")


ARRIVAL_KINDS = ("goal taken", "walked away", "on its way")


def missed_arrivals(cell: Path) -> dict:
    """Every robot of a finished eval folder that never arrived, sorted into ARRIVAL_KINDS (see the
    module docstring): ``rows``, a list of dicts (trial, robot, kind, final / closest distance to the
    goal m, nearest human to the goal at the last step m, no-feasible horizons), with the folder's
    ``trials`` count, its ``goal_tolerance_m`` and the "goal taken" distance used,
    ``taken_within_m``."""
    world = recorded_world(cell)
    safety = json.loads((cell / "summary.json").read_text())["config"].get("safety", {})
    keep = world.robot_human_distance + (safety.get("human_margin", 0.0) if safety.get("enabled", False) else 0.0)
    taken_within = keep - world.goal_tolerance  # m: a human this close to the goal leaves no reachable place
    d = np.load(cell / "trials.npz")
    pos, goals, mask, arrival = d["positions"], d["goals"], d["robot_mask"], d["arrival_step"]
    hp, present, status = d["human_positions"], d["human_present"], d["status"]
    last = pos.shape[2] - 1
    rows = []
    for t, i in zip(*np.nonzero(mask & (arrival < 0))):
        to_goal = np.linalg.norm(pos[t, i] - goals[t, i], axis=-1)  # (S,) m
        near = np.linalg.norm(hp[t, :, last] - goals[t, i], axis=-1)
        near = float(np.where(present[t, :, last], near, np.inf).min())
        kind = ("goal taken" if near < taken_within else
                "walked away" if to_goal[-1] > to_goal.min() + 1.0 else "on its way")
        rows.append({"trial": int(t), "robot": int(i), "kind": kind, "final_m": float(to_goal[-1]),
                     "closest_m": float(to_goal.min()), "human_to_goal_m": near,
                     "no_feasible_horizons": int(np.sum(status[t, :, i] == STATUS_NO_FEASIBLE))})
    return {"rows": rows, "trials": int(pos.shape[0]), "goal_tolerance_m": world.goal_tolerance,
            "taken_within_m": taken_within}


def arrivals(cell: Path) -> None:
    missed = missed_arrivals(cell)
    rows = missed["rows"]
    print(f"goal taken: a present human within {missed['taken_within_m']:.2f} m of the goal at the last step "
          f"(the clearance the robot keeps from humans minus the goal tolerance {missed['goal_tolerance_m']:.2f} m)")
    for r in rows:
        print(f"trial {r['trial']}: robot {r['robot']} {r['kind']}: final {r['final_m']:.2f} m from its goal "
              f"(closest {r['closest_m']:.2f} m), nearest human to the goal {r['human_to_goal_m']:.2f} m, "
              f"no-feasible horizons {r['no_feasible_horizons']}")
    trials = missing_by_trial(rows)
    counts = {k: sum(r["kind"] == k for r in rows) for k in ARRIVAL_KINDS}
    print(f"{len(rows)} robots never arrived, in {len(trials)} of {missed['trials']} trials: "
          + ", ".join(f"{k} {v}" for k, v in counts.items()))
    print(f"trials whose only missing robots had their goal taken: {only_goals_taken(trials)}")


def missing_by_trial(rows: list[dict]) -> dict:
    """:func:`missed_arrivals` rows -> {trial: [kind of each robot missing from it]}."""
    trials: dict = {}
    for r in rows:
        trials.setdefault(r["trial"], []).append(r["kind"])
    return trials


def only_goals_taken(trials: dict) -> int:
    """How many trials of :func:`missing_by_trial` miss only robots whose goal was taken."""
    return sum(all(k == "goal taken" for k in kinds) for kinds in trials.values())


STALL_SPEED = 0.3  # m/s: slower than this mid-trip is a crawl
STALL_SKIP = 5  # steps: the start from rest is not a stall
STALL_GOAL = 0.5  # m: nor the final approach
AHEAD_ALONG, AHEAD_ACROSS = 2.0, 0.6  # m: "ahead on its way" box for a parked robot
HUMAN_NEAR = 1.0  # m
STALL_KINDS = ("parked robot ahead", "human within 1 m", "neither")
STANDING_SPEED = 0.1  # m/s: a human slower than this over a step stands still (stalls' standing_human_ahead)


def stalls(cell: Path) -> dict:
    """Mid-trip crawl steps of a finished eval folder, sorted into STALL_KINDS (see the module
    docstring): ``steps`` {kind: count}, ``moving_steps`` (mid-trip steps counted at all), and
    ``blocked_missed`` (trial, robot, crawl steps with a parked robot ahead) of the robots that never
    arrived and crawled at least 2 s so, and ``layer_adjusted`` {kind: count} of the crawl steps the
    safety layer changed (None for a folder that predates ``safety_adjusted``)."""
    world = recorded_world(cell)
    d = np.load(cell / "trials.npz")
    pos, goals, mask, arrival = d["positions"], d["goals"], d["robot_mask"], d["arrival_step"]
    hp, present = d["human_positions"], d["human_present"]
    n_trials, n, s, _ = pos.shape
    step = np.arange(s - 1)
    speed = np.linalg.norm(np.diff(pos, axis=2), axis=-1) / world.dt  # (T, N, S-1) m/s over step k -> k+1
    to_goal = goals[:, :, None] - pos[:, :, :-1]  # (T, N, S-1, 2)
    dist = np.linalg.norm(to_goal, axis=-1)
    arrived_by = np.where(arrival < 0, s, arrival)  # (T, N) first step at the goal (S: never)
    moving = mask[:, :, None] & (step >= STALL_SKIP) & (dist > STALL_GOAL) & (step < arrived_by[:, :, None])
    crawl = moving & (speed < STALL_SPEED)
    heading = to_goal / np.maximum(dist, 1e-9)[..., None]
    adjusted = d["safety_adjusted"] if "safety_adjusted" in d.files else None  # (T, N, S-1): the layer moved it
    counts = dict.fromkeys(STALL_KINDS, 0)
    by_layer = dict.fromkeys(STALL_KINDS, 0)
    blocked_missed = []
    standing = 0  # of the "human within 1 m" steps: one of them stands still ahead (sampler.detour_targets' case)
    for t, i in zip(*np.nonzero(crawl.any(axis=2))):
        ks = np.nonzero(crawl[t, i])[0]
        rel = pos[t, :, ks] - pos[t, i, ks][:, None]  # (k, N, 2) the others relative to robot i
        h = heading[t, i, ks]  # (k, 2) unit vectors to the goal
        along = np.einsum("knc,kc->kn", rel, h)
        across = np.abs(rel[..., 0] * h[:, None, 1] - rel[..., 1] * h[:, None, 0])
        parked = mask[t][None] & (arrived_by[t][None] <= ks[:, None]) & (np.arange(n) != i)[None]
        ahead = parked & (along > 0) & (along < np.minimum(dist[t, i, ks], AHEAD_ALONG)[:, None]) & (across < AHEAD_ACROSS)
        blocked = ahead.any(axis=1)
        hrel = hp[t][:, ks] - pos[t, i, ks][None]  # (M, k, 2) the humans relative to robot i
        near = np.linalg.norm(hrel, axis=-1)  # (M, k)
        human = (np.where(present[t][:, ks], near, np.inf) < HUMAN_NEAR).any(axis=0) & ~blocked
        h_along = np.einsum("mkc,kc->mk", hrel, h)
        h_across = np.abs(hrel[..., 0] * h[None, :, 1] - hrel[..., 1] * h[None, :, 0])
        still = present[t][:, ks] & present[t][:, ks + 1] & (
            np.linalg.norm(hp[t][:, ks + 1] - hp[t][:, ks], axis=-1) < STANDING_SPEED * world.dt)
        standing += int((human & (still & (h_along > 0) & (h_across < HUMAN_NEAR) & (near < HUMAN_NEAR)).any(axis=0)).sum())
        layer = np.zeros(len(ks), bool) if adjusted is None else adjusted[t, i, ks]
        for kind, sel in zip(STALL_KINDS, (blocked, human, ~blocked & ~human)):
            counts[kind] += int(sel.sum())
            by_layer[kind] += int((sel & layer).sum())
        if arrival[t, i] < 0 and blocked.sum() * world.dt >= 2.0:
            blocked_missed.append({"trial": int(t), "robot": int(i), "blocked_steps": int(blocked.sum())})
    return {"steps": counts, "standing_human_ahead": standing, "moving_steps": int(moving.sum()),
            "blocked_missed": blocked_missed,
            "layer_adjusted": None if adjusted is None else by_layer, "trials": int(n_trials), "dt": world.dt}


def print_stalls(cell: Path) -> None:
    st = stalls(cell)
    crawling = sum(st["steps"].values())
    print(f"{crawling} of {st['moving_steps']} mid-trip robot steps crawl (< {STALL_SPEED} m/s): "
          + ", ".join(f"{k} {v} ({v / max(crawling, 1):.0%})" for k, v in st["steps"].items()))
    print(f"of the 'human within 1 m' steps, one stands still (< {STANDING_SPEED} m/s) ahead of the robot in "
          f"{st['standing_human_ahead']} ({st['standing_human_ahead'] / max(st['steps']['human within 1 m'], 1):.0%})")
    if st["layer_adjusted"] is not None:  # the rest of each kind is the plan's own pace
        print("of them moved by the safety layer: " + ", ".join(
            f"{k} {v} ({v / max(st['steps'][k], 1):.0%})" for k, v in st["layer_adjusted"].items()))
    for r in st["blocked_missed"]:
        print(f"trial {r['trial']}: robot {r['robot']} never arrived and crawled "
              f"{r['blocked_steps'] * st['dt']:.1f} s with a parked robot ahead")


SAMPLE_STARTS = ("heading off by ~0.5 rad", "heading at the goal")
SAMPLE_SAMPLERS = (("default", {}), ("no smoothing", {"smoothing": 0.0}),
                   ("raw", {"smoothing": 0.0, "warm_start_weight": 0.0, "start_acceleration": 0.0}))


def sample_acceleration(model: str | None = None, out: Path | None = None, seed: int = 0) -> list[dict]:
    """Mean |acc| (m/s^2) centred at waypoints 1..6 and beyond, of fresh samples of a planner model.

    12 robots at 1 m/s, 8 m from their goals on the empty map, no humans, B samples each (the
    sampler's default). Two starts: the velocity's heading off the goal direction by N(0, 0.5)
    rad (the model must turn) and pointing at the goal (a smooth continuation needs no
    acceleration at the join). Three samplers: the default, the default without the smoother, and
    raw (no smoother, no warm start, no start retiming: the model's own samples). Waypoint 1 is
    the pinned velocity's, so the value centred there is the join's.
    """
    import dataclasses

    import jax
    import jax.numpy as jnp

    from mrrd_jax.config import SamplerConfig
    from mrrd_jax.planner import load_planner
    from mrrd_jax.sampler import SceneInputs, build_generate, make_query
    from mrrd_jax.world.maps import get_map

    from common import machine_info, machine_with_load, write_json

    machine = machine_info()  # at the start: its load is the load before
    planner = load_planner(model)
    rng = np.random.default_rng(seed)
    n = 12
    start = rng.uniform(-5, 5, (n, 2)).astype(np.float32)
    heading = rng.uniform(0, 2 * np.pi, n)
    goal = (start + 8 * np.stack([np.cos(heading), np.sin(heading)], 1)).clip(-9, 9).astype(np.float32)
    off = heading + rng.normal(0, 0.5, n)
    to_goal = np.arctan2(goal[:, 1] - start[:, 1], goal[:, 0] - start[:, 0])
    scene = SceneInputs(humans=jnp.zeros((0, WORLD.horizon, 2)), human_mask=jnp.zeros((0, WORLD.horizon), bool),
                        world_map=get_map("empty"))
    rows = []
    for start_name, v_heading in zip(SAMPLE_STARTS, (off, to_goal)):
        velocity = np.stack([np.cos(v_heading), np.sin(v_heading)], 1).astype(np.float32)
        query = make_query(start, goal, velocity)
        for label, changes in SAMPLE_SAMPLERS:
            cfg = dataclasses.replace(SamplerConfig(), **changes)
            batch = jax.jit(build_generate(planner.graphdef, planner.config, cfg, WORLD))(
                planner.params, jax.random.PRNGKey(1), query, scene)
            p = np.asarray(batch.paths)
            acc = acceleration_norms(p, WORLD.dt)
            mean = acc.mean(axis=(0, 1))
            chosen = p[np.arange(n), np.asarray(batch.choice)]  # (n, H, 2): the sample each robot would take
            speed = np.linalg.norm(np.diff(chosen, axis=1), axis=-1).mean(axis=0) / WORLD.dt  # (H - 1,) m/s
            rows.append({"start": start_name, "sampler": label, "overrides": changes,
                         "acc_at_waypoints_1_to_6": [round(float(a), 3) for a in mean[:6]],
                         "acc_later": round(float(mean[6:].mean()), 3),
                         "chosen_speed_by_step": [round(float(v), 3) for v in speed]})
            first = ", ".join(f"{a:.2f}" for a in mean[:6])
            print(f"{start_name}, {label}: mean |acc| centred at waypoints 1..6: {first} m/s^2; "
                  f"later waypoints {mean[6:].mean():.3f}")
            print(f"  the chosen samples' mean speed over steps 0..{len(speed) - 1} (m/s): "
                  + " ".join(f"{v:.2f}" for v in speed))
    if out is not None:
        write_json(out, {"model": str(model) if model else "bundled", "seed": seed, "robots": n,
                         "samples_per_robot": SamplerConfig().samples, "rows": rows,
                         "command": f"python eval/diagnose.py sample-acceleration"
                                    f"{' --model ' + str(model) if model else ''} --out {out}",
                         "machine": machine_with_load(machine)})
    return rows


def goal_reach(model: str | None = None, seed: int = 0, n: int = 256) -> list[dict]:
    """Where raw unguided samples of urgency H end, for goals 0.5-3 m straight ahead and the velocity
    pinned at 0, 0.7 or 1.3 m/s toward them: the median end error (m), the share ending within the
    goal tolerance, and the share overshooting (ending more than the tolerance beyond the goal along
    the way). A model that reads the pinned velocity shows it here; one that does not gives the
    same rows for every speed (the same key for each)."""
    import jax

    from mrrd_jax.planner import load_planner

    planner = load_planner(model)
    tol, rows = WORLD.goal_tolerance, []
    modes = (True, False) if planner.config.model.velocity_context else (False,)
    for shown in modes:  # a velocity-context model: with the velocity in its context, then without
        for d in (0.5, 1.0, 2.0, 3.0):
            goal = np.array([d, 0.0], np.float32)
            for v in (0.0, 0.7, 1.3):
                p = planner.sample(jax.random.PRNGKey(seed), np.zeros(2, np.float32), goal, planner.horizon, n,
                                   velocity=np.array([v, 0.0], np.float32), velocity_in_context=shown)
                end = np.linalg.norm(p[:, -1] - goal, axis=-1)
                row = {"velocity_in_context": shown, "goal_m": d, "speed_mps": v,
                       "end_error_median_m": float(np.median(end)), "within_tolerance": float(np.mean(end < tol)),
                       "overshoot": float(np.mean(p[:, -1, 0] > d + tol))}
                rows.append(row)
                print(f"{'velocity in the context, ' if shown else ''}goal {d} m, pinned {v} m/s: end error median "
                      f"{row['end_error_median_m']:.2f} m, within {tol} m {row['within_tolerance']:.2f}, "
                      f"overshoot {row['overshoot']:.2f}")
    return rows


def window_acceleration(data: str, seed: int = 0, n: int = 20000) -> list[dict]:
    """|acc| (m/s^2) of the planner's training windows at waypoints 1 (the join), 2 and later, binned by
    the heading of their first step off the direction to their goal (walkers faster than 0.5 m/s):
    how the humans the model learned from continue a velocity, against which ``sample-acceleration``
    reads the model's samples."""
    import jax

    from mrrd_jax.config import TrainedModelConfig
    from mrrd_jax.data.windows import sample_windows
    from mrrd_jax.training_data import training_banks

    cfg = TrainedModelConfig()
    bank, _, _ = training_banks(data, horizon=cfg.model.horizon, u_max=cfg.model.u_max, extra=True)
    w = sample_windows(jax.random.PRNGKey(seed), bank, n, cfg.model.horizon, cfg.model.u_max,
                       float(np.deg2rad(cfg.train.max_turn_deg)), cfg.train.balance_urgency)
    p, g, dt = np.asarray(w.paths), np.asarray(w.goals), WORLD.dt
    v = (p[:, 1] - p[:, 0]) / dt
    off = np.abs(np.angle(np.exp(1j * (np.arctan2(v[:, 1], v[:, 0])
                                      - np.arctan2(g[:, 1] - p[:, 0, 1], g[:, 0] - p[:, 0, 0])))))
    acc = acceleration_norms(p, dt)
    moving = np.linalg.norm(v, axis=1) > 0.5
    rows = []
    for lo, hi in ((0.0, 0.15), (0.15, 0.3), (0.3, 0.45), (0.45, 0.6), (0.6, 1.0), (1.0, np.pi + 0.01)):
        sel = moving & (off >= lo) & (off < hi)
        rows.append({"offset_rad": [lo, round(float(hi), 2)], "windows": int(sel.sum()),
                     "acc_join": float(acc[sel, 0].mean()), "acc_next": float(acc[sel, 1].mean()),
                     "acc_later": float(acc[sel, 5:].mean())})
        print(f"heading off the goal by {lo:.2f}-{hi:.2f} rad: {sel.sum()} windows, |acc| at the join "
              f"{acc[sel, 0].mean():.2f}, next {acc[sel, 1].mean():.2f}, later {acc[sel, 5:].mean():.2f} m/s^2")
    return rows


JOIN_STEPS = 4  # steps of a new segment whose speeds join_speeds() reports


def join_speeds(positions, planned, status, planned_flag, adjusted, arrival_step, execute: int, dt: float,
                min_speed: float = 0.5) -> dict:
    """Speeds at the clean joins of executed trials: is the change at a join in the plan or the execution?

    positions (T, N, S, 2) m executed; planned (T, I, N, H, 2) m; status (T, I, N); planned_flag (T, I);
    adjusted (T, N, S - 1) bool (the safety layer changed the step); arrival_step (T, N) (-1: never). A
    join is clean where the robot's new plan is ok (status 0, the planner ran), the layer changed none
    of the steps from two before it to the segment's end, the robot does not arrive within the segment
    (it stops at its goal while its plan goes on) and it moved faster than ``min_speed`` m/s over its
    last step. Returns
    ``joins`` (count), ``before`` (m/s, the mean speed of that last step), and the mean speed of the
    first JOIN_STEPS steps of the new segment in the plan (``plan``) and as executed (``executed``), and
    ``max_deviation_m`` (the largest |plan - executed| over those segments)."""
    pos, plan = np.asarray(positions), np.asarray(planned)
    before, plans, done, deviation = [], [], [], 0.0
    for trial in range(pos.shape[0]):
        for i in range(1, plan.shape[1]):
            t0 = i * execute
            if not planned_flag[trial, i] or t0 + execute >= pos.shape[2]:
                continue
            for r in range(pos.shape[1]):
                if status[trial, i, r] != 0 or adjusted[trial, r, max(t0 - 2, 0):t0 + execute].any():
                    continue
                if t0 < arrival_step[trial, r] <= t0 + execute:
                    continue
                last = np.linalg.norm(pos[trial, r, t0] - pos[trial, r, t0 - 1]) / dt
                if last < min_speed:
                    continue
                p, x = plan[trial, i, r, : execute + 1], pos[trial, r, t0 : t0 + execute + 1]
                before.append(last)
                plans.append(np.linalg.norm(np.diff(p, axis=0), axis=-1)[:JOIN_STEPS] / dt)
                done.append(np.linalg.norm(np.diff(x, axis=0), axis=-1)[:JOIN_STEPS] / dt)
                deviation = max(deviation, float(np.abs(p - x).max()))
    if not before:
        return {"joins": 0, "before": None, "plan": None, "executed": None, "max_deviation_m": None}
    return {"joins": len(before), "before": float(np.mean(before)), "plan": np.mean(plans, axis=0).tolist(),
            "executed": np.mean(done, axis=0).tolist(), "max_deviation_m": deviation}


def print_join_speeds(seed: int, trials: int, robots: int, map_name: str, predictor: str) -> dict:
    """:func:`join_speeds` of ``trials`` compiled rollouts with the default configuration (social-force
    crowd, ``predictor``), seeds of the scenarios and keys from ``seed`` (a tuning seed, not 0)."""
    import jax

    from mrrd_jax import load_planner, make_scenarios, rollout
    from mrrd_jax.config import PlanConfig

    config, planner = PlanConfig(), load_planner()
    scenarios = make_scenarios(seed, trials, robots, map_name, "social_force")
    outs = [rollout(jax.tree.map(lambda a: a[k], scenarios), planner, key=jax.random.PRNGKey(seed + k), config=config,
                    predictor=predictor) for k in range(trials)]
    stack = lambda name: np.stack([np.asarray(getattr(o, name)) for o in outs])  # noqa: E731
    got = join_speeds(stack("positions"), stack("planned"), stack("status"), stack("planned_flag"), stack("adjusted"),
                      stack("arrival_step"), config.world.execute, config.world.dt)
    print(f"{got['joins']} clean joins of moving robots ({trials} trials, {robots} robots, {map_name}, {predictor}, "
          f"seed {seed}): the last executed step {got['before']:.3f} m/s; the new segment's first {JOIN_STEPS} steps "
          f"planned {' '.join(f'{v:.3f}' for v in got['plan'])}, executed {' '.join(f'{v:.3f}' for v in got['executed'])} "
          f"m/s; largest |plan - executed| {got['max_deviation_m']:.3f} m")
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("collisions", "collision-causes", "acceleration", "acceleration-floor", "arrivals",
                                     "stalls", "sample-acceleration", "window-acceleration", "goal-reach", "join-speed"))
    ap.add_argument("cell", nargs="*", help="a finished eval folder (trials.jsonl and trials.npz); "
                                            "acceleration-floor and collision-causes take several")
    ap.add_argument("--out", default=None, help="acceleration-floor, collision-causes, sample-acceleration: also "
                                                "write the rows to this JSON file")
    ap.add_argument("--window", type=int, default=10, help="collision-causes: steps before the contact to rebuild")
    ap.add_argument("--model", default=None, help="sample-acceleration, goal-reach: a planner directory (default: the "
                                                  "bundled model)")
    ap.add_argument("--data", default=None, help="window-acceleration: the ETH/UCY folder (default: MRRD_DATA or "
                                                 "../shared/data/eth_ucy)")
    ap.add_argument("--seed", type=int, default=1000, help="join-speed: the scenarios' seed (a tuning seed; never 0)")
    ap.add_argument("--trials", type=int, default=2, help="join-speed: compiled rollouts to run")
    ap.add_argument("--robots", type=int, default=10, help="join-speed: robots per trial")
    ap.add_argument("--map", default="empty", help="join-speed: the map")
    ap.add_argument("--predictor", default="constant_velocity", help="join-speed: the planner's predictor")
    args = ap.parse_intermixed_args()  # options may come before the folders too
    if args.what == "join-speed":
        print_join_speeds(args.seed, args.trials, args.robots, args.map, args.predictor)
        return
    if args.what == "goal-reach":
        goal_reach(args.model)
        return
    if args.what == "window-acceleration":
        from mrrd_jax.data.eth_ucy import find_data_root

        root = find_data_root(args.data)
        if root is None:
            ap.error("window-acceleration: no ETH/UCY data folder found (pass --data)")
        window_acceleration(str(root))
        return
    if args.what == "sample-acceleration":
        sample_acceleration(args.model, None if args.out is None else Path(args.out))
        return
    several = ("acceleration-floor", "collision-causes")
    if not args.cell or (len(args.cell) > 1 and args.what not in several):
        wanted = "one or more eval folders" if args.what in several else "one eval folder"
        ap.error(f"{args.what} needs {wanted}")
    cells = [Path(c) for c in args.cell]
    for cell in cells:
        if not (cell / "trials.npz").exists():
            ap.error(f"{cell}: no trials.npz (not a finished eval folder)")
    if args.what == "acceleration-floor":
        print_acceleration_floor(cells, None if args.out is None else Path(args.out))
        return
    if args.what == "collision-causes":
        if args.window < 1:
            ap.error(f"--window must be >= 1 step, got {args.window}")
        print_collision_causes(cells, None if args.out is None else Path(args.out), args.window)
        return
    {"collisions": collisions, "acceleration": acceleration, "arrivals": arrivals,
     "stalls": print_stalls}[args.what](cells[0])


if __name__ == "__main__":
    main()
