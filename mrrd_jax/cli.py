"""Command line: ``mrrd-jax {train,bench,...}``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mrrd_jax.config import MOTIONS, SOLVERS  # a light module: no JAX import at start-up


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train the diffusion model (DDPM) on walking data")
    p.add_argument("--data", default="auto", help="'synthetic', 'auto' (real data if found, else synthetic) or a data folder laid out like shared/data/eth_ucy")
    p.add_argument("--no-extra", action="store_true", help="real data: ETH only (eth + hotel), without the UCY zara3/uni_examples scenes")
    p.add_argument("--steps", type=int, default=None, help="optimiser steps (default: TrainConfig.steps)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", default="runs/train", help="run directory (checkpoints, config, loss curve); rerun to resume")
    p.add_argument("--no-resume", action="store_true", help="start from scratch even if --out holds checkpoints")
    p.add_argument("--export", default=None, help="also export the final EMA weights as a planner directory with a model card")
    p.add_argument("--no-progress", action="store_true")


def cmd_train(args) -> int:
    from mrrd_jax.config import TrainedModelConfig, TrainConfig, replace
    from mrrd_jax.training_data import training_banks
    from mrrd_jax.workflows import train_and_export

    tc = TrainConfig()
    changes = {k: v for k, v in {"steps": args.steps, "batch_size": args.batch_size, "learning_rate": args.lr, "seed": args.seed}.items() if v is not None}
    for name in ("steps", "batch_size"):
        if name in changes and changes[name] < 1:
            raise _usage_error(f"--{name.replace('_', '-')} must be >= 1, got {changes[name]}")
    tc = replace(tc, **changes)
    if "steps" in changes:
        tc = replace(tc, checkpoint_every=min(tc.checkpoint_every, max(tc.steps // 4, 1)), val_every=min(tc.val_every, max(tc.steps // 4, 1)), log_every=min(tc.log_every, max(tc.steps // 20, 1)), warmup_steps=min(tc.warmup_steps, max(tc.steps // 10, 1)))
    cfg = TrainedModelConfig(train=tc)
    train_bank, val_bank, data_info = training_banks(args.data, horizon=cfg.model.horizon, u_max=cfg.model.u_max, extra=not args.no_extra, seed=tc.seed)
    print(f"data: {data_info['source']} ({data_info['train_tracks']} train tracks, {data_info['train_window_starts']} window starts)", flush=True)
    result = train_and_export(cfg, train_bank, val_bank, data_info, args.out, export=args.export, resume=not args.no_resume, progress=not args.no_progress)
    print(json.dumps(result["summary"], indent=2))
    return 0


def _add_train_predictor(sub) -> None:
    p = sub.add_parser("train-predictor", help="train the learned human motion predictor on ETH/UCY (orbax checkpoints, resumable)")
    p.add_argument("--data", default=None, help="ETH/UCY data folder laid out like shared/data/eth_ucy (default: MRRD_DATA or ../shared/data/eth_ucy)")
    p.add_argument("--out", default="runs/predictor", help="run directory (checkpoints, config, loss curve); rerun to resume")
    p.add_argument("--protocol", default="planner", choices=("planner", "standard"),
                   help="planner: 0.1 s, 10 observed / 32 predicted, trained on eth, hotel, zara3, uni_examples (the bundled "
                        "predictor); standard: the ETH/UCY benchmark, 0.4 s, 8 / 12, leave --test-scene out")
    p.add_argument("--test-scene", default=None, choices=("eth", "hotel", "univ", "zara1", "zara2"),
                   help="standard protocol: the scene left out of training")
    p.add_argument("--decoder", default="latent", choices=("latent", "multihead"))
    p.add_argument("--steps", type=int, default=None, help="optimiser steps (default: PredictorTrainConfig.steps)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--export", default=None, help="also export the final EMA weights as a predictor directory with a model card")
    p.add_argument("--no-resume", action="store_true", help="start from scratch even if --out holds checkpoints")
    p.add_argument("--no-progress", action="store_true")


def cmd_train_predictor(args) -> int:
    from mrrd_jax.predictor_train import run_training

    if args.steps is not None and args.steps < 1:
        raise _usage_error(f"--steps must be >= 1, got {args.steps}")
    if args.protocol == "standard" and args.test_scene is None:
        raise _usage_error("--protocol standard needs --test-scene (the scene left out)")
    if args.protocol == "planner" and args.test_scene is not None:
        raise _usage_error("--test-scene belongs to --protocol standard")
    _check_writable(args.out)
    summary = run_training(args.data, args.out, protocol=args.protocol, test_scene=args.test_scene, decoder=args.decoder,
                           steps=args.steps, seed=args.seed, export=args.export, resume=not args.no_resume,
                           progress=not args.no_progress)
    print(json.dumps(summary, indent=2))
    return 0


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help="one full trial on the bundled defaults: metrics table, demo.gif, metrics.json")
    p.add_argument("--out", default="mrrd_demo", help="output folder (default ./mrrd_demo)")
    p.add_argument("--robots", type=int, default=6)
    p.add_argument("--map", default="empty", help="empty, simple, spheres, spheres_sparse or a JSON map file")
    p.add_argument("--crowd", default="auto", choices=("auto", "ucy", "social_force"), help="auto: UCY replay if the data folder is found, else social force")
    p.add_argument("--data", default=None, help="ETH/UCY data folder (default: MRRD_DATA or ../shared/data/eth_ucy)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-gif", action="store_true")
    p.add_argument("--safety", default="on", choices=("on", "off"), help="the reactive safety layer (default on)")
    p.add_argument("--no-progress", action="store_true")


def cmd_demo(args) -> int:
    from mrrd_jax.demo import format_metrics, run_demo

    if args.robots < 1:
        raise _usage_error(f"--robots must be >= 1, got {args.robots}")
    _check_writable(args.out)
    summary = run_demo(args.out, robots=args.robots, map_name=args.map, crowd=args.crowd, data=args.data,
                       seed=args.seed, gif=not args.no_gif, progress=not args.no_progress,
                       safety=args.safety == "on")
    print(format_metrics(summary))
    print(f"wrote {Path(args.out) / 'metrics.json'}" + ("" if args.no_gif else f", {Path(args.out) / 'demo.gif'}") + f", {Path(args.out) / 'trial.png'}")
    return 0


def _usage_error(message: str):
    """A bad option value: ``main`` prints it as ``mrrd-jax CMD: error: ...`` and exits with 2 (as eval does)."""
    from mrrd_jax.validation import InputError

    return InputError(message)


def _check_writable(out: str) -> None:
    from mrrd_jax.validation import InputError, check_writable_dir

    try:
        check_writable_dir("--out", out)
    except InputError:
        raise


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="measure training steps/s and unguided sampling paths/s on this machine")
    p.add_argument("--out", default="mrrd_bench/bench_foundation.json",
                   help="where to write the JSON (also printed; default ./mrrd_bench/bench_foundation.json)")
    p.add_argument("--quick", action="store_true", help="fewer steps, batches and repeats (a smoke run, noisy numbers)")
    p.add_argument("--note", default=None, help="free text stored with the numbers (e.g. what else was running)")


def cmd_bench(args) -> int:
    from mrrd_jax.bench import QUICK, run_bench

    kwargs = dict(QUICK) if args.quick else {}
    result = run_bench(out=args.out, note=args.note, progress=True, **kwargs)
    print(json.dumps(result, indent=2))
    print(f"written to {Path(args.out).resolve()}", file=sys.stderr)
    return 0


def _add_eval(sub) -> None:
    from mrrd_jax.config import BUILTIN_PREDICTORS as PREDICTORS, CROWDS, PLANNERS, REPLAY_ENTRIES, REPLAY_SCENES  # no JAX: --help stays fast

    p = sub.add_parser("eval", help="evaluate many trials of one setting; writes summary.json, trials.npz, table.md")
    p.add_argument("--map", default="empty", help="empty, simple, spheres, spheres_sparse or a JSON map file")
    p.add_argument("--robots", type=int, default=6, help="robots per trial (default 6)")
    p.add_argument("--trials", type=int, default=50, help="trials to run (default 50)")
    p.add_argument("--crowd", default="auto", choices=("auto",) + tuple(CROWDS),
                   help="auto (default): UCY replay if the data folder is found, else social force")
    p.add_argument("--predictor", default="perfect", choices=PREDICTORS)
    p.add_argument("--planner", default="mrrd", choices=PLANNERS)
    p.add_argument("--seed", type=int, default=0, help="0 (default) is the evaluation seed; tune on others")
    p.add_argument("--data", default=None, help="ETH/UCY data folder (default: MRRD_DATA or ../shared/data/eth_ucy)")
    p.add_argument("--samples", type=int, default=None, help="override the sampler's samples per robot (B)")
    p.add_argument("--steps", type=int, default=None, help="override the sampler's denoising steps (S)")
    p.add_argument("--solver", default=None, choices=SOLVERS, help="override the sampler's reverse update")
    p.add_argument("--safety", default=None, choices=("on", "off"),
                   help="the reactive safety layer at every executed step (MRRD planners; default on)")
    p.add_argument("--execute", type=int, default=16, choices=(4, 8, 16),
                   help="K, steps executed per plan before replanning (default 16 = 1.6 s)")
    p.add_argument("--motion", default=None, choices=MOTIONS,
                   help="MRRD planners' motion: smooth (default; plans that continue the executed motion, a "
                        "walking pace, a gentle return after the safety layer) or sharp (the motion before "
                        "December 2026: mrrd_jax.config.sharp_motion) or continuous (the smooth motion planned "
                        "with the bundled velocity-context model, whose samples continue the robot's velocity: "
                        "mrrd_jax.config.continuous_motion, mrrd_jax.planner.VELOCITY_MODEL)")
    p.add_argument("--finish", default="on", choices=("on", "off"),
                   help="the final approach: a plan that reaches the goal within its segment is driven at a "
                        "walking pace along its route and brakes at the goal (default on; off: the plan's own "
                        "pace, slower and slower near the goal)")
    p.add_argument("--goal-relief", default=None, choices=("on", "off"),
                   help="MRRD planners: near its goal a robot may come closer to a standing human than the "
                        "guidance's usual 0.7 m, down to the safety layer's clearance, so a goal beside him stays "
                        "reachable (SamplerConfig.goal_relief; default on for them; off: the planner before "
                        "2026-12-25)")
    p.add_argument("--parked-yield", default=None, choices=("on", "off"),
                   help="MRRD planners: a robot parked at its goal steps aside for one that would otherwise "
                        "crawl behind it, and comes back (SamplerConfig.parked_yield; default on for them; off: "
                        "the planner before 2026-12-25)")
    p.add_argument("--join-blend", type=int, default=0, metavar="STEPS",
                   help="MRRD planners: a new segment's first STEPS waypoints follow a cubic Hermite curve from "
                        "the robot's velocity into the plan, spreading the join's velocity jump "
                        "(WorldConfig.join_blend; 0, the default, is off; else 2 .. --execute; needs the safety layer)")
    p.add_argument("--gentle-acceleration", type=float, default=None, metavar="A",
                   help="MRRD planners: the safety layer solves each step with an acceleration limit of A m/s^2 "
                        "first and uses its hard limit (8) only where that cannot keep the robot safe "
                        "(SafetyConfig.gentle_acceleration; default off)")
    p.add_argument("--side-step", default=None, choices=("on", "off"),
                   help="the safety layer's side step: a robot a walker comes at steps out of his path instead "
                        "of being pushed ahead of him (default on; off: the layer before it)")
    p.add_argument("--reactive", default=None, choices=("on", "off"),
                   help="social-force humans react to the robots inside the rollout (default: on for "
                        "--crowd social_force with an MRRD planner; off runs the precomputed crowd)")
    p.add_argument("--scene", default=None,
                   help="--crowd ucy only: the replayed recordings, one or several separated by commas, from "
                        f"{', '.join(REPLAY_SCENES)} (default: the evaluation mix zara1,zara2,univ)")
    p.add_argument("--replay-entry", default="recorded", choices=REPLAY_ENTRIES,
                   help="--crowd ucy only: recorded (default): walkers appear and vanish where the recording "
                        "tracked them, often 2-3 m inside the map; walk: they walk in from the map's edge (or "
                        "an obstacle) and out again at their entry and exit velocities (same windows)")
    p.add_argument("--model", default=None,
                   help="MRRD planners: a planner directory to plan with (default: the bundled model; with "
                        "--motion continuous the bundled velocity-context model), e.g. an export of `mrrd-jax train`")
    p.add_argument("--out", required=True, help="result folder; rerun with the same options to resume")
    p.add_argument("--no-progress", action="store_true")


def cmd_eval(args) -> int:
    from mrrd_jax.evaluation import EvalOptions, run_eval

    crowd = args.crowd
    if crowd == "auto":
        from mrrd_jax.data.eth_ucy import find_data_root

        crowd = "ucy" if find_data_root(args.data) is not None else "social_force"
        print(f"--crowd auto: {crowd}", file=sys.stderr)
    opt = EvalOptions(map=args.map, robots=args.robots, trials=args.trials, crowd=crowd, predictor=args.predictor,
                      planner=args.planner, seed=args.seed, data=args.data, samples=args.samples, steps=args.steps,
                      solver=args.solver, safety=args.safety, execute=args.execute,
                      reactive=None if args.reactive is None else args.reactive == "on", scene=args.scene,
                      motion=args.motion, replay_entry=args.replay_entry,
                      finish=args.finish, side_step=args.side_step, goal_relief=args.goal_relief,
                      parked_yield=args.parked_yield, model=args.model, join_blend=args.join_blend,
                      gentle_acceleration=args.gentle_acceleration)
    summary = run_eval(opt, args.out, progress=not args.no_progress)
    print((Path(args.out) / "table.md").read_text())
    keys = ("rr", "rh", "ro", "sr", "rh_full", "sr_full", "gr", "tp", "tt", "acc", "arrival", "trials")
    print(json.dumps({k: summary[k] for k in keys}, default=float))
    return 0


def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="draw an eval output folder: trial trajectories, planning-time histogram, "
                                    "metrics chart (PNGs), optionally a GIF")
    p.add_argument("dir", help="a folder written by `mrrd-jax eval --out DIR`")
    p.add_argument("--out", default=None, help="where to write the pictures (default DIR/plots)")
    p.add_argument("--trials", default=None,
                   help="trials to draw, e.g. 0,3 or 'all' (default: the first 4)")
    p.add_argument("--gif", nargs="?", type=int, const=-1, default=None, metavar="TRIAL",
                   help="also animate one trial as a GIF (slow; default trial: the first of --trials)")


def cmd_plot(args) -> int:
    from mrrd_jax.eval_plots import plot_eval_folder

    result = plot_eval_folder(args.dir, args.out, trials=args.trials, gif=args.gif,
                              log=lambda line: print(f"  {line}", file=sys.stderr, flush=True))
    for note in result["notes"]:
        print(f"mrrd-jax plot: note: {note}", file=sys.stderr)
    for path in result["written"]:
        print(path)
    return 0


# the line main prints to stderr before the slow imports of these commands
_STARTING = {
    "train": "loading JAX and the training data",
    "train-predictor": "loading JAX and building the ETH/UCY examples",
    "demo": "loading JAX and the planner (then the scene, and compiling: a minute or more on CPU)",
    "bench": "loading JAX (then one compile per measured program)",
    "eval": "loading JAX and the planner (then the scenes, and compiling: a minute or more on CPU)",
    "plot": "loading the folder and matplotlib",
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mrrd-jax", description="JAX Multi-Robot Rolling Diffusion")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_train_predictor(sub)
    _add_demo(sub)
    _add_bench(sub)
    _add_eval(sub)
    _add_plot(sub)
    args = parser.parse_args(argv)
    # say something at once: the imports below load JAX (seconds), then scenes and compiles follow
    if args.command in _STARTING:
        print(f"mrrd-jax {args.command}: {_STARTING[args.command]} ...", file=sys.stderr, flush=True)
    from mrrd_jax.checkpoint import CheckpointError
    from mrrd_jax.config import ConfigError
    from mrrd_jax.data.eth_ucy import DataError
    from mrrd_jax.validation import InputError
    from mrrd_jax.world.crowds import CrowdError
    from mrrd_jax.world.maps import MapError
    from mrrd_jax.world.scenarios import ScenarioError

    from mrrd_jax.eval_plots import EvalFolderError
    from mrrd_jax.evaluation import EvalError

    commands = {"train": cmd_train, "train-predictor": cmd_train_predictor, "demo": cmd_demo, "bench": cmd_bench, "eval": cmd_eval, "plot": cmd_plot}
    try:
        return commands[args.command](args)
    except (DataError, CheckpointError, ConfigError, InputError, CrowdError, MapError, ScenarioError, EvalError,
            EvalFolderError) as exc:
        print(f"mrrd-jax {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
