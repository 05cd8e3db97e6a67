"""Accuracy and cost of the learned human motion predictor, side by side with constant velocity.

    python eval/bench_predictor.py [--data ../shared/data/eth_ucy] [--runs runs/predictor] [--out eval/results/bench_predictor.json]

0. **Decoder choice**: the planner-protocol models of both decoders (``<runs>/planner_<decoder>``)
   on their validation split (the last 20 % of eth, hotel, zara3, uni_examples), same columns as 2.
1. **Standard protocol** (8 observed / 12 predicted at 0.4 s, leave one scene out): for each of
   eth, hotel, univ, zara1, zara2 the model ``<runs>/standard_<decoder>_<scene>`` (trained by
   ``train/train_predictors.sh``) on every window of the left-out scene with all 20 positions
   recorded. ADE / FDE (m) of: constant velocity (velocity of the last two observed positions);
   constant velocity with sampled noise, best of 20 (the heading turned by N(0, sigma) and the
   speed scaled by exp(N(0, 0.2)), no noise at all at sigma 0; sigma chosen on the fold's
   validation split, never the test scene); the learned point prediction; one learned sample (the first of the key's draws); the
   best of 20 learned samples.
2. **Planner horizon** (0.1 s, 10 observed / 32 predicted): the bundled predictor on every example
   of the evaluation scenes zara1, zara2, univ (never seen in its training), same columns plus the
   best of the 6 hypotheses the planner uses. On this interpolated grid the inputs carry some
   recorded future for every predictor alike (see mrrd_jax.world.learned, "Interpolated inputs").
3. **Cost**: the bundled "learned" predictor (``make_learned_predictor``, jitted, rule "samples")
   on a crowd of 40 humans for K = 6 and 20: median wall time per horizon over 50 calls, compile
   reported apart, the 1-minute load before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from eval.common import write_json  # noqa: E402
from mrrd_jax.data.motion import STANDARD_SCENES, Examples, examples_for  # noqa: E402
from mrrd_jax.world.learned import (BUNDLED_DIR, Observation, load_predictor, make_learned_predictor,  # noqa: E402
                                    predict, predictor_graphdef)

NOISE_SIGMAS_DEG = (0.0, 2.5, 5.0, 7.5, 10.0, 15.0, 20.0, 30.0, 45.0)
SPEED_SIGMA = 0.2  # log-normal speed noise of the sampled constant-velocity baseline
BEST_OF = 20


def full_history(ex: Examples) -> Examples:
    """Only the examples seen at every observed step (the benchmark's windows)."""
    return ex.take(np.nonzero(ex.history_mask.all(axis=1))[0])


def ade_fde(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pred (..., E, T, 2), truth (E, T, 2) -> per-example ADE and FDE (..., E), m."""
    d = np.linalg.norm(pred - truth, axis=-1)
    return d.mean(-1), d[..., -1]


def constant_velocity(ex: Examples, dt: float) -> np.ndarray:
    """(E, T, 2) straight-line extrapolation at the last observed velocity."""
    vel = (ex.history[:, -1] - ex.history[:, -2]) / dt
    t = dt * np.arange(1, ex.future.shape[1] + 1)
    return ex.history[:, -1, None] + t[None, :, None] * vel[:, None]


def noisy_constant_velocity(ex: Examples, dt: float, sigma_deg: float, rng: np.random.Generator, k: int) -> np.ndarray:
    """(k, E, T, 2): constant velocity with the heading turned by N(0, sigma) and the speed scaled log-normally."""
    vel = (ex.history[:, -1] - ex.history[:, -2]) / dt  # (E, 2)
    ang = np.deg2rad(sigma_deg) * rng.standard_normal((k, len(ex)))
    scale = np.exp(SPEED_SIGMA * rng.standard_normal((k, len(ex)))) if sigma_deg > 0 else np.ones((k, len(ex)))
    c, s = np.cos(ang) * scale, np.sin(ang) * scale
    v = np.stack([c * vel[:, 0] - s * vel[:, 1], s * vel[:, 0] + c * vel[:, 1]], -1)  # (k, E, 2)
    t = dt * np.arange(1, ex.future.shape[1] + 1)
    return ex.history[None, :, -1, None] + t[None, None, :, None] * v[:, :, None]


def best_sigma(val: Examples, dt: float) -> float:
    rng = np.random.default_rng(1)
    scores = {}
    for sigma in NOISE_SIGMAS_DEG:
        a, _ = ade_fde(noisy_constant_velocity(val, dt, sigma, rng, BEST_OF), val.future)
        scores[sigma] = float(a.min(0).mean())
    return min(scores, key=scores.get)


def learned_predictions(cfg, params, ex: Examples, k: int, seed: int = 0, chunk: int = 4096):
    """(point (E, T, 2), samples (k, E, T, 2)) in metres."""
    graphdef = predictor_graphdef(cfg.model)
    fn = jax.jit(lambda o, key: predict(graphdef, params, o, key=key, samples=k))
    points, many = [], []
    for lo in range(0, len(ex), chunk):
        part = ex.take(slice(lo, lo + chunk))
        obs = Observation(jnp.asarray(part.history), jnp.asarray(part.history_mask), jnp.asarray(part.neighbours),
                          jnp.asarray(part.neighbour_mask))
        p, s = fn(obs, jax.random.fold_in(jax.random.PRNGKey(seed), lo))
        points.append(np.asarray(p))
        many.append(np.asarray(s))
    return np.concatenate(points), np.concatenate(many, axis=1)


def score(ex: Examples, dt: float, cfg, params, sigma: float | None, extra_best: tuple[int, ...] = ()) -> dict:
    out = {"windows": len(ex)}
    cv = ade_fde(constant_velocity(ex, dt), ex.future)
    out["constant_velocity"] = {"ade": float(cv[0].mean()), "fde": float(cv[1].mean())}
    if sigma is not None:
        a, f = ade_fde(noisy_constant_velocity(ex, dt, sigma, np.random.default_rng(0), BEST_OF), ex.future)
        out[f"constant_velocity_noise_best_of_{BEST_OF}"] = {"ade": float(a.min(0).mean()), "fde": float(f.min(0).mean()),
                                                            "sigma_deg": sigma}
    point, many = learned_predictions(cfg, params, ex, BEST_OF)
    a, f = ade_fde(point, ex.future)
    out["learned_point"] = {"ade": float(a.mean()), "fde": float(f.mean())}
    a, f = ade_fde(many, ex.future)
    out["learned_one_sample"] = {"ade": float(a[0].mean()), "fde": float(f[0].mean())}
    for k in sorted(set(extra_best) | {BEST_OF}):
        out[f"learned_best_of_{k}"] = {"ade": float(a[:k].min(0).mean()), "fde": float(f[:k].min(0).mean())}
    return out


def standard_protocol(data: str, runs: Path, decoder: str) -> dict:
    scenes = {}
    for scene in STANDARD_SCENES:
        run = runs / f"standard_{decoder}_{scene}"
        if not run.is_dir():
            print(f"  {run}: missing, skipped", flush=True)
            continue
        cfg, params = load_predictor(run)
        test = full_history(examples_for(data, "standard", "test", cfg.model, scene))
        val = full_history(examples_for(data, "standard", "val", cfg.model, scene))
        scenes[scene] = score(test, cfg.model.dt, cfg, params, best_sigma(val, cfg.model.dt))
        print(f"  {scene}: {json.dumps({k: v for k, v in scenes[scene].items() if k != 'windows'})}", flush=True)
    if scenes:
        cols = [k for k in next(iter(scenes.values())) if k != "windows"]
        scenes["average"] = {c: {m: float(np.mean([scenes[s][c][m] for s in scenes])) for m in ("ade", "fde")} for c in cols}
    return scenes


def planner_horizon(data: str, model_dir: Path) -> dict:
    cfg, params = load_predictor(model_dir)
    out = {}
    for scene in ("zara1", "zara2", "univ"):
        ex = examples_for(data, "standard", "test", cfg.model, scene)  # the whole scene, on the model's own grid
        out[scene] = score(ex, cfg.model.dt, cfg, params, None, extra_best=(6,))
    cols = [k for k in out["zara1"] if k != "windows"]
    out["average"] = {c: {m: float(np.mean([out[s][c][m] for s in ("zara1", "zara2", "univ")])) for m in ("ade", "fde")}
                      for c in cols}
    return out


def decoder_choice(data: str, runs: Path, decoders) -> dict:
    """The planner-protocol models of each decoder on their validation split (how the bundled
    decoder is chosen: never on the evaluation scenes)."""
    out = {}
    for dec in decoders:
        run = runs / f"planner_{dec}"
        if not run.is_dir():
            continue
        cfg, params = load_predictor(run)
        val = examples_for(data, "planner", "val", cfg.model)
        out[dec] = score(val, cfg.model.dt, cfg, params, None, extra_best=(6,))
        print(f"  {dec}: {json.dumps(out[dec])}", flush=True)
    return out


def cost(model_dir: Path, humans: int = 40, steps: int = 64, calls: int = 50) -> dict:
    from mrrd_jax.world.crowds import Crowd

    cfg, params = load_predictor(model_dir)
    rng = np.random.default_rng(0)
    start = rng.uniform(-6, 6, (humans, 1, 2))
    vel = rng.normal(0, 1.0, (humans, 1, 2))
    pos = start + vel * cfg.model.dt * np.arange(steps)[None, :, None]
    crowd = Crowd(positions=jnp.asarray(pos, jnp.float32), present=jnp.ones((humans, steps), bool))
    out = {"humans": humans, "horizon": 32}
    for k in (6, 20):
        fn = jax.jit(make_learned_predictor(cfg, params, key=jax.random.PRNGKey(0), samples=k), static_argnums=2)
        t0 = time.perf_counter()
        jax.block_until_ready(fn(crowd, jnp.int32(20), 32))
        compile_s = time.perf_counter() - t0
        times = []
        for i in range(calls):
            t = time.perf_counter()
            jax.block_until_ready(fn(crowd, jnp.int32(20 + i % 8), 32))
            times.append(time.perf_counter() - t)
        out[f"samples_{k}"] = {"compile_s": compile_s, "median_ms": 1e3 * float(np.median(times)),
                               "p90_ms": 1e3 * float(np.percentile(times, 90)), "calls": calls}
    return out


def add_to_card(model_dir: Path, result: dict) -> None:
    from mrrd_jax.world.learned import CARD_FILE, write_predictor_card

    avg = result["planner_horizon"]["average"]
    lines = ["Evaluation scenes zara1, zara2, univ (never trained on), 0.1 s, 32 steps, mean of the three scenes: "
             + "; ".join(f"{name} ADE/FDE {avg[name]['ade']:.3f} / {avg[name]['fde']:.3f} m" for name in avg)]
    if "cost" in result:
        c = result["cost"]
        lines.append(f"Cost, 40 humans, jitted, {result['machine']['cpus']}-CPU machine: "
                     + ", ".join(f"K = {k.split('_')[1]}: {v['median_ms']:.1f} ms median per horizon"
                                 for k, v in c.items() if k.startswith("samples_")))
    lines.append(f"From `{result['command']}` (eval/results/bench_predictor.json).")
    card_file = model_dir / CARD_FILE
    card = json.loads(card_file.read_text())
    card["benchmark"] = lines
    card_file.write_text(json.dumps(card, indent=2, sort_keys=True))
    write_predictor_card(model_dir)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "eth_ucy"))
    ap.add_argument("--runs", default=str(ROOT / "runs" / "predictor"))
    ap.add_argument("--model", default=str(BUNDLED_DIR), help="the predictor of parts 2 and 3 (default: the bundled one)")
    ap.add_argument("--decoders", nargs="+", default=["latent", "multihead"])
    ap.add_argument("--parts", nargs="+", default=["decoders", "standard", "planner", "cost"],
                    choices=["decoders", "standard", "planner", "cost"])
    ap.add_argument("--out", default=str(ROOT / "eval" / "results" / "bench_predictor.json"))
    ap.add_argument("--card", action="store_true", help="write the planner-horizon and cost figures into --model's "
                    "model card (model_card.json, MODEL_CARD.md, manifest)")
    args = ap.parse_args()
    result = {"machine": {"cpus": os.cpu_count(), "platform": jax.default_backend(), "load_before": os.getloadavg()[0]},
              "command": " ".join(["python", "eval/bench_predictor.py"] + sys.argv[1:])}
    if "decoders" in args.parts:
        print("decoder choice: planner protocol, validation split", flush=True)
        result["decoder_choice"] = decoder_choice(args.data, Path(args.runs), args.decoders)
    if "standard" in args.parts:
        result["standard_protocol"] = {}
        for dec in args.decoders:
            print(f"standard protocol, {dec} decoder", flush=True)
            result["standard_protocol"][dec] = standard_protocol(args.data, Path(args.runs), dec)
    if "planner" in args.parts:
        print("planner horizon, evaluation scenes", flush=True)
        result["planner_horizon"] = planner_horizon(args.data, Path(args.model))
        print(json.dumps(result["planner_horizon"]["average"]), flush=True)
    if "cost" in args.parts:
        result["cost"] = cost(Path(args.model))
        print(json.dumps(result["cost"]), flush=True)
    result["machine"]["load_after"] = os.getloadavg()[0]
    write_json(args.out, result)
    if args.card and "planner_horizon" in result:
        add_to_card(Path(args.model), result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
