"""Soak test of the compiled, vmapped rollout: many random trials, count what goes wrong.

    python eval/soak.py [--trials 1000] [--chunk 5] [--robots 1 15] [--robot-slots bucket|max]
                        [--maps M ...] [--crowds C ...] [--predictors P ...] [--safety on|off]
                        [--samples B] [--steps S] [--max-expansions E] [--seed 0] [--data DIR]
                        [--out eval/results/soak.json] [--log FILE.jsonl] [--no-progress]

Settings: maps (default the 4 built-in ones: empty, simple, spheres, spheres_sparse) x crowds
(default: ucy when the ETH/UCY folder is found, social_force always) x predictors (default
perfect and constant_velocity); --trials are split over the settings as evenly as they go (the
first settings get one more). Each chunk of up to --chunk trials is one ``make_scenarios`` call
(its own seed; 10-20 humans; one robot count for the chunk, drawn uniformly from --robots) and
one call of a compiled ``make_rollout_batch`` function; chunks run round-robin over the settings
(a partial run covers every setting).

What runs is what the evaluation runs for MRRD today: the plan configuration of
``mrrd_jax.evaluation.eval_plan_config`` per predictor (the safety layer on, the prediction margin
of PREDICTION_MARGIN_RATE_WITH_SAFETY; --samples / --steps / --max-expansions override), the
social-force crowd reactive (simulated inside the rollout, pushed by the robots), the UCY replay
with every walker kept.

Shapes, so that compiles stay few: ONE jitted rollout function per predictor, reused for every
chunk; it compiles once per (crowd kind, robot slots, human slots). Robot slots: the bucket
4 / 8 / 16 of the chunk's robot count (``segment.robot_capacity``; ``--robot-slots max``: every
chunk padded to the bucket of the largest count). Human slots: social_force 24
(SOCIAL_FORCE_CAPACITY); ucy one capacity for the whole soak, the 16-multiple that holds the
busiest candidate window of the chosen maps (``crowds.capacity_bucket``; 64 for the built-in maps),
so no walker is dropped and no window asks for a new shape. A chunk is padded to --chunk trials
(``pad_trials``). With the defaults: 2 predictors x 2 crowds x 3 buckets = 12 programs, each
compiled once per process (the persistent compilation cache makes a resume load them).

Per trial it records: an exception in its chunk (scenario, rollout or metrics; the whole chunk
counts as failed), non-finite executed or planned positions, a "teleport" (an executed step
faster than 3 m/s), a NaN metric (any NaN in ``batch_rollout_metrics``'s dict other than the
untimed tp / frac_over_budget and an arrival_speed with no robot arrived; an infinite value other
than the documented ones: min_human_distance(_full) without humans, min_robot_distance with one
robot), the number of real-robot steps the safety layer adjusted, and the metrics.

Kill-safe and resumable: every finished chunk is appended as one JSON line to the log (--log,
default --out with the suffix .jsonl), flushed and fsynced; the first line holds the soak's
options and configuration. A rerun with the same options skips the chunks the log holds (other
options are refused with the keys that differ); a torn last line (a kill while writing it) is
dropped with a warning and its chunk runs again. After every chunk the summary (--out) is
rewritten atomically from the whole log: counts per setting and in total, ``complete`` false
until every chunk is in, wall time, load before / after, compiles, git commit, command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shlex
import subprocess
import sys
import time
import traceback
import warnings
from pathlib import Path

import jax
import numpy as np

import common
from common import clean, uptime
from mrrd_jax import jsonl
from mrrd_jax.config import CBSConfig
from mrrd_jax.data.eth_ucy import EVAL_SCENES, find_data_root
from mrrd_jax.evaluation import EvalOptions, eval_plan_config
from mrrd_jax.metrics import batch_rollout_metrics, json_safe, summarize
from mrrd_jax.planner import load_planner
from mrrd_jax.rolling import make_rollout_batch, pad_trials, resolved_safety
from mrrd_jax.segment import make_compiled_planner, robot_capacity
from mrrd_jax.status import STATUS_NAMES
from mrrd_jax.world.crowds import capacity_bucket, ucy_windows
from mrrd_jax.world.maps import get_map
from mrrd_jax.world.scenarios import SOCIAL_FORCE_CAPACITY, make_scenarios

MAPS = ("empty", "simple", "spheres", "spheres_sparse")
CROWDS = ("ucy", "social_force")
PREDICTORS = ("perfect", "constant_velocity")
TELEPORT_SPEED = 3.0  # m/s: an executed step faster than this is a jump, not motion
HUMANS = (10, 20)
CROWD_STEPS = 208  # 11 x 16 + 32
LOG_FORMAT = 2  # version of the log's records (1: the single-file soak.json of before)
UNTIMED = ("tp", "frac_over_budget")  # the soak times no horizon: these are NaN by construction
INFINITE_OK = {  # the documented infinities of batch_rollout_metrics, and when they are right
    "min_human_distance": lambda m, obstacles: m.get("walkers") == 0,  # no human present while executing
    "min_human_distance_full": lambda m, obstacles: m.get("walkers") == 0,  # no human in the trial
    "min_robot_distance": lambda m, obstacles: m.get("num_robots", 0) < 2,  # fewer than 2 robots
    "min_obstacle_sdf": lambda m, obstacles: not obstacles,  # no obstacle on the map
}


class SoakError(RuntimeError):
    """The log cannot be resumed (other options, or damaged)."""


# ----------------------------------------------------------------------------------------------
# Configuration and chunk plan
# ----------------------------------------------------------------------------------------------


def plan_configs(args) -> dict:
    """{predictor: PlanConfig}: the evaluation's MRRD configuration for that predictor, with the overrides."""
    out = {}
    for predictor in args.predictors:
        opt = EvalOptions(predictor=predictor, samples=args.samples, steps=args.steps, safety=args.safety)
        config = eval_plan_config(opt)
        if args.max_expansions is not None:
            cbs = dataclasses.replace(config.cbs, max_expansions=args.max_expansions,
                                      node_capacity=max(CBSConfig().node_capacity, 1 + 2 * args.max_expansions))
            config = dataclasses.replace(config, cbs=cbs)
        out[predictor] = config
    return out


