"""mrrd-jax eval survives a kill: torn trials.jsonl tails, failed starts, SIGKILL at random points.

Every run here is the cheapest the harness has: ORCA (no diffusion model to compile), 2 robots,
3 trials, a social-force crowd. The uninterrupted reference run is computed once per module.
"""

import dataclasses
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from mrrd_jax.evaluation import EvalError, EvalOptions, read_trial_log, run_eval
from mrrd_jax.world.scenarios import ScenarioError

pytest.importorskip("pyrvo")

OPT = EvalOptions(map="empty", robots=2, trials=3, crowd="social_force", planner="orca", seed=5)
CLI_ARGS = ["eval", "--map", "empty", "--robots", "2", "--trials", "3", "--crowd", "social_force",
            "--planner", "orca", "--seed", "5", "--no-progress"]  # OPT on the command line
TIMED = ("tp", "planning_times", "frac_over_budget")  # wall-clock: differs between runs


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The folder of an uninterrupted run of OPT."""
    out = tmp_path_factory.mktemp("reference")
    run_eval(OPT, out, progress=False)
    return out


def _strict_json(text: str):
    def refuse(token):
        raise ValueError(f"{token} is not JSON")

    return json.loads(text, parse_constant=refuse)


def _untimed_records(folder) -> dict:
    lines = (folder / "trials.jsonl").read_text().splitlines()
    records = {}
    for line in lines:
        rec = _strict_json(line)
        records[rec["trial"]] = {k: v for k, v in rec.items() if k not in TIMED}
    assert len(lines) == len(records), "one line per trial"
    return records


def assert_same_trials(folder, reference):
    """``folder`` holds complete, valid records and arrays equal to the reference's (timings aside)."""
    assert (folder / "trials.jsonl").read_bytes().endswith(b"\n")
    assert _untimed_records(folder) == _untimed_records(reference)
    got, want = np.load(folder / "trials.npz"), np.load(reference / "trials.npz")
    assert sorted(got.files) == sorted(want.files)
    for key in want.files:
        if key != "planning_times":
            np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    summary = _strict_json((folder / "summary.json").read_text())
    assert summary["trials"] == OPT.trials and summary["sr"] == _strict_json((reference / "summary.json").read_text())["sr"]


