"""The command line itself: a fast --help (no JAX), a first line before slow work, ``mrrd-jax plot``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from mrrd_jax import cli

ROOT = Path(__file__).resolve().parents[1]
PNG = b"\x89PNG\r\n\x1a\n"


def test_help_does_not_import_jax():
    """`mrrd-jax --help` and every subcommand's --help parse without importing JAX (they took ~3-7 s)."""
    script = (
        "import sys\n"
        "from mrrd_jax.cli import main\n"
        "for argv in (['--help'], ['eval', '--help'], ['plot', '--help'], ['demo', '--help'], ['bench', '--help'],"
        " ['train', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit as exc:\n"
        "        assert exc.code == 0, (argv, exc.code)\n"
        "heavy = sorted(m for m in ('jax', 'jaxlib', 'flax', 'matplotlib') if m in sys.modules)\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr
    assert "HEAVY []" in out.stdout, out.stdout
    assert "--planner" in out.stdout and "--gif" in out.stdout  # the eval and plot help were printed


def test_eval_choices_match_the_evaluation_module():
    from mrrd_jax import config, evaluation
    from mrrd_jax.baselines import BASELINES
    from mrrd_jax.world import predictors

    assert evaluation.PLANNERS == config.PLANNERS and evaluation.CROWDS == config.CROWDS
    assert set(config.PLANNERS) == set(config.MRRD_PLANNERS) | set(BASELINES)
    assert config.BUILTIN_PREDICTORS == predictors.BUILTIN


def test_slow_commands_print_a_first_line_at_once(tmp_path, capsys, monkeypatch):
    rc = cli.main(["eval", "--crowd", "ucy", "--reactive", "on", "--trials", "1", "--out", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("mrrd-jax eval: loading JAX")
    assert cli.main(["demo", "--robots", "0", "--out", str(tmp_path / "d")]) == 2
    assert capsys.readouterr().err.startswith("mrrd-jax demo: loading JAX")

    import mrrd_jax.bench as bench

    seen = {}
    monkeypatch.setattr(bench, "run_bench", lambda **kw: seen.update(kw) or {"ok": 1})
    assert cli.main(["bench", "--out", str(tmp_path / "b.json")]) == 0
    assert capsys.readouterr().err.startswith("mrrd-jax bench: loading JAX") and seen["progress"] is True


def test_bench_reports_each_measurement_before_it_starts(monkeypatch, capsys):
    import mrrd_jax.bench as bench

    planner = types.SimpleNamespace(config=types.SimpleNamespace(diffusion=types.SimpleNamespace(steps=100)))
    monkeypatch.setattr(bench, "_resolve_planner", lambda p: (planner, {"source": "stub"}))
    monkeypatch.setattr(bench, "bench_training", lambda cfg, steps: {"steps": steps})
    monkeypatch.setattr(bench, "bench_sampling", lambda p, b, s, r: {"batch": b, "steps": s})
    result = bench.run_bench(train_steps=3, sample_batches=(2, 5), repeats=1, progress=True)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "bench: loading the planner ..."
    assert lines[1].startswith("bench: training step") and "then 3 timed" in lines[1]
    steps = [100] + ([bench.RESPACED_STEPS] if bench.RESPACED_STEPS < 100 else [])
    assert lines[2:] == [f"bench: sampling {b} paths, {s} denoising steps (compile, then 1 timed) ..."
                         for s in steps for b in (2, 5)]
    assert len(result["sampling"]) == len(lines) - 2
    bench.run_bench(train_steps=3, sample_batches=(2,), repeats=1)  # progress off by default: silent
    assert capsys.readouterr().err == ""


# ----------------------------------------------------------------------------------------------
# mrrd-jax plot
# ----------------------------------------------------------------------------------------------

TRIALS, ROBOTS, HUMANS, STEPS = 3, 2, 3, 12  # a tiny synthetic eval folder, same files and keys as `eval --out`


def _trial(i: int) -> dict:
    t = np.arange(STEPS, dtype=np.float32)[:, None] * 0.1
    starts = np.array([[-4.0, -1.0 - i], [-4.0, 1.0 + i]], np.float32)
    goals = starts + np.array([8.0, 0.0], np.float32)
    positions = starts[:, None] + t[None] * np.array([5.0, 0.0], np.float32)
    humans = np.array([[0.0, -3.0], [1.0, 3.0], [2.0, 0.0]], np.float32)[:, None] + t[None] * np.array([0.0, 1.0], np.float32)
    present = np.ones((HUMANS, STEPS), bool)
    present[2, :4] = False
    circles = np.zeros((16, 3), np.float32)
    circles[0] = (0.0, 0.0, 1.0)
    times = np.array([0.4, 0.6, np.nan])
    return dict(positions=positions, starts=starts, goals=goals, robot_mask=np.array([True, True]),
                human_positions=humans, human_present=present, circles=circles,
                circle_mask=np.arange(16) == 0, boxes=np.zeros((4, 4), np.float32), box_mask=np.zeros(4, bool),
                bounds=np.array([-10, -10, 10, 10], np.float32), arrival_step=np.array([STEPS - 1, -1], np.int32),
                status=np.zeros((3, ROBOTS), np.int32), planned_flag=np.array([True, True, False]),
                expansions=np.zeros(3, np.int32), planning_times=times, walkers=np.int32(HUMANS),
                safety_adjusted=np.zeros((ROBOTS, STEPS - 1), bool))


def _record(i: int) -> dict:
    return {"trial": i, "rr": False, "rh": i == 1, "ro": False, "gr": 0.1 * i, "tt": 9.0 + i, "acc": 0.2, "tp": 0.5,
            "arrival": i != 1}


def _eval_folder(root: Path, *, finished: bool = True) -> Path:
    (root / "trials").mkdir(parents=True)
    trials = [_trial(i) for i in range(TRIALS)]
    for i, arrays in enumerate(trials):
        np.savez_compressed(root / "trials" / f"{i:04d}.npz", **arrays)
    (root / "trials.jsonl").write_text("".join(json.dumps(_record(i)) + "\n" for i in range(TRIALS)))
    (root / "options.json").write_text(json.dumps({"map": "empty", "robots": ROBOTS, "planner": "mrrd", "execute": 16}))
    if finished:
        np.savez_compressed(root / "trials.npz", **{k: np.stack([t[k] for t in trials]) for k in trials[0]})
        summary = {"rr": 0.0, "rh": 1 / 3, "ro": 0.0, "sr": 2 / 3, "arrival": 2 / 3, "halted": 0.0, "rh_full": 1 / 3,
                   "sr_full": 2 / 3, "gr": 0.1, "tp": 0.5, "tt": 10.0, "acc": 0.2, "trials": TRIALS, "robots": ROBOTS,
                   "map": "empty", "crowd": "social_force", "planner": "mrrd",
                   "config": {"world": {"dt": 0.1, "execute": 16, "robot_radius": 0.15, "human_radius": 0.3}}}
        (root / "summary.json").write_text(json.dumps(summary))
        (root / "table.md").write_text("| method |\n")
    return root


def _is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == PNG


def test_plot_writes_the_pictures_of_an_eval_folder(tmp_path, capsys):
    folder = _eval_folder(tmp_path / "run")
    assert cli.main(["plot", str(folder), "--trials", "0,2", "--gif", "1"]) == 0
    captured = capsys.readouterr()
    plots = folder / "plots"
    names = ["trial_0000.png", "trial_0002.png", "planning_times.png", "metrics.png"]
    assert all(_is_png(plots / n) for n in names), sorted(p.name for p in plots.iterdir())
    assert not (plots / "trial_0001.png").exists()
    assert (plots / "trial_0001.gif").read_bytes()[:6] == b"GIF89a"
    assert captured.out.split() == [str(plots / n) for n in names] + [str(plots / "trial_0001.gif")]
    assert captured.err.startswith("mrrd-jax plot: ") and "note" not in captured.err

    out = tmp_path / "pictures"  # --out elsewhere; the default trials are the first ones (all 3 here)
    assert cli.main(["plot", str(folder), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"trial_{i:04d}.png" for i in range(TRIALS)] + ["planning_times.png", "metrics.png"])


def test_plot_draws_an_unfinished_run_from_its_trial_files(tmp_path, capsys):
    folder = _eval_folder(tmp_path / "run", finished=False)
    assert cli.main(["plot", str(folder), "--trials", "all"]) == 0
    err = capsys.readouterr().err
    assert "no trials.npz" in err and "no summary.json" in err
    assert all(_is_png(folder / "plots" / n) for n in ("trial_0002.png", "planning_times.png", "metrics.png"))


@pytest.mark.parametrize("args, message", [
    ([], "not an eval output folder"),
    (["--trials", "7"], "holds trials 0 to 2"),
    (["--trials", "x"], "expected trial numbers"),
    (["--gif", "9"], "--gif 9"),
])
def test_plot_errors_are_clear(tmp_path, capsys, args, message):
    folder = tmp_path / "not_eval"
    folder.mkdir()
    if args:
        folder = _eval_folder(tmp_path / "run")
    assert cli.main(["plot", str(folder), *args]) == 2
    err = capsys.readouterr().err
    assert "mrrd-jax plot: error:" in err and message in err, err
    assert cli.main(["plot", str(tmp_path / "missing")]) == 2 and "no such folder" in capsys.readouterr().err


def test_plot_refuses_an_npz_that_eval_did_not_write(tmp_path, capsys):
    folder = tmp_path / "odd"
    folder.mkdir()
    np.savez(folder / "trials.npz", positions=np.zeros((1, 2, 3, 2)))
    assert cli.main(["plot", str(folder)]) == 2
    assert "not written by `mrrd-jax eval`" in capsys.readouterr().err