def ucy_capacity(data_root, maps) -> int:
    """Human slots that hold every walker of every candidate replay window of ``maps`` (a 16-multiple)."""
    needed = 0
    for name in maps:
        _, windows = ucy_windows(data_root, steps=CROWD_STEPS, capacity=None, min_humans=HUMANS[0],
                                 max_humans=HUMANS[1], scenes=EVAL_SCENES, m=get_map(name))
        needed = max([needed] + [w.humans.size for w in windows])
    return capacity_bucket(needed)


def make_settings(args) -> list[dict]:
    return [{"map": m, "crowd": c, "predictor": p} for m in args.maps for c in args.crowds for p in args.predictors]


def chunk_plan(args, settings) -> list[dict]:
    """Every chunk of the soak, in run order (round-robin over the settings), deterministic in the options."""
    base, extra = divmod(args.trials, len(settings))
    lo, hi = args.robots
    slots_max = robot_capacity(hi)
    chunks = []
    for s_idx, setting in enumerate(settings):
        n_setting = base + (s_idx < extra)
        for c_idx, start in enumerate(range(0, n_setting, args.chunk)):
            robots = int(np.random.default_rng([args.seed, s_idx, c_idx]).integers(lo, hi + 1))
            seed = int(np.random.SeedSequence([args.seed, s_idx, start]).generate_state(1)[0] % 2**31)
            chunks.append({"id": f"{s_idx}.{c_idx}", "setting_index": s_idx, "chunk_in_setting": c_idx,
                           "setting": setting, "seed": seed, "trials": min(args.chunk, n_setting - start),
                           "robots": robots,
                           "robot_slots": robot_capacity(robots) if args.robot_slots == "bucket" else slots_max})
    chunks.sort(key=lambda ch: (ch["chunk_in_setting"], ch["setting_index"]))
    return chunks


# ----------------------------------------------------------------------------------------------
# One chunk
# ----------------------------------------------------------------------------------------------


