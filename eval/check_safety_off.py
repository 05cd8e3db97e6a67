"""With the safety layer off, trials execute exactly as before the layer existed (bit for bit).

    python eval/check_safety_off.py --save DIR/new.npz                 # this checkout
    PYTHONPATH=OLD_CHECKOUT python eval/check_safety_off.py --save DIR/old.npz   # a checkout before the layer
    python eval/check_safety_off.py --compare DIR/old.npz DIR/new.npz [--out eval/results/check_safety_off.json]

Runs ``--trials`` trials of ``--robots`` robots on ``--map`` among a precomputed (non-reactive)
social-force crowd with the bundled model, the default plan configuration and the host rollout
(what ``mrrd-jax eval --safety off --finish off --motion sharp --goal-relief off --parked-yield off``
runs: on this checkout the final approach, the smooth motion and the arrival aids, which came after the
layer, are turned off), on the tuning seed ``--seed``, using only calls that
exist on both sides (``make_scenarios``, ``plan_segment``, ``rollout_host`` without ``safety=``).
The UCY replay is not used because its human capacity changed with the layer's issue (every
walker is now kept), which changes the scenarios themselves. ``--compare`` checks every executed
position, arrival step and status for exact equality and writes the verdict as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def run(args) -> None:
    import jax

    import mrrd_jax
    from mrrd_jax.rolling import rollout_host
    from mrrd_jax.segment import default_planner, plan_segment
    from mrrd_jax.world.scenarios import make_scenarios

    planner = default_planner()
    config = mrrd_jax.PlanConfig()
    if hasattr(config, "safety"):  # this checkout: the layer exists; the host rollout runs it only if asked
        import dataclasses

        from mrrd_jax import config as config_module

        if hasattr(config_module, "sharp_motion"):  # the sampler as it was then: the sharp motion ...
            config = config_module.sharp_motion(config)
        if hasattr(config.sampler, "finish_speed"):  # ... and no final approach
            config = dataclasses.replace(config, sampler=dataclasses.replace(config.sampler, finish_speed=0.0))
        config = getattr(config_module, "without_arrival_aids", lambda c: c)(config)  # ... nor arrival aids
        config = dataclasses.replace(config, safety=type(config.safety)(enabled=False))
    scenarios = make_scenarios(args.seed, args.trials, args.robots, args.map, "social_force")
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.trials)
    import inspect

    # the capacity padding came after the layer (a checkout before it has no ``pad`` and pads nothing)
    unpadded = {"pad": False} if "pad" in inspect.signature(plan_segment).parameters else {}
    plan = lambda k, state: plan_segment(state, planner, key=k, config=config, **unpadded)  # noqa: E731
    out = {}
    for i in range(args.trials):
        scenario = jax.tree.map(lambda a: a[i], scenarios)
        result, _ = rollout_host(scenario, plan, keys[i], config.world, "constant_velocity")
        out[f"positions_{i}"] = np.asarray(result.positions)
        out[f"arrival_step_{i}"] = np.asarray(result.arrival_step)
        out[f"status_{i}"] = np.asarray(result.status)
    commit = checkout_commit(mrrd_jax.__file__)
    np.savez(args.save, module=np.asarray(mrrd_jax.__file__), commit=np.asarray(commit),
             settings=np.asarray(json.dumps(_settings(args), sort_keys=True)), **out)
    print(f"wrote {args.save} ({args.trials} trials, mrrd_jax from {mrrd_jax.__file__}, commit {commit})")


def _settings(args) -> dict:
    return {"trials": args.trials, "robots": args.robots, "map": args.map, "seed": args.seed}


def checkout_commit(module_file: str) -> str:
    """The git commit of the checkout holding ``module_file`` (``+dirty`` with uncommitted changes to
    the package's tracked files, the code that ran), or "unknown" outside a git checkout."""
    import subprocess
    from pathlib import Path

    where = str(Path(module_file).resolve().parent)
    try:
        head = subprocess.run(["git", "-C", where, "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "-C", where, "status", "--porcelain", "--untracked-files=no", "--", "."],
                               capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def compare(old_file: str, new_file: str, out: str | None) -> dict:
    old, new = np.load(old_file), np.load(new_file)
    meta = ("module", "commit", "settings")
    read = lambda f, k: str(f[k]) if k in f.files else None  # noqa: E731  (files saved before the field: None)
    if read(old, "settings") != read(new, "settings"):
        raise SystemExit(f"--compare: the two files ran different settings: {read(old, 'settings')} against "
                         f"{read(new, 'settings')}")
    keys = sorted(k for k in old.files if k not in meta)
    mismatched = [k for k in keys if k not in new.files or not np.array_equal(old[k], new[k])]
    settings = read(new, "settings")
    verdict = {"old": str(old["module"]), "new": str(new["module"]), "old_commit": read(old, "commit"),
               "new_commit": read(new, "commit"), "settings": None if settings is None else json.loads(settings),
               "arrays": len(keys),
               "identical": not mismatched, "mismatched": mismatched,
               "max_position_difference_m": max(float(np.abs(old[k] - new[k]).max()) for k in keys
                                                if k.startswith("positions_") and k in new.files)}
    print(json.dumps(verdict, indent=2))
    if out:
        import common

        common.write_json(out, {**verdict, "command": "python eval/check_safety_off.py " + " ".join(sys.argv[1:]),
                                "machine": common.machine_info()})
    return verdict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--save", help="run the trials and save them here (.npz)")
    ap.add_argument("--compare", nargs=2, metavar=("OLD", "NEW"))
    ap.add_argument("--out", default=None, help="with --compare: write the verdict JSON here")
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--map", default="simple")
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()
    if args.compare:
        verdict = compare(*args.compare, args.out)
        raise SystemExit(0 if verdict["identical"] else 1)
    if not args.save:
        ap.error("give --save FILE or --compare OLD NEW")
    run(args)


if __name__ == "__main__":
    main()