def _copy(reference, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(reference, folder)
    return folder


def test_read_trial_log_keeps_complete_lines_only(tmp_path):
    log = tmp_path / "trials.jsonl"
    assert read_trial_log(log).records == {} and read_trial_log(log).torn is None  # no file yet
    log.write_bytes(b'{"trial": 0, "x": 1}\n\n{"trial": 1, "x": Infinity}\n{"trial": 0, "x": 2}\n{"trial": 2, "x"')
    got = read_trial_log(log)
    # a blank line skipped, a later record of a trial wins, older folders' Infinity tokens read
    assert got.records == {0: {"trial": 0, "x": 2}, 1: {"trial": 1, "x": float("inf")}}
    assert got.intact == log.read_bytes().rindex(b"\n") + 1 and "trial 2" in got.torn
    log.write_bytes(b'{"trial": 0}\n{"trial": 1, "x": tru\n')  # a damaged last line, newline and all
    assert read_trial_log(log).records == {0: {"trial": 0}} and "trial 1" in read_trial_log(log).torn


@pytest.mark.parametrize("tear", ["cut mid-line", "garbage last line"])
def test_a_torn_tail_is_dropped_with_a_warning_and_its_trial_rerun(reference, tmp_path, tear):
    folder = _copy(reference, tmp_path)
    log = folder / "trials.jsonl"
    data = log.read_bytes()
    last = data.rstrip(b"\n").rindex(b"\n") + 1  # start of trial 2's line
    log.write_bytes(data[:-40] if tear == "cut mid-line" else data[:last] + b'{"trial": 2, "rr": fal\n')
    with pytest.warns(UserWarning, match=r"trials\.jsonl: dropped the torn last line \(trial 2"):
        summary = run_eval(OPT, folder, progress=False)
    assert summary["trials_run"] == 1
    assert log.read_bytes().startswith(data[:last])  # the complete records kept, byte for byte
    assert_same_trials(folder, reference)


def test_a_resume_under_other_code_is_warned_and_counted(reference, tmp_path, monkeypatch):
    import mrrd_jax.machine

    ran_with = {_strict_json(line)["code"] for line in (reference / "trials.jsonl").read_text().splitlines()}
    assert ran_with == {mrrd_jax.machine.code_revision()}
    (code,) = ran_with
    assert code.startswith(("git:", "mrrd-jax "))
    folder = _copy(reference, tmp_path)
    log = folder / "trials.jsonl"
    lines = log.read_text().splitlines()
    first = _strict_json(lines[0])
    del first["code"]  # a record written before records named their code
    log.write_text("\n".join([json.dumps(first), lines[1]]) + "\n")  # trial 2 left to compute
    monkeypatch.setattr(mrrd_jax.machine, "code_revision", lambda: "git:0123456789ab")
    with pytest.warns(UserWarning, match=r"resuming trials computed by other code \(1 by .+, 1 by unrecorded\)"
                                         r"; this run computes the rest with git:0123456789ab"):
        summary = run_eval(OPT, folder, progress=False)
    assert summary["trials_run"] == 1
    assert summary["code"] == {code: 1, "git:0123456789ab": 1, "unrecorded": 1}
    assert _strict_json((folder / "summary.json").read_text())["code"] == summary["code"]
    assert _strict_json(log.read_text().splitlines()[2])["code"] == "git:0123456789ab"
    with warnings.catch_warnings(record=True) as caught:  # a finished folder only recomputes its summary
        warnings.simplefilter("always")
        run_eval(OPT, folder, progress=False)
    assert not [w for w in caught if "other code" in str(w.message)]


def test_a_damaged_line_before_the_last_is_an_error(reference, tmp_path):
    folder = _copy(reference, tmp_path)
    log = folder / "trials.jsonl"
    lines = log.read_bytes().split(b"\n")
    lines[1] = lines[1][:30]
    log.write_bytes(b"\n".join(lines))
    before = log.read_bytes()
    with pytest.raises(EvalError, match=r"trials\.jsonl: line 2 is not a complete trial record"):
        run_eval(OPT, folder, progress=False)
    assert log.read_bytes() == before


def test_a_failed_start_leaves_the_folder_free(reference, tmp_path):
    folder = tmp_path / "run"
    with pytest.raises(ScenarioError, match="could only place"):  # robots that cannot be placed
        run_eval(dataclasses.replace(OPT, robots=400), folder, progress=False)
    assert not (folder / "options.json").exists()
    # a start that failed after writing its setting (e.g. while compiling): no trial record yet
    (folder / "trials").mkdir()
    (folder / "options.json").write_text(json.dumps({**dataclasses.asdict(OPT), "planner": "mrrd", "robots": 9}))
    (folder / "plan_config.json").write_text("{}")
    run_eval(OPT, folder, progress=False)
    assert _strict_json((folder / "options.json").read_text())["planner"] == "orca"
    assert not (folder / "plan_config.json").exists()  # an ORCA run has none
    assert_same_trials(folder, reference)


def test_result_files_are_strict_json_with_null_reasons(reference):
    for line in (reference / "trials.jsonl").read_text().splitlines():
        rec = _strict_json(line)
        assert rec["min_obstacle_sdf"] is None and rec["nulls"]["min_obstacle_sdf"] == "no obstacle on the map"
    for name in ("summary.json", "options.json"):
        _strict_json((reference / name).read_text())


def _start(out, env):
    return subprocess.Popen([sys.executable, "-m", "mrrd_jax.cli", *CLI_ARGS, "--out", str(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _kill(proc) -> None:
    proc.send_signal(signal.SIGKILL)  # no-op when it already ended
    proc.wait(timeout=60)


@pytest.mark.slow
def test_killed_at_random_points_resumes_to_the_uninterrupted_result(reference, tmp_path):
    rng = random.Random(16)
    # a compilation cache of this test's own: the second and third processes skip the compiles
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "xla"),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    out = tmp_path / "killed"
    log = out / "trials.jsonl"
    # kill 1: while the trials are being written (each ORCA trial takes some ms)
    proc = _start(out, env)
    deadline = time.monotonic() + 240
    while proc.poll() is None and not (log.exists() and log.stat().st_size) and time.monotonic() < deadline:
        time.sleep(0.002)
    time.sleep(rng.uniform(0.0, 0.03))
    _kill(proc)
    # kill 2: anywhere in a start (imports, scenario building, warm-up)
    proc = _start(out, env)
    time.sleep(rng.uniform(0.5, 4.0))
    _kill(proc)
    done = subprocess.run([sys.executable, "-m", "mrrd_jax.cli", *CLI_ARGS, "--out", str(out)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert_same_trials(out, reference)