def _finite_trials(rollouts, n: int) -> np.ndarray:
    """(n,) bool: executed and planned positions of the real trials are all finite."""
    pos = np.asarray(rollouts.positions)[:n].reshape(n, -1)
    plan = np.asarray(rollouts.planned)[:n].reshape(n, -1)
    return np.isfinite(pos).all(axis=1) & np.isfinite(plan).all(axis=1)


def _step_speeds(rollouts, scenarios, n: int, dt: float) -> np.ndarray:
    """(n, N, L) m/s, speed of every executed step |x_{t+1} - x_t| / dt; 0 for padding robots."""
    pos = np.asarray(rollouts.positions)[:n]
    mask = np.asarray(scenarios.robot_mask)[:n]
    speed = np.linalg.norm(np.diff(pos, axis=2), axis=-1) / dt
    return np.where(mask[..., None], speed, 0.0)


def _fast_steps(speed: np.ndarray, status: np.ndarray, execute: int, limit: float) -> list[dict]:
    """Every executed step faster than ``limit`` m/s: trial, robot, step t (x_t -> x_{t+1}), its
    index within the executed segment (0: the first step of a new plan) and the robot's status."""
    out = []
    for trial, robot, t in zip(*np.nonzero(speed > limit)):
        horizon = int(t) // execute
        out.append({"trial": int(trial), "robot": int(robot), "step": int(t), "step_in_segment": int(t) % execute,
                    "speed_m_s": float(speed[trial, robot, t]), "status": STATUS_NAMES[int(status[trial, horizon, robot])]})
    return out


def metric_faults(metrics: dict, obstacles: bool) -> list[str]:
    """Keys of ``metrics`` (one trial of batch_rollout_metrics) with a NaN, or an infinity that its
    documented reason does not explain; ``obstacles``: the trial's map has some."""
    bad = []
    for key, value in metrics.items():
        if key in UNTIMED or isinstance(value, (bool, np.bool_)) or not isinstance(value, (float, int, np.number)):
            continue
        value = float(value)
        if math.isnan(value):
            if not (key == "arrival_speed" and metrics.get("arrival_rate") == 0):
                bad.append(key)
        elif math.isinf(value) and not (key in INFINITE_OK and INFINITE_OK[key](metrics, obstacles)):
            bad.append(key)
    return bad


def _call(fn, keys, scen):
    """(rollouts, wall s, compiled): one call of a jitted function, and whether it compiled a new program."""
    size = getattr(fn, "_cache_size", None)
    before = size() if size else None
    t0 = time.perf_counter()
    out = fn(keys, scen)
    jax.block_until_ready(out.positions)
    wall = time.perf_counter() - t0
    return out, wall, (size() > before) if size else None


