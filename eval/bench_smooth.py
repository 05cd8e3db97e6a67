"""Planning time of the smooth-motion options (issue 14): plan_segment with each, one process.

    python eval/bench_smooth.py [--repeats 15] [--seed 3] [--configs NAME ...] [--states moving near]
                                [--out eval/results/bench_smooth.json]

States as ``eval/bench_cbs.py`` draws them (empty map, random walkers predicted perfectly, starts
and goals 7-12 m apart), 6 and 15 robots among 24 humans, every robot moving at 1 m/s toward its
goal (so the retiming has work to do) and a straight prior (the rest of a previous plan, which
the rollouts always pass: the warm start pulls on it). Each configuration is compiled first
(reported apart), then timed over ``--repeats`` calls with different keys; the rows share the
states and keys. Configurations: ``smooth`` (the default PlanConfig without the arrival aids, the
default until 2026-12-25, :func:`mrrd_jax.config.without_arrival_aids`: smoothing 50, warm start,
retimed starts; every other configuration below is it with the change named, so ``goal relief and
parked yield on`` is today's default), ``sharp`` (``mrrd_jax.config.sharp_motion``: the
planner before issue 14's default), ``smooth, no join term`` (``SamplerConfig.join_weight`` = 0),
``finish off`` (the default with the final approach off, ``SamplerConfig.finish_speed`` = 0),
``goal relief on`` (``SamplerConfig.goal_relief`` = the layer's human_margin, as ``mrrd-jax eval
--goal-relief on`` sets it) and ``finish reach 0.5`` (``SamplerConfig.finish_reach`` = 0.5 m). The
ratios are to ``--reference`` (default sharp). Acceptance (issue 14): planning time at most 10 %
higher. The state ``near`` puts every robot 1.5 m short of its goal, walking toward it at 0.5 m/s,
where the final approach has work to do (``moving``: the states above). The final approach's
cost: ``python eval/bench_smooth.py --configs smooth "finish off" --reference smooth --states
moving near --out eval/results/bench_finish.json``; the goal relief's and the finish reach's:
``--configs smooth "goal relief on" "finish reach 0.5" --reference smooth --states moving near
--out eval/results/bench_goal_relief.json``; the parked yield's (``parked yield on``,
``SamplerConfig.parked_yield``): ``--configs smooth "parked yield on" --reference smooth --states
moving parked --out eval/results/bench_parked_yield.json``, where in the state ``parked`` every
other robot stands at rest on its goal, half-way along the straight way of the robot before it
(whose goal stays as drawn); both opt-ins together (``goal relief and parked yield on``, as ``mrrd-jax
eval --goal-relief on --parked-yield on`` sets them): ``--configs smooth "goal relief and parked yield on"
--reference smooth --states moving near parked --out eval/results/bench_relief_yield.json``; the continuous
motion's (``continuous``: :func:`mrrd_jax.config.continuous_motion` planned with the velocity-context model
``mrrd_jax.planner.VELOCITY_MODEL``, as ``mrrd-jax eval --motion continuous``): ``--configs smooth continuous
--reference smooth --states moving near parked --out eval/results/bench_continuous.json``. Run it alone
on the machine. The timed calls take turns between the configs (call i of every config, then call i + 1),
so a drift of the machine's speed slows every config alike (since December 2026; the files written
before timed each config's calls in one block; the same commands rerun so wrote
``bench_smooth_turns.json``, ``bench_parked_yield_turns.json`` and ``bench_goal_relief_turns.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import common


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--configs", nargs="+", default=["sharp", "smooth"],
                    help="rows to time: smooth, sharp, smooth, no join term, finish off, goal relief on, "
                         "finish reach 0.5, parked yield on, goal relief and parked yield on, continuous")
    ap.add_argument("--reference", default="sharp", help="the row the ratios are taken to (one of --configs)")
    ap.add_argument("--states", nargs="+", default=["moving"], choices=("moving", "near", "parked"))
    ap.add_argument("--out", default=str(common.RESULTS / "bench_smooth.json"))
    args = ap.parse_args()
    machine = common.machine_info()

    import jax
    import numpy as np

    from bench_cbs import make_trial
    from mrrd_jax.config import PlanConfig, WorldConfig, continuous_motion, sharp_motion, without_arrival_aids
    from mrrd_jax.planner import VELOCITY_MODEL, load_planner
    from mrrd_jax.segment import default_planner, plan_segment

    world = WorldConfig()
    bundled = default_planner()
    base = without_arrival_aids(PlanConfig())  # the configs keep their names of before the aids were the default
    configs = {
        "smooth": base,
        "sharp": sharp_motion(base),
        "smooth, no join term": dataclasses.replace(base, sampler=dataclasses.replace(base.sampler, join_weight=0.0)),
        "finish off": dataclasses.replace(base, sampler=dataclasses.replace(base.sampler, finish_speed=0.0)),
        "goal relief on": dataclasses.replace(base, sampler=dataclasses.replace(
            base.sampler, goal_relief=base.safety.human_margin)),
        "finish reach 0.5": dataclasses.replace(base, sampler=dataclasses.replace(base.sampler, finish_reach=0.5)),
        "parked yield on": dataclasses.replace(base, sampler=dataclasses.replace(base.sampler, parked_yield=True)),
        "goal relief and parked yield on": dataclasses.replace(base, sampler=dataclasses.replace(
            base.sampler, goal_relief=base.safety.human_margin, parked_yield=True)),
        "continuous": continuous_motion(base),  # planned with the velocity-context model (below)
    }
    planners = {name: load_planner(VELOCITY_MODEL) if name == "continuous" and name in args.configs else bundled
                for name in configs}
    unknown = [name for name in args.configs if name not in configs]
    if unknown or args.reference not in args.configs:
        raise SystemExit(f"--configs: {unknown or f'--reference {args.reference} missing'}; choose from "
                         f"{', '.join(configs)} (the reference included)")
    configs = {name: configs[name] for name in args.configs}
    rng = np.random.default_rng(args.seed)
    rows = []
    for robots, kind in ((n, k) for n in (6, 15) for k in args.states):
        state = make_trial(rng, robots, 24, world.horizon, world.dt)
        heading = np.array(state.goals - state.positions)
        heading /= np.linalg.norm(heading, axis=-1, keepdims=True)
        velocity = heading.astype(np.float32)  # 1 m/s toward the goal
        if kind == "near":  # 1.5 m short of the goal, at 0.5 m/s
            state = state.replace(positions=jax.numpy.asarray(np.asarray(state.goals) - 1.5 * heading, np.float32))
            velocity = 0.5 * velocity
        if kind == "parked":  # every other robot parked on a point of the next one's straight way, at rest
            pos, goals = np.array(state.positions), np.array(state.goals)
            pos[1::2] = goals[1::2] = pos[0::2][: len(pos[1::2])] + 0.5 * (goals[0::2] - pos[0::2])[: len(pos[1::2])]
            state = state.replace(positions=jax.numpy.asarray(pos, np.float32), goals=jax.numpy.asarray(goals, np.float32))
            velocity[1::2] = 0.0
        prior = np.asarray(state.positions)[:, None] + velocity[:, None] * world.dt * np.arange(world.horizon)[None, :, None]
        s = state.replace(velocities=jax.numpy.asarray(velocity), prior_path=jax.numpy.asarray(prior, np.float32),
                          prior_mask=jax.numpy.ones(robots, bool))
        compile_s, times, expansions = {}, {name: [] for name in configs}, {name: [] for name in configs}
        for name, config in configs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(plan_segment(s, planners[name], key=jax.random.PRNGKey(0), config=config).paths)
            compile_s[name] = time.perf_counter() - t0
        # the repeats take turns between the configs: this machine's speed drifts over minutes (one config
        # timed alone: 0.095 s per call in one run, 0.135-0.14 s in five runs 40 minutes later), and timed one config
        # after the other the ratios read such a drift as the later config's cost
        for i in range(args.repeats):
            for name, config in configs.items():
                t0 = time.perf_counter()
                plan = plan_segment(s, planners[name], key=jax.random.PRNGKey(100 + i), config=config)
                jax.block_until_ready(plan.paths)
                times[name].append(time.perf_counter() - t0)
                expansions[name].append(int(plan.expansions))  # search steps: the calls' cost comes in steps
        for name in configs:
            row = {"robots": robots, "humans": 24, "state": kind, "config": name,
                   "first_call_s": round(compile_s[name], 3),
                   "median_s": float(np.median(times[name])), "mean_s": float(np.mean(times[name])),
                   "p90_s": float(np.percentile(times[name], 90)), "repeats": args.repeats,
                   "expansions_mean": float(np.mean(expansions[name]))}
            rows.append(row)
            print(row, file=sys.stderr, flush=True)
    ratios = {}
    for robots, kind in ((n, k) for n in (6, 15) for k in args.states):
        by = {r["config"]: r["median_s"] for r in rows if r["robots"] == robots and r["state"] == kind}
        ratios[str(robots) if args.states == ["moving"] else f"{robots} {kind}"] = {
            k: by[k] / by[args.reference] for k in by}
    common.write_json(args.out, {"rows": rows, "reference": args.reference, "median_ratio_to_reference": ratios,
                                 "command": " ".join(sys.argv),
                                 "machine": common.machine_with_load(machine)})
    print(ratios)


if __name__ == "__main__":
    main()
