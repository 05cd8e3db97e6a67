"""``mrrd-jax demo``: one full trial on the bundled defaults.

6 robots on the empty 20 m x 20 m map, a UCY crowd replayed from the data folder when one is
found (option ``--data`` or the ``MRRD_DATA`` variable, else ``../shared/data/eth_ucy`` next to
the repository), otherwise a social-force crowd; the bundled model; perfect prediction; the
reactive safety layer on (``--safety off`` executes the plans as they are). The
rolling-horizon loop runs from Python so every horizon's planning time is measured (the
compiled programs are warmed up first and their compile time reported on its own). Writes
``metrics.json``, ``demo.gif`` and ``trial.png`` into ``--out``.

``metrics.json`` is strict JSON: a value with no number (NaN or infinite in Python, e.g.
``metrics.min_obstacle_sdf`` on the empty map) is ``null``, its reason under the dotted key in
the top-level ``"nulls"`` map (:func:`mrrd_jax.metrics.json_safe`). ``trial.png`` shows the trial
at its end, titled with it: the last robot's arrival, or the time cap when not all arrived.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import numpy as np


def _pick_crowd(crowd: str, data) -> tuple[str, object]:
    from mrrd_jax.data.eth_ucy import find_data_root

    if crowd == "social_force":
        return "social_force", None
    root = find_data_root(data)
    if crowd == "ucy" and root is None:
        from mrrd_jax.world.crowds import CrowdError

        raise CrowdError("--crowd ucy needs the ETH/UCY data folder: pass --data PATH or set MRRD_DATA")
    return ("ucy", root) if root is not None else ("social_force", None)


def run_demo(
    out: str | Path = "mrrd_demo",
    *,
    robots: int = 6,
    map_name: str = "empty",
    crowd: str = "auto",
    data=None,
    seed: int = 0,
    gif: bool = True,
    progress: bool = True,
    safety: bool = True,
) -> dict:
    from tqdm.auto import tqdm

    from mrrd_jax.config import WorldConfig
    from mrrd_jax.metrics import halted_from_status, trial_metrics
    from mrrd_jax.config import PlanConfig, SafetyConfig
    from mrrd_jax.rolling import first_state, resolved_safety, rollout_host
    from mrrd_jax.segment import default_planner, plan_segment, warm_up
    from mrrd_jax.world.scenarios import make_scenarios

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    world = WorldConfig()
    config = PlanConfig(world=world, safety=SafetyConfig(enabled=safety))
    layer = resolved_safety(config)
    t_start = time.perf_counter()
    kind, root = _pick_crowd(crowd, data)
    say = (lambda msg: print(msg, file=sys.stderr, flush=True)) if progress else (lambda msg: None)
    say("loading the bundled model ...")
    planner = default_planner()
    say(f"building the scene ({kind}, {map_name}, {robots} robots) ...")
    scenarios = make_scenarios(seed, 1, robots, map_name, kind, data_root=root)
    scenario = jax.tree.map(lambda a: a[0], scenarios)
    key = jax.random.PRNGKey(seed)

    def plan(k, state):
        return plan_segment(state, planner, key=k, config=config, pad=False)

    # warm-up: compile the root sampler, the search step and the per-horizon glue once
    say("compiling the planner (once; about a minute on a 2-core CPU) ...")
    t0 = time.perf_counter()
    rollout_host(scenario, plan, key, world, "perfect", max_iterations=1, safety=layer)
    warm_up(first_state(scenario, key, world), planner, config=config, pad=False)  # the search step too
    compile_s = time.perf_counter() - t0

    bar = tqdm(total=world.max_iterations, desc="horizons", unit="horizon", disable=not progress)
    result, times = rollout_host(scenario, plan, key, world, "perfect", progress=lambda _: bar.update(1), safety=layer)
    bar.close()
    m = trial_metrics(
        result.positions, scenario.goals, scenario.robot_mask, result.human_positions, result.human_present,
        scenario.map, arrival_step=result.arrival_step, planning_times=times,
        halted=halted_from_status(result.status, result.planned_flag), world=world,
    )
    summary = {
        "robots": robots, "map": map_name, "crowd": kind, "data_root": str(root) if root else None,
        "predictor": "perfect", "seed": seed, "model": planner.path, "safety": "on" if safety else "off",
        "compile_s": compile_s, "planning_times_s": [float(t) for t in times],  # NaN: did not plan
        "expansions": np.asarray(result.expansions).tolist(), "metrics": m,
        "safety_adjusted_steps": int(np.asarray(result.adjusted).sum()),
    }
    (out / "metrics.json").write_text(metrics_json(summary))
    from mrrd_jax.viz import animate_trial, plot_trial, trial_end

    end, title = trial_end(result.arrival_step, scenario.robot_mask, result.positions.shape[1], world.dt)
    fig = plot_trial(None, result.positions, scenario.goals, scenario.robot_mask, result.human_positions,
                     result.human_present, scenario.map, starts=scenario.starts, step=end, world=world, title=title)
    fig.savefig(out / "trial.png", dpi=110)
    if gif:
        animate_trial(out / "demo.gif", result.positions, scenario.goals, scenario.robot_mask, result.human_positions,
                      result.human_present, scenario.map, starts=scenario.starts)
    summary["wall_s"] = time.perf_counter() - t_start
    (out / "metrics.json").write_text(metrics_json(summary))
    return summary


def metrics_json(summary: dict) -> str:
    """The text of ``metrics.json``: ``summary`` as strict JSON (no NaN / Infinity token can be
    written; such values are null with their reason in "nulls")."""
    from mrrd_jax.metrics import json_safe

    return json.dumps(json_safe(summary), indent=2, allow_nan=False)


def format_metrics(summary: dict) -> str:
    m = summary["metrics"]
    rows = [
        ("robot-robot collision", "yes" if m["rr"] else "no"),
        ("robot-human collision", "yes" if m["rh"] else "no"),
        ("robot-obstacle collision", "yes" if m["ro"] else "no"),
        ("all robots arrived", "yes" if m["arrival"] else f"no ({m['arrival_rate']:.0%} of robots)"),
        ("goal distance GR (m)", f"{m['gr']:.2f}"),
        ("travel time T_T (s)", f"{m['tt']:.1f}"),
        ("planning time T_P (s)", f"{m['tp']:.2f}"),
        ("mean acceleration (m/s^2)", f"{m['acc']:.3f}"),
        ("min robot-human distance (m)", f"{m['min_human_distance']:.2f}"),
        ("safety layer", summary.get("safety", "on") + (f" ({summary['safety_adjusted_steps']} robot-steps adjusted)"
                                                        if "safety_adjusted_steps" in summary else "")),
        ("compile time (s, once)", f"{summary['compile_s']:.1f}"),
    ]
    width = max(len(r[0]) for r in rows)
    head = f"MRRD demo: {summary['robots']} robots, map {summary['map']}, crowd {summary['crowd']}, seed {summary['seed']}"
    return "\n".join([head] + [f"  {a:<{width}}  {b}" for a, b in rows])