def run_chunk(rollout_batch, chunk: dict, args, world, human_slots: dict, data_root) -> dict:
    """The log record of one chunk, its trials' flags and metrics (raises on any exception)."""
    setting, n_trials = chunk["setting"], chunk["trials"]
    crowd = setting["crowd"]
    scen = make_scenarios(chunk["seed"], n_trials, chunk["robots"], setting["map"], crowd, data_root=data_root,
                          n_humans=HUMANS, steps=CROWD_STEPS, capacity=human_slots[crowd],
                          robot_capacity=chunk["robot_slots"], reactive=crowd == "social_force")
    keys = jax.random.split(jax.random.PRNGKey(chunk["seed"]), n_trials)
    keys, scen, n = pad_trials(keys, scen, args.chunk)
    out, wall, compiled = _call(rollout_batch, keys, scen)
    finite = _finite_trials(out, n)
    speeds = _step_speeds(out, scen, n, world.dt)
    speed = np.max(speeds, axis=(1, 2))
    real = np.asarray(scen.robot_mask)[:n]
    adjusted = np.asarray(out.adjusted)[:n] & real[:, :, None]  # (n, N, L)
    metrics = [None] * n
    if finite.all():  # the whole padded batch: one shape for the metrics program
        metrics = batch_rollout_metrics(out, scen, world=world)[:n]
    elif finite.any():
        ok = np.flatnonzero(finite)
        pick = lambda tree: jax.tree.map(lambda a: a[ok], tree)
        for i, m in zip(ok, batch_rollout_metrics(pick(out), pick(scen), world=world)):
            metrics[i] = m
    obstacles = np.asarray(scen.map.circle_mask)[:n].any(axis=-1) | np.asarray(scen.map.box_mask)[:n].any(axis=-1)
    trials = []
    for i in range(n):
        faults = metric_faults(metrics[i], bool(obstacles[i])) if metrics[i] is not None else []
        teleport = bool(speed[i] > TELEPORT_SPEED) or not math.isfinite(speed[i])
        trials.append({
            "trial": i, "finite": bool(finite[i]), "teleport": teleport, "metric_faults": faults,
            "failed": (not finite[i]) or teleport or bool(faults),
            "max_step_speed": float(speed[i]), "safety_adjusted_steps": int(adjusted[i].sum()),
            "metrics": None if metrics[i] is None else json_safe(metrics[i]),
        })
    status = np.asarray(out.status)[:n]  # (n, I, N)
    planned = np.asarray(out.planned_flag)[:n]  # (n, I)
    counted = planned[:, :, None] & real[:, None, :]
    return {
        "rollout_wall_s": wall, "compiled": compiled, "trial_records": trials,
        "fast_steps": _fast_steps(np.nan_to_num(speeds, nan=np.inf), status, world.execute, TELEPORT_SPEED),
        "status_counts": {STATUS_NAMES[c]: int(np.sum((status == c) & counted)) for c in STATUS_NAMES},
        "expansions": np.asarray(out.expansions)[:n][planned].tolist(),
        "unsolved_horizons": int(np.sum(~np.asarray(out.solved)[:n] & planned)),
        "planned_horizons": int(planned.sum()),
    }


# ----------------------------------------------------------------------------------------------
# The log (JSONL): header, run and chunk records
# ----------------------------------------------------------------------------------------------


def _append(fh, record: dict) -> None:
    """One record as one whole line, flushed and fsynced (a kill leaves at most a torn last line)."""
    jsonl.append(fh, clean(record))


def _decode(line: bytes) -> dict:
    record = json.loads(line.decode())
    if not isinstance(record, dict) or "kind" not in record:
        raise ValueError("not a soak record (an object with a 'kind')")
    return record


def read_log(path: Path) -> tuple[list[dict], int, str | None]:
    """(records, bytes up to the last complete one, a torn-last-line description or None).

    A line counts once it ends in a newline and decodes to an object with a "kind"; the last line
    may be torn (no newline, or undecodable). A damaged line before the last raises SoakError.
    """
    try:
        log = jsonl.read(path, _decode)
    except jsonl.DamagedLine as exc:
        raise SoakError(f"{path}: line {exc.number} is damaged ({exc.cause}); only a kill's torn last line is "
                        "dropped: move the file aside or use another --out") from exc
    if log.torn is None:
        return log.records, log.intact, None
    if log.torn_error is None:
        return log.records, log.intact, f"torn last line ({len(log.torn)} bytes, no end of line)"
    return log.records, log.intact, f"undecodable last line ({len(log.torn)} bytes: {log.torn_error})"


def _differences(saved, now, prefix="") -> list[str]:
    if isinstance(saved, dict) and isinstance(now, dict):
        keys = sorted(set(saved) | set(now))
        return [d for k in keys for d in _differences(saved.get(k), now.get(k), f"{prefix}{k}.")]
    return [] if saved == now else [f"{prefix[:-1]}: log {json.dumps(saved)[:80]}, now {json.dumps(now)[:80]}"]


def open_log(path: Path, identity: dict) -> tuple[list[dict], int]:
    """The records of a resumable log (its header must match ``identity``) and the next run index;
    a fresh log is started with the header. The torn last line of a kill is dropped with a warning."""
    records, intact, torn = read_log(path)
    if records:  # checked before anything is changed: a refused log stays as it was
        if records[0].get("kind") != "header" or records[0].get("format") != LOG_FORMAT:
            raise SoakError(f"{path}: not a soak log of format {LOG_FORMAT} (first line); use another --out / --log")
        diff = _differences(records[0]["identity"], json.loads(json.dumps(clean(identity))))
        if diff:
            raise SoakError(f"{path} holds a soak with other options; rerun with the same options to resume it, "
                            "or use another --out / --log. Differences:\n  " + "\n  ".join(diff))
    if torn is not None:
        warnings.warn(f"{path}: dropped a {torn}: the soak was killed while writing it; that chunk runs again",
                      stacklevel=2)
        jsonl.cut(path, intact)
    if not records:
        with path.open("wb") as fh:
            _append(fh, {"kind": "header", "format": LOG_FORMAT, "identity": identity})
        return [], 0
    return records, sum(r["kind"] == "run" for r in records)


def git_state() -> dict:
    """The checkout's commit and whether tracked files differ from it (read-only git calls)."""
    def git(*cmd):
        return subprocess.run(["git", "--no-optional-locks", *cmd], cwd=common.ROOT, capture_output=True,
                              text=True, check=True, timeout=20).stdout.strip()
    try:
        return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--untracked-files=no"))}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


# ----------------------------------------------------------------------------------------------
# Summary (rebuilt from the log after every chunk)
# ----------------------------------------------------------------------------------------------

COUNTS = ("trials", "exceptions", "nan_trials", "metric_nan_trials", "teleport_trials", "failed_trials",
          "safety_adjusted_steps", "trials_with_safety_adjustment")


def _empty_row(**labels) -> dict:
    return {**labels, **{k: 0 for k in COUNTS}, "chunks": 0, "max_step_speed": 0.0,
            "status_counts": {name: 0 for name in STATUS_NAMES.values()}, "expansions": [],
            "unsolved_horizons": 0, "planned_horizons": 0, "robots": {}, "rollout_wall_s": 0.0,
            "fast_steps": [], "metric_faults": {}}


def _add(row: dict, rec: dict, metrics: list) -> None:
    n = rec["trials"]
    row["chunks"] += 1
    row["trials"] += n
    row["robots"][str(rec["robots"])] = row["robots"].get(str(rec["robots"]), 0) + n
    if rec.get("error") is not None:
        row["exceptions"] += n
        row["failed_trials"] += n
        return
    trials = rec["trial_records"]
    row["nan_trials"] += sum(not t["finite"] for t in trials)
    row["metric_nan_trials"] += sum(bool(t["metric_faults"]) for t in trials)
    row["teleport_trials"] += sum(t["teleport"] for t in trials)
    row["failed_trials"] += sum(t["failed"] for t in trials)
    row["safety_adjusted_steps"] += sum(t["safety_adjusted_steps"] for t in trials)
    row["trials_with_safety_adjustment"] += sum(t["safety_adjusted_steps"] > 0 for t in trials)
    speeds = [t["max_step_speed"] for t in trials if t["max_step_speed"] is not None]
    row["max_step_speed"] = max([row["max_step_speed"]] + speeds)
    for t in trials:
        for key in t["metric_faults"]:
            row["metric_faults"][key] = row["metric_faults"].get(key, 0) + 1
    for name, count in rec["status_counts"].items():
        row["status_counts"][name] += count
    row["expansions"] += rec["expansions"]
    row["unsolved_horizons"] += rec["unsolved_horizons"]
    row["planned_horizons"] += rec["planned_horizons"]
    if not rec["compiled"]:
        row["rollout_wall_s"] += rec["rollout_wall_s"]
    row["fast_steps"] += [{"chunk": rec["id"], "seed": rec["seed"], "robots": rec["robots"], **f}
                          for f in rec["fast_steps"]]
    metrics += [t["metrics"] for t in trials if t["metrics"] is not None]


def _finish(row: dict, world) -> dict:
    metrics = row.pop("_metrics", [])
    exp = np.asarray(row.pop("expansions"), float)
    row["expansions"] = {"mean": float(exp.mean()) if exp.size else math.nan, "max": int(exp.max()) if exp.size else 0}
    row["robots"] = dict(sorted(row["robots"].items(), key=lambda kv: int(kv[0])))
    row["summary"] = summarize(metrics, world) if metrics else None
    return row


def build_summary(chunks: list[dict], plan: list[dict], settings: list[dict], context: dict, world) -> dict:
    rows = [{**_empty_row(**s), "_metrics": []} for s in settings]
    by_slots: dict = {}
    for rec in chunks:
        row = rows[rec["setting_index"]]
        _add(row, rec, row["_metrics"])
        slot = by_slots.setdefault(str(rec["robot_slots"]), {"chunks": 0, "trials": 0, "timed_chunks": 0,
                                                             "timed_trials": 0, "rollout_wall_s": 0.0})
        slot["chunks"] += 1
        slot["trials"] += rec["trials"]
        if rec.get("error") is None and not rec["compiled"]:
            slot["timed_chunks"] += 1
            slot["timed_trials"] += rec["trials"]
            slot["rollout_wall_s"] += rec["rollout_wall_s"]
    for slot in by_slots.values():  # a chunk is padded to --chunk trials: its wall is per padded chunk
        slot["rollout_s_per_chunk"] = slot["rollout_wall_s"] / slot["timed_chunks"] if slot["timed_chunks"] else None
    rows = [_finish(row, world) for row in rows]
    totals = {k: sum(r[k] for r in rows) for k in COUNTS}
    totals["max_step_speed"] = max([r["max_step_speed"] for r in rows] + [0.0])
    runs = context["runs"]
    wall = sum(r["wall_s"] for r in runs)
    compiles = [rec for rec in chunks if rec.get("compiled")]
    done = {rec["id"] for rec in chunks}
    return {
        "what": ("soak test of make_rollout_batch (compiled, vmapped) over maps x crowds x predictors x robot counts, "
                 "with the evaluation's MRRD configuration (safety layer, reactive social-force crowd)"),
        "complete": all(ch["id"] in done for ch in plan),
        "chunks_done": len(done), "chunks_planned": len(plan),
        "trials_planned": sum(ch["trials"] for ch in plan),
        "totals": totals,
        "ok": totals["failed_trials"] == 0,
        "wall_s": wall,  # every run of this log, each up to its last chunk (the current one: until now)
        "compiles": len(compiles),  # chunks whose call compiled a new program (per run; a resume compiles again)
        "programs": sorted({f"{c['setting']['predictor']}/{c['setting']['crowd']}/robots{c['robot_slots']}"
                            for c in chunks}),
        "compile_plus_first_chunk_s": {f"{c['setting']['predictor']}/{c['setting']['crowd']}/robots{c['robot_slots']}"
                                       f"/run{c['run']}": c["rollout_wall_s"] for c in compiles},
        "rollout_wall_s_excluding_compiles": sum(r["rollout_wall_s"] for r in rows),
        "by_robot_slots": dict(sorted(by_slots.items(), key=lambda kv: int(kv[0]))),
        "settings": rows,
        "errors": [{"chunk": rec["id"], **rec["setting"], "seed": rec["seed"], "robots": rec["robots"], **rec["error"]}
                   for rec in chunks if rec.get("error") is not None],
        "config": context["config"],
        "command": runs[-1]["command"] if runs else None,
        "git": runs[-1]["git"] if runs else None,
        "machine": context["machine"],
        "runs": runs,
        "log": context["log"],
    }


# ----------------------------------------------------------------------------------------------
# Main
# ----------------------------------------------------------------------------------------------


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=1000, help="total trials, split over the settings (default 1000)")
    ap.add_argument("--chunk", type=int, default=5, help="trials per compiled call (default 5)")
    ap.add_argument("--robots", type=int, nargs=2, default=(1, 15), metavar=("MIN", "MAX"),
                    help="robots per trial, drawn per chunk (default 1 15)")
    ap.add_argument("--robot-slots", choices=("bucket", "max"), default="bucket",
                    help="bucket: pad a chunk's robots to 4 / 8 / 16 (default); max: every chunk to MAX's bucket")
    ap.add_argument("--maps", nargs="+", default=list(MAPS), help=f"default: {' '.join(MAPS)}")
    ap.add_argument("--crowds", nargs="+", choices=CROWDS, default=None,
                    help="default: ucy (when the ETH/UCY folder is found) and social_force")
    ap.add_argument("--predictors", nargs="+", choices=PREDICTORS, default=list(PREDICTORS),
                    help=f"default: {' '.join(PREDICTORS)}")
    ap.add_argument("--safety", choices=("on", "off"), default="on", help="the reactive safety layer (default on)")
    ap.add_argument("--samples", type=int, default=None, help="SamplerConfig.samples (default: its default)")
    ap.add_argument("--steps", type=int, default=None, help="SamplerConfig.steps (default: its default)")
    ap.add_argument("--max-expansions", type=int, default=None, help="CBSConfig.max_expansions")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--data", default=None, help="ETH/UCY folder (default: MRRD_DATA or ../shared/data/eth_ucy)")
    ap.add_argument("--out", default=str(common.RESULTS / "soak.json"), help="summary JSON (default %(default)s)")
    ap.add_argument("--log", default=None, help="per-chunk JSONL log (default: --out with the suffix .jsonl)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar; one line per chunk instead")
    args = ap.parse_args(argv)
    lo_r, hi_r = args.robots
    if not 1 <= lo_r <= hi_r:
        ap.error(f"--robots: need 1 <= MIN <= MAX, got {lo_r} {hi_r}")
    if args.trials < 1 or args.chunk < 1:
        ap.error("--trials and --chunk must be >= 1")
    args.data_root = find_data_root(args.data)
    if args.crowds is None:
        args.crowds = (["ucy"] if args.data_root is not None else []) + ["social_force"]
    elif "ucy" in args.crowds and args.data_root is None:
        ap.error("--crowds ucy: no ETH/UCY folder found (pass --data DIR or set MRRD_DATA)")
    settings = len(args.maps) * len(args.crowds) * len(args.predictors)
    if args.trials < settings:
        ap.error(f"--trials {args.trials}: fewer than the {settings} settings")
    for name in args.maps:
        get_map(name)  # an unknown map fails now
    args.out = Path(args.out)
    args.log = Path(args.log) if args.log else args.out.with_suffix(".jsonl")
    if args.log.resolve() == args.out.resolve():
        ap.error("--log must differ from --out")
    return args


def main(argv=None) -> dict:
    from tqdm.auto import tqdm

    args = parse_args(argv)
    t_start = time.perf_counter()
    machine, uptime_before = common.machine_info(), uptime()
    configs = plan_configs(args)
    world = next(iter(configs.values())).world
    planner = load_planner()
    human_slots = {"social_force": max(SOCIAL_FORCE_CAPACITY, HUMANS[1])}
    if "ucy" in args.crowds:
        human_slots["ucy"] = ucy_capacity(args.data_root, args.maps)
    settings = make_settings(args)
    plan = chunk_plan(args, settings)
    identity = {
        "trials": args.trials, "chunk": args.chunk, "robots": list(args.robots), "robot_slots": args.robot_slots,
        "maps": list(args.maps), "crowds": list(args.crowds), "predictors": list(args.predictors),
        "safety": args.safety, "seed": args.seed, "humans": list(HUMANS), "human_slots": human_slots,
        "crowd_steps": CROWD_STEPS, "reactive_crowd": {"social_force": True, "ucy": False},
        "teleport_speed_m_s": TELEPORT_SPEED, "model": planner.path,
        "data_root": str(args.data_root) if args.data_root else None,
        "plan": {p: dataclasses.asdict(c) for p, c in configs.items()},
        "resolved_safety": {p: (dataclasses.asdict(s) if (s := resolved_safety(c)) else None) for p, c in configs.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.log.parent.mkdir(parents=True, exist_ok=True)
    records, run_index = open_log(args.log, identity)
    chunks = [r for r in records if r["kind"] == "chunk"]
    run_records = {r["run"]: r for r in records if r["kind"] == "run"}
    run_walls = {}  # wall of the earlier runs: up to their last chunk
    for rec in chunks:
        run_walls[rec["run"]] = max(run_walls.get(rec["run"], 0.0), rec["elapsed_s"])
    done = {rec["id"] for rec in chunks}
    todo = [ch for ch in plan if ch["id"] not in done]
    command = shlex.join(sys.argv) if argv is None else shlex.join(["eval/soak.py", *argv])
    run = {"kind": "run", "run": run_index, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "command": f"python {command}", "git": git_state(), "uptime_before": uptime_before,
           "loadavg_before": machine.get("load_average_at_start"), "resumed_chunks": len(done)}
    rollouts, plan_fns = {}, {}
    for predictor, config in configs.items():  # one jitted function per predictor (shared plan_fn for equal configs)
        key = json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)
        if key not in plan_fns:
            plan_fns[key] = make_compiled_planner(planner, config)
        rollouts[predictor] = make_rollout_batch(plan_fns[key], world, predictor, shard=False,
                                                 safety=resolved_safety(config))
    context = {"config": {**identity, "trials_per_setting": {f"{s['map']}/{s['crowd']}/{s['predictor']}": sum(
                   ch["trials"] for ch in plan if ch["setting_index"] == i) for i, s in enumerate(settings)},
                   "scenes": list(EVAL_SCENES)},
               "log": str(args.log)}

    def write_summary():
        runs = [{**run_records[i], "wall_s": run_walls.get(i, 0.0), "chunks_run": sum(c["run"] == i for c in chunks)}
                for i in sorted(run_records)]
        runs.append({**run, "wall_s": time.perf_counter() - t_start, "chunks_run": chunks_run,
                     "uptime_after": uptime(), "loadavg_after": common.load_average()})
        context["runs"] = [{k: v for k, v in r.items() if k != "kind"} for r in runs]
        context["machine"] = {**common.machine_with_load(machine), "uptime_before": uptime_before,
                              "uptime_after": runs[-1]["uptime_after"]}
        report = build_summary(chunks, plan, settings, context, world)
        common.write_json(args.out, clean(report))
        return report

    chunks_run = 0
    with args.log.open("ab") as fh:
        _append(fh, run)
        report = write_summary()
        bar = tqdm(total=len(plan), initial=len(done), unit="chunk", desc="soak", disable=args.no_progress)
        for ch in todo:
            setting = ch["setting"]
            t0 = time.perf_counter()
            rec = {"kind": "chunk", **ch, "run": run_index,
                   "human_slots": human_slots[setting["crowd"]], "error": None}
            try:
                rec.update(run_chunk(rollouts[setting["predictor"]], ch, args, world, human_slots, args.data_root))
            except Exception as exc:  # noqa: BLE001 - the soak counts every failure
                rec.update({"error": {"error": f"{type(exc).__name__}: {exc}",
                                      "traceback": traceback.format_exc()[-3000:]},
                            "compiled": None, "rollout_wall_s": None})
            rec["chunk_wall_s"] = time.perf_counter() - t0
            rec["elapsed_s"] = time.perf_counter() - t_start
            _append(fh, rec)
            chunks.append(json.loads(json.dumps(clean(rec))))  # what the log holds
            chunks_run += 1
            report = write_summary()
            t = report["totals"]
            bar.update(1)
            bar.set_postfix(trials=t["trials"], failed=t["failed_trials"], compiles=report["compiles"])
            if args.no_progress:
                what = "ERROR " + rec["error"]["error"][:80] if rec["error"] else (
                    f"{sum(x['failed'] for x in rec['trial_records'])} failed, call {rec['rollout_wall_s']:.1f} s"
                    + (" (compiled)" if rec["compiled"] else ""))
                print(f"[{rec['elapsed_s']:7.1f} s] chunk {len(chunks):4d}/{len(plan)} {setting['map']:>14} / "
                      f"{setting['crowd']:<12} / {setting['predictor']:<17} {ch['trials']} trials x {ch['robots']:2d} "
                      f"robots ({ch['robot_slots']} slots): {what}", flush=True)
        bar.close()
    print(json.dumps({"complete": report["complete"], "totals": report["totals"], "compiles": report["compiles"],
                      "wall_s": round(report["wall_s"], 1), "out": str(args.out), "log": str(args.log)}))
    return report


if __name__ == "__main__":
    try:
        main()
    except SoakError as exc:
        sys.exit(f"soak.py: error: {exc}")
