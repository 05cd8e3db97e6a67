"""mrrd-jax eval: result files, metrics recomputed from trials.npz, resume, errors before work."""

import json

import numpy as np
import pytest

from mrrd_jax.evaluation import EvalError, EvalOptions, check_options, recompute_summary, run_eval

KEYS = ("rr", "rh", "ro", "sr", "gr", "tt", "acc", "arrival")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    opt = EvalOptions(map="empty", robots=2, trials=2, crowd="social_force", samples=2, steps=2, seed=3)
    return opt, out, run_eval(opt, out, progress=False)


def test_result_files_and_summary_keys(small_run):
    opt, out, summary = small_run
    for name in ("summary.json", "trials.npz", "table.md", "trials.jsonl", "options.json"):
        assert (out / name).exists(), name
    on_disk = json.loads((out / "summary.json").read_text())
    for key in KEYS + ("tp", "trials", "robots", "map", "crowd", "planner", "seed", "config"):
        assert key in on_disk, key
    assert on_disk["trials"] == 2 and on_disk["robots"] == 2 and on_disk["planner"] == "mrrd"
    d = np.load(out / "trials.npz")
    assert d["positions"].shape[:2] == (2, 2) and np.isfinite(d["positions"]).all()
    assert "R-R" in (out / "table.md").read_text()
    # the defaults made explicit: the layer on, the social-force crowd reacting to the robots
    assert on_disk["safety"] == "on" and on_disk["execute"] == 16 and on_disk["reactive_crowd"] is True
    assert on_disk["config"]["safety"]["enabled"] is True
    for key in ("rh_full", "sr_full", "rh_seen", "walkers"):
        assert key in on_disk, key
    assert d["safety_adjusted"].shape == d["positions"].shape[:2] + (d["positions"].shape[2] - 1,)
    assert d["walkers"].shape == (2,) and (d["walkers"] > 0).all()


def test_metrics_recomputed_from_file_equal_summary(small_run):
    _, out, summary = small_run
    again = recompute_summary(out / "trials.npz")
    for key in KEYS:
        a, b = summary[key], again[key]
        assert (a is None and b is None) or np.isclose(a, b, equal_nan=True), (key, a, b)


def test_rerun_resumes_without_redoing_trials(small_run):
    opt, out, _ = small_run
    lines = (out / "trials.jsonl").read_text().splitlines()
    run_eval(opt, out, progress=False)
    assert (out / "trials.jsonl").read_text().splitlines() == lines


def test_a_finished_folder_without_its_trial_files_resumes_from_trials_npz(small_run, tmp_path):
    """A committed folder has no trials/ (git ignores it): its trials come back from trials.npz."""
    import shutil

    opt, out, _ = small_run
    copy = tmp_path / "clone"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns("trials"))
    before = np.load(copy / "trials.npz")
    before = {k: before[k] for k in before.files}
    lines = (copy / "trials.jsonl").read_text().splitlines()
    summary = run_eval(opt, copy, progress=False)
    assert summary["trials_run"] == 0
    assert (copy / "trials.jsonl").read_text().splitlines() == lines
    after = np.load(copy / "trials.npz")
    assert sorted(after.files) == sorted(before) and all(np.array_equal(after[k], before[k]) for k in before)
    assert sorted(p.name for p in (copy / "trials").iterdir()) == ["0000.npz", "0001.npz"]


def test_other_options_in_same_folder_are_refused(small_run):
    opt, out, _ = small_run
    with pytest.raises(EvalError, match="other options"):
        run_eval(EvalOptions(map="empty", robots=3, trials=2, crowd="social_force", samples=2, steps=2), out, progress=False)


@pytest.mark.parametrize(
    "opt, match",
    [
        (EvalOptions(map="atlantis"), "--map"),
        (EvalOptions(planner="magic"), "--planner"),
        (EvalOptions(crowd="zombies"), "--crowd"),
        (EvalOptions(predictor="oracle"), "--predictor"),
        (EvalOptions(robots=0), "--robots"),
        (EvalOptions(safety="maybe"), "--safety"),
        (EvalOptions(execute=5), "--execute"),
        (EvalOptions(planner="orca", crowd="social_force", safety="on"), "--safety"),
        (EvalOptions(planner="cobl", crowd="social_force", execute=4), "--execute"),
        (EvalOptions(crowd="ucy", reactive=True), "reactive crowd"),
        (EvalOptions(planner="orca", crowd="social_force", predictor="constant_velocity"),
         "--predictor constant_velocity: --planner orca uses no predictor"),
        (EvalOptions(crowd="social_force", scene="zara1"), "--scene 'zara1' picks the recordings of a UCY replay"),
        (EvalOptions(crowd="ucy", scene="zara1,atlantis"),
         r"--scene 'zara1,atlantis': unknown scene 'atlantis'; choose from eth, hotel, univ, zara1, zara2"),
        (EvalOptions(crowd="ucy", scene="univ,univ"), "univ named more than once"),
        (EvalOptions(crowd="ucy", replay_entry="teleport"), "--replay-entry 'teleport': choose one of recorded, walk"),
        (EvalOptions(crowd="social_force", replay_entry="walk"), "--replay-entry walk sets how a UCY replay's walkers"),
        (EvalOptions(crowd="social_force", finish="maybe"), "--finish 'maybe': choose one of on, off"),
        (EvalOptions(planner="orca", crowd="social_force", finish="off"), "--finish sets the MRRD planners' final"),
    ],
)
def test_bad_options_fail_before_work(opt, match, tmp_path):
    with pytest.raises(EvalError, match=match):
        check_options(opt, tmp_path / "out")


def test_ucy_without_data_folder_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("MRRD_DATA", str(tmp_path / "missing"))
    from mrrd_jax.data.eth_ucy import DataError

    with pytest.raises((EvalError, DataError), match="missing|data folder"):
        check_options(EvalOptions(crowd="ucy"), tmp_path / "out")


def test_unwritable_out_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(EvalError, match="not writable"):
        check_options(EvalOptions(crowd="social_force"), blocker / "sub")


def test_missing_baseline_extra_names_the_extra(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "pyrvo", None)  # import pyrvo now raises ImportError
    with pytest.raises(EvalError, match=r"mrrd-jax\[baselines\]"):
        check_options(EvalOptions(planner="orca", crowd="social_force"), tmp_path / "out")


def test_mrrd_sampler_overrides_refused_for_baselines(tmp_path):
    with pytest.raises(EvalError, match="--samples/--steps"):
        check_options(EvalOptions(planner="orca", crowd="social_force", samples=4), tmp_path / "out")


def test_orca_baseline_through_the_harness(tmp_path):
    pytest.importorskip("pyrvo")
    opt = EvalOptions(map="simple", robots=3, trials=2, crowd="social_force", planner="orca", seed=5)
    summary = run_eval(opt, tmp_path / "orca", progress=False)
    assert summary["planner"] == "orca" and summary["trials"] == 2
    assert "orca" in summary["config"] and "world" in summary["config"]
    again = recompute_summary(tmp_path / "orca" / "trials.npz")
    for key in KEYS:
        a, b = summary[key], again[key]
        assert (a is None and b is None) or np.isclose(a, b, equal_nan=True), (key, a, b)
    assert summary["tp"] >= 0.0 and np.isfinite(summary["tp"])
    assert "orca" in (tmp_path / "orca" / "table.md").read_text()


def test_a_folder_from_before_the_safety_layer_resumes_only_as_it_ran(tmp_path):
    """options.json / plan_config.json written before --safety, --execute and the reactive crowd
    existed: they ran without the layer, every 16 steps, a precomputed crowd."""
    from dataclasses import asdict, replace

    from mrrd_jax.evaluation import _check_resume, eval_plan_config, resolved_options

    old = EvalOptions(map="empty", robots=2, trials=2, crowd="social_force", seed=3)
    saved = {k: v for k, v in asdict(old).items() if k not in ("safety", "execute", "reactive")}
    (tmp_path / "options.json").write_text(json.dumps(saved))
    legacy_config = eval_plan_config(replace(old, safety="off")).to_dict()
    del legacy_config["safety"]
    (tmp_path / "plan_config.json").write_text(json.dumps(legacy_config))
    as_it_ran = replace(old, safety="off", reactive=False)
    _check_resume(tmp_path, as_it_ran, eval_plan_config(as_it_ran))  # accepted
    for now in (resolved_options(old), replace(as_it_ran, execute=8)):
        with pytest.raises(EvalError, match="other options"):
            _check_resume(tmp_path, now, eval_plan_config(now))
    with pytest.raises(EvalError, match="another plan configuration"):
        _check_resume(tmp_path, as_it_ran, eval_plan_config(replace(as_it_ran, safety="on")))


def test_execute_keeps_the_time_cap():
    from mrrd_jax.evaluation import eval_plan_config, execution_world

    for k, iterations in ((4, 44), (8, 22), (16, 11)):
        world = execution_world(k)
        assert world.execute == k and world.max_iterations == iterations
        assert eval_plan_config(EvalOptions(execute=k)).world == world


def test_cli_reactive_flag_reaches_the_options(tmp_path, capsys):
    from mrrd_jax import cli

    rc = cli.main(["eval", "--crowd", "ucy", "--reactive", "on", "--trials", "1", "--out", str(tmp_path / "e")])
    assert rc == 2 and "a reactive crowd needs --crowd social_force" in capsys.readouterr().err
    assert not (tmp_path / "e" / "options.json").exists()


def _data_root():
    from mrrd_jax.data.eth_ucy import find_data_root

    try:
        return find_data_root()
    except Exception:  # noqa: BLE001  (a bad MRRD_DATA: no data for these tests)
        return None


needs_data = pytest.mark.skipif(_data_root() is None, reason="ETH/UCY data folder not available")


def test_scene_names_resolve_and_old_folders_resume_as_they_ran(tmp_path):
    from dataclasses import asdict, replace

    from mrrd_jax.config import REPLAY_SCENES
    from mrrd_jax.data.eth_ucy import EVAL_SCENES, SCENES
    from mrrd_jax.evaluation import _check_resume, resolved_options

    assert set(REPLAY_SCENES) <= set(SCENES) and set(EVAL_SCENES) <= set(REPLAY_SCENES)
    assert resolved_options(EvalOptions(crowd="ucy")).scene == "zara1,zara2,univ"  # today's evaluation mix
    assert resolved_options(EvalOptions(crowd="ucy", scene=" zara1, univ")).scene == "zara1,univ"
    assert resolved_options(EvalOptions(crowd="social_force")).scene is None
    old = resolved_options(EvalOptions(planner="orca", robots=2, trials=2, crowd="ucy"))
    (tmp_path / "options.json").write_text(json.dumps({k: v for k, v in asdict(old).items() if k != "scene"}))
    _check_resume(tmp_path, old, None)  # a folder from before --scene replayed the mix
    with pytest.raises(EvalError, match="other options"):
        _check_resume(tmp_path, resolved_options(replace(old, scene="eth")), None)
    # a folder from before --replay-entry replayed the recorded entries, and resumes as such
    _check_resume(tmp_path, replace(old, replay_entry="recorded"), None)
    with pytest.raises(EvalError, match="other options"):
        _check_resume(tmp_path, replace(old, replay_entry="walk"), None)


def _legacy_folder_resumes_only_as_before(folder, on: EvalOptions, off: EvalOptions, option: str, section: str,
                                         field: str) -> None:
    """A folder written before ``option`` existed (options.json without it, plan_config.json without
    ``section.field``), run as ``off`` is today: it resumes with ``off`` and refuses ``on``."""
    from dataclasses import asdict

    from mrrd_jax.evaluation import _check_resume, eval_plan_config, resolved_options

    old_opt = resolved_options(off)
    (folder / "options.json").write_text(json.dumps({k: v for k, v in asdict(old_opt).items() if k != option}))
    saved = eval_plan_config(off).to_dict()
    del saved[section][field]
    (folder / "plan_config.json").write_text(json.dumps(saved))
    _check_resume(folder, old_opt, eval_plan_config(off))
    with pytest.raises(EvalError, match="other options|another plan configuration"):
        _check_resume(folder, resolved_options(on), eval_plan_config(on))


def test_finish_off_is_the_planner_before_it_and_old_folders_resume_as_such(tmp_path):
    """--finish off sets SamplerConfig.finish_speed = 0; a folder written before the final approach
    (options without "finish", a plan configuration without finish_speed) ran without it: it resumes
    with --finish off and refuses the default, instead of mixing trials of two planners."""
    from mrrd_jax.evaluation import eval_plan_config

    on, off = EvalOptions(crowd="social_force"), EvalOptions(crowd="social_force", finish="off")
    assert eval_plan_config(on).sampler.finish_speed is None and eval_plan_config(on).sampler.finish_pace > 0
    assert eval_plan_config(off).sampler.finish_speed == 0.0
    _legacy_folder_resumes_only_as_before(tmp_path, on, off, "finish", "sampler", "finish_speed")


def test_side_step_off_is_the_layer_before_it_and_old_folders_resume_as_such(tmp_path):
    """--side-step off sets SafetyConfig.side_step_speed = 0; an MRRD safety-on folder written before
    the side step (options without "side_step", a plan configuration without side_step_speed) ran
    without it: it resumes with --side-step off and refuses the default. Where there is no layer
    (--safety off, a baseline) the option is None, refused when given, and old folders resume."""
    from dataclasses import asdict

    from mrrd_jax.evaluation import _check_resume, eval_plan_config, resolved_options

    on, off = EvalOptions(crowd="social_force"), EvalOptions(crowd="social_force", side_step="off")
    assert resolved_options(on).side_step == "on" and eval_plan_config(on).safety.side_step_speed > 0
    assert eval_plan_config(off).safety.side_step_speed == 0.0
    assert resolved_options(EvalOptions(crowd="social_force", safety="off")).side_step is None
    assert resolved_options(EvalOptions(crowd="social_force", planner="orca")).side_step is None
    for bad, match in ((dict(side_step="sideways"), "choose one of on, off"),
                       (dict(side_step="off", safety="off"), "--safety off runs without it"),
                       (dict(side_step="on", planner="orca"), "--planner orca has none")):
        with pytest.raises(EvalError, match=match):
            check_options(EvalOptions(crowd="social_force", **bad), tmp_path / "x")
    _legacy_folder_resumes_only_as_before(tmp_path, on, off, "side_step", "safety", "side_step_speed")
    orca = tmp_path / "orca"
    orca.mkdir()
    orca_opt = resolved_options(EvalOptions(crowd="social_force", planner="orca"))
    (orca / "options.json").write_text(json.dumps({k: v for k, v in asdict(orca_opt).items() if k != "side_step"}))
    _check_resume(orca, orca_opt, None)


def test_evaluate_takes_a_sequence_of_scenes(tmp_path):
    from mrrd_jax.evaluation import evaluate

    with pytest.raises(EvalError, match="--scene 'zara1,univ' picks the recordings of a UCY replay"):
        evaluate(out=tmp_path / "e", crowd="social_force", planner="orca", scene=["zara1", "univ"])


def test_a_scene_missing_from_the_data_folder_is_a_clear_error(tmp_path):
    data = tmp_path / "eth_ucy"
    (data / "zara1").mkdir(parents=True)
    with pytest.raises(EvalError, match=r"--scene eth: cannot be replayed from the data folder .*raw/eth/seq_eth/obsmat.txt"):
        check_options(EvalOptions(crowd="ucy", scene="eth", data=str(data)), tmp_path / "out")


@needs_data
def test_the_eth_recording_can_be_replayed():
    from mrrd_jax.world.crowds import ucy_catalogue
    from mrrd_jax.world.maps import get_map

    crowd = ucy_catalogue(_data_root(), 2, scenes=("eth",), m=get_map("empty"))
    starting = np.asarray(crowd.present[:, :, 0].sum(axis=1))
    assert crowd.positions.shape[:1] == (2,) and np.all((starting >= 10) & (starting <= 20))


@needs_data
def test_cli_eval_runs_a_map_file_with_thirty_circles(tmp_path):
    # map files used to stop at 16 circles; the README's example holds 30 (and a box)
    pytest.importorskip("pyrvo")
    from mrrd_jax import cli
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "docs" / "maps" / "thirty_circles.json"
    out = tmp_path / "hall"
    rc = cli.main(["eval", "--map", str(example), "--crowd", "social_force", "--planner", "orca", "--robots", "3",
                   "--trials", "1", "--seed", "3", "--out", str(out), "--no-progress"])
    assert rc == 0
    got = np.load(out / "trials.npz")
    assert got["circles"].shape[1:] == (32, 3) and int(got["circle_mask"][0].sum()) == 30  # bucketed: 32 slots
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials"] == 1 and summary["map"] == str(example)


@needs_data
def test_cli_scene_replays_that_recording_and_records_it(tmp_path):
    pytest.importorskip("pyrvo")
    from mrrd_jax import cli
    from mrrd_jax.world.crowds import ucy_catalogue
    from mrrd_jax.world.maps import get_map

    out = tmp_path / "hotel"
    rc = cli.main(["eval", "--crowd", "ucy", "--scene", "hotel", "--planner", "orca", "--robots", "1", "--trials", "1",
                   "--seed", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    assert json.loads((out / "options.json").read_text())["scene"] == "hotel"
    assert json.loads((out / "summary.json").read_text())["scene"] == "hotel"
    want = ucy_catalogue(_data_root(), 1, scenes=("hotel",), m=get_map("empty"), seed=2)
    got = np.load(out / "trials.npz")
    steps = got["human_present"].shape[-1]  # the trial's timeline, the replay window's first steps
    present = np.asarray(want.present[0, :, :steps])
    np.testing.assert_array_equal(got["human_present"][0], present)
    np.testing.assert_allclose(got["human_positions"][0][present], np.asarray(want.positions[0, :, :steps])[present])


@needs_data
def test_cli_replay_entry_walk_replays_walking_entrants_and_records_it(tmp_path):
    pytest.importorskip("pyrvo")
    from mrrd_jax import cli
    from mrrd_jax.world.crowds import ucy_catalogue
    from mrrd_jax.world.maps import get_map

    out = tmp_path / "walk"
    rc = cli.main(["eval", "--crowd", "ucy", "--scene", "zara1", "--replay-entry", "walk", "--planner", "orca",
                   "--robots", "1", "--trials", "1", "--seed", "2", "--out", str(out), "--no-progress"])
    assert rc == 0
    assert json.loads((out / "options.json").read_text())["replay_entry"] == "walk"
    assert json.loads((out / "summary.json").read_text())["replay_entry"] == "walk"
    kw = dict(scenes=("zara1",), m=get_map("empty"), seed=2)
    want = ucy_catalogue(_data_root(), 1, entry="walk", **kw)
    recorded = ucy_catalogue(_data_root(), 1, **kw)
    got = np.load(out / "trials.npz")
    steps = got["human_present"].shape[-1]
    present = np.asarray(want.present[0, :, :steps])
    np.testing.assert_array_equal(got["human_present"][0], present)
    np.testing.assert_allclose(got["human_positions"][0][present], np.asarray(want.positions[0, :, :steps])[present])
    assert present.sum() > np.asarray(recorded.present[0, :, :steps]).sum()  # the same window, walked in and out


def test_run_tables_scene_folders_and_refusals(tmp_path, monkeypatch):
    import os
    import subprocess
    import sys
    from pathlib import Path

    scripts = Path(__file__).resolve().parents[1] / "eval"
    monkeypatch.syspath_prepend(str(scripts))
    import run_tables

    former = {"goal_relief": "off", "parked_yield": "off"}  # the arrival aids off: the names of every folder before them
    assert run_tables.variant_name("mrrd", "on", 16, "ucy") == "safety_on_k16_ucy_smooth_relief_yield"  # the defaults
    assert run_tables.variant_name("mrrd", "on", 16, "ucy", **former) == "safety_on_k16_ucy_smooth"
    assert run_tables.variant_name("mrrd", "on", 16, "ucy", motion="sharp", **former) == "safety_on_k16_ucy"  # old name
    assert (run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", **former)
            == "safety_on_k16_ucy_walk_smooth")
    assert (run_tables.variant_name("mrrd", "on", 16, "ucy", "zara1, univ", **former)
            == "safety_on_k16_ucy_zara1+univ_smooth")
    assert run_tables.variant_name("orca", None, 16, "ucy", "eth") == "ucy_eth"
    assert (run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", motion="continuous", **former)
            == "safety_on_k16_ucy_walk_continuous")
    assert (run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", model="runs/x/my_model", **former)
            == "safety_on_k16_ucy_walk_smooth_my_model")  # --model names its folder by the directory's name
    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", motion="sharp", **former) == \
        "safety_on_k16_ucy_walk"
    assert run_tables.variant_name("orca", None, 16, "ucy", "zara1", replay_entry="walk") == "ucy_zara1_walk"
    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", finish="off", motion="sharp",
                                   **former) == "safety_on_k16_ucy_walk_finishoff"
    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", side_step="off", **former) == \
        "safety_on_k16_ucy_walk_smooth_sidestepoff"
    assert "walks in from beyond the map's bounds" in run_tables.crowd_description("ucy", None, "orca", "walk")
    with pytest.raises(EvalError, match="unknown scene 'atlantis'"):
        run_tables.variant_name("mrrd", "on", 16, "ucy", "atlantis")
    assert "eth in the bundled model's training data" in run_tables.crowd_description("ucy", "eth,zara1", "mrrd")
    run = subprocess.run([sys.executable, str(scripts / "run_tables.py"), "--planner", "orca", "--predictor",
                          "constant_velocity", "--out", str(tmp_path / "t")], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert run.returncode == 2 and "--planner orca uses no predictor" in run.stderr, run.stderr[-1000:]
    assert not (tmp_path / "t").exists()  # refused before any folder was made


def test_diagnose_splits_acc_into_the_speed_floor_and_the_excess(tmp_path, monkeypatch):
    """eval/diagnose.py's acceleration_floor on a hand-made folder: robot 0 speeds up along a line from
    0.1 to 1 m/s, cruises and slows to 0.2 m/s as it arrives (its Acc is all floor: (2 x 1 - 0.1 -
    0.2) / trip), robot 1 zigzags at a constant 1 m/s and never arrives (floor 0, all excess); a
    padding slot is ignored; the Acc it reports is the metrics' own; a straight walker has none."""
    import dataclasses
    from pathlib import Path

    from mrrd_jax.config import WorldConfig
    from mrrd_jax.metrics import smoothness

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from diagnose import acceleration_floor

    dt, steps, arrive = WorldConfig().dt, 60, 40  # positions 0..59; robot 0 arrives at position 40
    up, down = np.linspace(0.1, 1.0, 10), np.linspace(1.0, 0.2, 9)
    speed0 = np.concatenate([up, np.ones(arrive - 19), down])  # v_0 .. v_39
    heading1 = np.where((np.arange(steps - 1) // 5) % 2 == 0, 0.3, -0.3)
    v = np.zeros((3, steps - 1, 2))
    v[0, :arrive, 0] = speed0
    v[1] = np.stack([np.cos(heading1), np.sin(heading1)], -1)
    pos = np.concatenate([np.zeros((3, 1, 2)), np.cumsum(v * dt, axis=1)], axis=1)[None].astype(np.float32)
    mask = np.array([[True, True, False]])
    arrival = np.array([[arrive, -1, -1]], np.int32)
    walker = (np.array([-5.0, 2.0]) + np.array([1.2, 0.0]) * dt * np.arange(steps)[:, None])[None, None]
    np.savez(tmp_path / "trials.npz", positions=pos, robot_mask=mask, arrival_step=arrival,
             human_positions=walker.astype(np.float32), human_present=np.ones((1, 1, steps), bool))
    (tmp_path / "summary.json").write_text(json.dumps({"config": {"world": dataclasses.asdict(WorldConfig())}}))

    f = acceleration_floor(tmp_path)
    samples = arrive - 1  # a_t, t = 1 .. A - 1
    floor0 = (2 * 1.0 - 0.1 - 0.2) / (samples * dt)
    acc0 = (0.9 + 0.8) / (samples * dt)  # the speed's total variation: it only goes up, then only down
    assert acc0 == pytest.approx(floor0)
    metric = float(smoothness(pos[0], mask[0], arrival[0], dt)[0])
    assert f["acc"] == pytest.approx(metric, rel=1e-5)
    assert f["floor"] == pytest.approx(floor0 / 2, rel=1e-4)  # robot 1's floor is 0 (constant speed)
    assert f["excess"] == pytest.approx(metric - floor0 / 2, rel=1e-4) and f["excess"] > 0.5
    assert f["top_speed"] == pytest.approx(1.0, abs=1e-4) and f["trip_s"] == pytest.approx((arrive + steps - 1) * dt / 2)
    assert f["humans"]["acc"] == pytest.approx(0.0, abs=1e-3) and f["humans"]["count"] == 1


def test_diagnose_says_why_the_layer_did_not_keep_a_collision_away(tmp_path, monkeypatch):
    """eval/diagnose.py's collision_causes on a hand-made folder of 4 trials, robot 0 standing at the
    origin and a human stepping from 0.5 m (1 m in trial 0) to 0.4 m at step 12: trial 0's human stood
    1 m off (the layer could keep clear: "kept", and he appeared in the window), trial 1's robot stands
    amid three humans 0.5 m off, 120 degrees apart (no velocity gets it out of all three: "trapped"),
    trial 2 has robot 1 0.32 m behind it (clear without the robots: "robots"), trial 3 an obstacle
    0.25 m behind it ("obstacles"). A trial without a contact is not listed."""
    import dataclasses
    from pathlib import Path

    from mrrd_jax.config import PlanConfig, WorldConfig

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from diagnose import collision_causes

    steps, trials = 15, 5
    robots = np.zeros((trials, 2, steps, 2), np.float32)
    robots[:, 1] = [5.0, 5.0]
    robots[2, 1] = [-0.32, 0.0]
    humans = np.full((trials, 3, steps, 2), 50.0, np.float32)
    present = np.ones((trials, 3, steps), bool)
    humans[:4, 0, :12] = [0.5, 0.0]
    humans[:4, 0, 12:] = [0.4, 0.0]
    humans[0, 0, :12] = [1.0, 0.0]
    present[0, 0, :5] = False
    for k, angle in ((1, 2 * np.pi / 3), (2, -2 * np.pi / 3)):
        humans[1, k] = [0.5 * np.cos(angle), 0.5 * np.sin(angle)]
    circles = np.zeros((trials, 16, 3), np.float32)
    circle_mask = np.zeros((trials, 16), bool)
    circles[3, 0], circle_mask[3, 0] = [-0.6, 0.0, 0.35], True
    np.savez(tmp_path / "trials.npz", positions=robots, robot_mask=np.ones((trials, 2), bool),
             human_positions=humans, human_present=present, circles=circles, circle_mask=circle_mask,
             boxes=np.zeros((trials, 4, 4), np.float32), box_mask=np.zeros((trials, 4), bool),
             bounds=np.tile(np.float32([-10, -10, 10, 10]), (trials, 1)))
    config = PlanConfig()
    (tmp_path / "summary.json").write_text(json.dumps({"config": {
        "world": dataclasses.asdict(WorldConfig()), "safety": dataclasses.asdict(config.safety),
        "sampler": dataclasses.asdict(config.sampler)}}))
    (tmp_path / "trials.jsonl").write_text("".join(json.dumps({"trial": t, "rh": t < 4}) + "\n" for t in range(trials)))
    out = collision_causes(tmp_path)
    rows = out["trials"]
    assert [(r["trial"], r["robot"], r["human"], r["step"]) for r in rows] == [(t, 0, 0, 12) for t in range(4)]
    assert [r["label"] for r in rows] == ["kept", "trapped", "robots", "obstacles"]
    assert [r["appeared"] for r in rows] == [True, False, False, False]
    assert [r["trapped_before_contact"] for r in rows] == [0, 10, 0, 0]
    assert all(r["steps"][r["label"]] == 10 and r["in_paper_window"] for r in rows)
    assert out["labels"] == {"trapped": 1, "robots": 1, "obstacles": 1, "robots and obstacles": 0, "kept": 1}


def test_diagnose_splits_the_acceleration_by_phase_and_by_the_layer(tmp_path, monkeypatch):
    """eval/diagnose.py's acceleration on a hand-made folder: one robot at 1 m/s along x turns by a
    velocity step of 0.3 m/s at the start of its second segment (second difference centred at
    phase 1, |a| = 3 m/s^2) and the layer changed one later step (|a| 2 m/s^2 on both second
    differences it spans); the rest is straight. The split puts each where it belongs."""
    import dataclasses
    from pathlib import Path

    from mrrd_jax.config import WorldConfig

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from diagnose import acceleration

    world = WorldConfig()
    dt, k, steps = world.dt, world.execute, 50  # positions 0..49, arrival at 49
    v = np.tile([1.0, 0.0], (steps - 1, 1))
    v[k + 1:, 1] += 0.3  # step k+1 (positions k+1 -> k+2) is the new segment's second step: phase 1
    v[30, 1] += 0.2  # a step the layer changed: a second difference of 0.2 / dt on either side
    pos = np.concatenate([np.zeros((1, 2)), np.cumsum(v * dt, axis=0)])[None, None].astype(np.float32)
    adjusted = np.zeros((1, 1, steps - 1), bool)
    adjusted[0, 0, 30] = True
    np.savez(tmp_path / "trials.npz", positions=pos, robot_mask=np.ones((1, 1), bool),
             arrival_step=np.array([[steps - 1]], np.int32), safety_adjusted=adjusted)
    (tmp_path / "summary.json").write_text(json.dumps({"config": {"world": dataclasses.asdict(world)}}))

    got = acceleration(tmp_path)
    phase1 = got["phases"][1]
    assert phase1["mean"] == pytest.approx(3.0 / 3, rel=1e-3)  # 3 m/s^2 once among the 3 phase-1 samples
    split = got["split"]
    assert sum(part["steps"] for part in split.values()) == pytest.approx(1.0)
    assert sum(part["sum_abs_acc"] for part in split.values()) == pytest.approx(1.0)
    assert split["layer"]["steps"] == pytest.approx(2 / (steps - 2)) and split["layer"]["mean"] == pytest.approx(2.0, rel=1e-3)
    assert split["join"]["sum_abs_acc"] == pytest.approx(3.0 / 7.0, rel=1e-3)  # the kink; the layer's 2 + 2
    assert split["other"]["mean"] == pytest.approx(0.0, abs=1e-3)
    assert split["layer"]["p99"] == pytest.approx(2.0, rel=1e-3) and split["other"]["p99"] == pytest.approx(0.0, abs=1e-3)
    assert 0.0 < split["join"]["p99"] <= 3.0 + 1e-3  # the kink is the largest of the join phases' steps
    # the kink's part along the mean velocity of its two steps, (1, 0.15) m/s: the speed grows
    along = 3.0 * 0.15 / np.hypot(1.0, 0.15)  # m/s^2
    assert phase1["speed_change"] == pytest.approx(along / 3, rel=1e-3)
    assert phase1["speed_part"] == pytest.approx(along / 3, rel=1e-3) and phase1["speed_part"] < phase1["mean"]
    assert got["phases"][5]["speed_change"] == pytest.approx(0.0, abs=1e-3)  # straight on
    # and its part across it, which turns the velocity: the two parts make up the kink's 3 m/s^2
    across = 3.0 * 1.0 / np.hypot(1.0, 0.15)
    assert phase1["turn_part"] == pytest.approx(across / 3, rel=1e-3)
    assert np.hypot(phase1["speed_part"] * 3, phase1["turn_part"] * 3) == pytest.approx(3.0, rel=1e-3)
    assert got["phases"][5]["turn_part"] == pytest.approx(0.0, abs=1e-3)
    assert split["other"]["turn_part"] == pytest.approx(0.0, abs=1e-3)
    assert got["turn_part"] > 0 and got["speed_part"] > 0 and got["acc"] == pytest.approx(7.0 / (steps - 2), rel=1e-3)


def test_diagnose_join_speeds_compare_the_plan_with_the_execution_at_clean_joins(monkeypatch):
    """eval/diagnose.py's join_speeds on hand-made arrays: 3 robots, 2 segments of K = 4 steps. Robot 0
    moves at 1 m/s, its second plan slows to 0.8 m/s and is executed as planned; robot 1's second
    segment had a step changed by the layer, robot 2 arrives inside it: neither counts."""
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from diagnose import join_speeds

    k, dt, h = 4, 0.1, 6
    speeds = np.array([1.0] * k + [0.8] * k)  # m/s over the 8 executed steps
    x = np.concatenate([[0.0], np.cumsum(speeds * dt)])
    pos = np.zeros((1, 3, 2 * k + 1, 2))
    pos[0, :, :, 0] = x
    planned = np.zeros((1, 2, 3, h, 2))
    for i in range(2):
        planned[0, i, :, : k + 1, 0] = x[i * k : i * k + k + 1]
    status = np.zeros((1, 2, 3), np.int32)
    flag = np.ones((1, 2), bool)
    adjusted = np.zeros((1, 3, 2 * k), bool)
    adjusted[0, 1, k + 1] = True
    arrival = np.array([[-1, -1, k + 2]])
    got = join_speeds(pos, planned, status, flag, adjusted, arrival, k, dt)
    assert got["joins"] == 1 and got["before"] == pytest.approx(1.0)
    np.testing.assert_allclose(got["plan"], [0.8] * 4, rtol=1e-6)
    np.testing.assert_allclose(got["executed"], [0.8] * 4, rtol=1e-6)
    assert got["max_deviation_m"] == pytest.approx(0.0, abs=1e-9)
    pos[0, 0, k + 2 :, 1] += 0.05  # the execution leaves the plan: it shows
    assert join_speeds(pos, planned, status, flag, adjusted, arrival, k, dt)["max_deviation_m"] == pytest.approx(0.05)


def test_diagnose_sorts_the_robots_that_never_arrived(tmp_path, monkeypatch):
    """eval/diagnose.py's missed_arrivals on a hand-made folder: robot 0 arrived, robot 1 ends 0.5 m
    short with a human standing 0.1 m from its goal (goal taken), robot 2 came within 1 m and ended
    5 m away (walked away), robot 3 is short with nobody near its goal (on its way); a padding slot
    is ignored."""
    import dataclasses
    from pathlib import Path

    from mrrd_jax.config import WorldConfig
    from mrrd_jax.status import STATUS_NO_FEASIBLE, STATUS_OK

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from diagnose import missed_arrivals

    steps = 20
    goals = np.array([[[0.0, 0.0], [5.0, 0.0], [0.0, 5.0], [-5.0, 0.0], [9.0, 9.0]]], np.float32)
    pos = np.repeat(goals[:, :, None], steps, axis=2).copy()  # everyone sits on its goal ...
    pos[0, 1] += [0.5, 0.0]  # ... but robot 1, 0.5 m short
    pos[0, 2, :10] += [0.0, 0.8]
    pos[0, 2, 10:] += [0.0, 5.0]  # robot 2: 0.8 m, then 5 m away
    pos[0, 3] += [0.0, 2.0]  # robot 3: 2 m short throughout
    humans = np.full((1, 2, steps, 2), 50.0, np.float32)
    humans[0, 0] = [5.1, 0.0]  # standing on robot 1's goal
    status = np.full((1, 3, 5), STATUS_OK, np.int32)
    status[0, 1:, 2] = STATUS_NO_FEASIBLE
    np.savez(tmp_path / "trials.npz", positions=pos, goals=goals, robot_mask=np.array([[True] * 4 + [False]]),
             arrival_step=np.array([[3, -1, -1, -1, -1]], np.int32), human_positions=humans,
             human_present=np.ones((1, 2, steps), bool), status=status)
    (tmp_path / "summary.json").write_text(json.dumps({"config": {
        "world": dataclasses.asdict(WorldConfig()), "safety": {"enabled": True, "human_margin": 0.1}}}))
    missed = missed_arrivals(tmp_path)
    rows = missed["rows"]
    assert missed["taken_within_m"] == pytest.approx(0.45 + 0.1 - 0.2) and missed["trials"] == 1
    assert [(r["robot"], r["kind"]) for r in rows] == [(1, "goal taken"), (2, "walked away"), (3, "on its way")]
    assert rows[1]["no_feasible_horizons"] == 2 and rows[1]["closest_m"] == pytest.approx(0.8, abs=1e-5)


def test_diagnose_sorts_mid_trip_crawls_by_what_stands_ahead(tmp_path, monkeypatch):
    """eval/diagnose.py's stalls on a hand-made folder: robot 0 is parked on its goal 1 m ahead of
    robot 1, which walks at 1 m/s and then waits behind it (never arriving); robot 2 stands beside a
    human, robot 3 stands alone; neither the parked robot nor a padding slot is counted, nor the
    first 5 steps; robot 2's human, standing still ahead of it, counts as standing ahead, and not
    once he stands behind it."""
    import dataclasses
    from pathlib import Path

    from mrrd_jax.config import WorldConfig

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from diagnose import stalls

    steps, dt = 60, WorldConfig().dt
    goals = np.array([[[3.0, 0.0], [6.0, 0.0], [6.0, 5.0], [6.0, -5.0], [9.0, 9.0]]], np.float32)
    pos = np.zeros((1, 5, steps, 2), np.float32)
    pos[0, 0] = [3.0, 0.0]
    pos[0, 1, :, 0] = np.minimum(np.arange(steps), 20) * 1.0 * dt  # 1 m/s up to x = 2 m (step 20), then waits
    pos[0, 2] = [0.0, 5.0]
    pos[0, 3] = [0.0, -5.0]
    pos[0, 4] = [9.0, 9.0]
    humans = np.full((1, 1, steps, 2), [0.5, 5.0], np.float32)
    np.savez(tmp_path / "trials.npz", positions=pos, goals=goals, robot_mask=np.array([[True] * 4 + [False]]),
             arrival_step=np.array([[0, -1, -1, -1, -1]], np.int32), human_positions=humans,
             human_present=np.ones((1, 1, steps), bool))
    (tmp_path / "summary.json").write_text(json.dumps({"config": {"world": dataclasses.asdict(WorldConfig())}}))
    assert stalls(tmp_path)["layer_adjusted"] is None  # a folder from before safety_adjusted was recorded
    adjusted = np.zeros((1, 5, steps - 1), bool)
    adjusted[0, 2, 10:20] = True  # the layer moved robot 2 (beside the human) for 10 of its crawl steps
    adjusted[0, 2, :5] = True  # and in its first 5 steps, which are no crawl
    with np.load(tmp_path / "trials.npz") as d:
        arrays = dict(d)
    np.savez(tmp_path / "trials.npz", **arrays, safety_adjusted=adjusted)
    st = stalls(tmp_path)
    assert st["layer_adjusted"] == {"parked robot ahead": 0, "human within 1 m": 10, "neither": 0}
    waits = steps - 1 - 20  # robot 1's steps k -> k+1 from step 20 on
    idle = steps - 1 - 5  # robots 2 and 3: every step after the first 5
    assert st["steps"] == {"parked robot ahead": waits, "human within 1 m": idle, "neither": idle}
    assert st["moving_steps"] == 3 * idle
    assert st["blocked_missed"] == [{"trial": 0, "robot": 1, "blocked_steps": waits}]
    assert st["standing_human_ahead"] == idle  # robot 2's human stands still 0.5 m ahead on its way
    arrays["human_positions"] = np.full((1, 1, steps, 2), [-0.5, 5.0], np.float32)  # now behind it
    np.savez(tmp_path / "trials.npz", **arrays, safety_adjusted=adjusted)
    behind = stalls(tmp_path)
    assert behind["steps"]["human within 1 m"] == idle and behind["standing_human_ahead"] == 0


def test_parked_yield_is_on_by_default_and_old_folders_resume_without_it(tmp_path, monkeypatch):
    """The MRRD planners' parked yield is on by default (SamplerConfig.parked_yield, since 2026-12-25) and
    --parked-yield off turns it off; a folder written before the option, or while it was off by default
    (its options.json says "off"), ran without it and resumes only with --parked-yield off; a baseline
    records "off" and refuses "on"; the tables' folders say "_yield" when it is on."""
    from dataclasses import asdict
    from pathlib import Path

    from mrrd_jax.config import PlanConfig
    from mrrd_jax.evaluation import _check_resume, eval_plan_config, resolved_options

    on, off = EvalOptions(crowd="social_force"), EvalOptions(crowd="social_force", parked_yield="off")
    assert PlanConfig().sampler.parked_yield is True and resolved_options(on).parked_yield == "on"
    assert eval_plan_config(on).sampler.parked_yield is True and eval_plan_config(off).sampler.parked_yield is False
    _legacy_folder_resumes_only_as_before(tmp_path, on, off, "parked_yield", "sampler", "parked_yield")
    written_off = tmp_path / "off_by_default"  # written with the option while off was the default
    written_off.mkdir()
    (written_off / "options.json").write_text(json.dumps(asdict(resolved_options(off))))
    (written_off / "plan_config.json").write_text(json.dumps(eval_plan_config(off).to_dict()))
    _check_resume(written_off, resolved_options(off), eval_plan_config(off))
    with pytest.raises(EvalError, match="other options"):
        _check_resume(written_off, resolved_options(on), eval_plan_config(on))
    orca = EvalOptions(planner="orca", crowd="social_force")
    assert resolved_options(orca).parked_yield == "off"
    check_options(EvalOptions(planner="orca", crowd="social_force", parked_yield="off"), tmp_path / "z")
    with pytest.raises(EvalError, match="--parked-yield 'maybe': choose one of on, off"):
        check_options(EvalOptions(crowd="social_force", parked_yield="maybe"), tmp_path / "x")
    with pytest.raises(EvalError, match="--parked-yield sets the MRRD planners' search"):
        check_options(EvalOptions(planner="orca", crowd="social_force", parked_yield="on"), tmp_path / "y")
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    import run_tables

    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", goal_relief="off") == \
        "safety_on_k16_ucy_walk_smooth_yield"


def test_join_blend_sets_the_world_and_old_folders_resume_without_it(tmp_path, monkeypatch):
    """--join-blend N sets WorldConfig.join_blend (0: off, the default configuration); a folder written
    before the option ran without it and resumes as such; more steps than --execute, a non-int and a
    baseline are refused; the tables get their own folder and Reproduce line."""
    from pathlib import Path

    from mrrd_jax.evaluation import eval_plan_config

    off, on = EvalOptions(crowd="social_force"), EvalOptions(crowd="social_force", join_blend=8)
    assert eval_plan_config(off).world.join_blend == 0 and eval_plan_config(on).world.join_blend == 8
    assert eval_plan_config(EvalOptions(crowd="social_force", join_blend=4, execute=8)).world.execute == 8
    _legacy_folder_resumes_only_as_before(tmp_path, on, off, "join_blend", "world", "join_blend")
    with pytest.raises(EvalError, match=r"--join-blend 8: 0 \(off\) or an int of steps from 2 to --execute \(4\)"):
        check_options(EvalOptions(crowd="social_force", join_blend=8, execute=4), tmp_path / "x")
    with pytest.raises(EvalError, match="--join-blend 1"):  # rewrites no waypoint
        check_options(EvalOptions(crowd="social_force", join_blend=1), tmp_path / "x")
    with pytest.raises(EvalError, match="--join-blend needs the safety layer"):
        check_options(EvalOptions(crowd="social_force", join_blend=8, safety="off"), tmp_path / "x")
    with pytest.raises(EvalError, match="--join-blend 2.5"):
        check_options(EvalOptions(crowd="social_force", join_blend=2.5), tmp_path / "x")
    with pytest.raises(EvalError, match="--join-blend sets the MRRD planners' execution"):
        check_options(EvalOptions(planner="orca", crowd="social_force", join_blend=4), tmp_path / "y")
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    import run_tables

    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", motion="continuous",
                                   join_blend=8) == "safety_on_k16_ucy_walk_continuous_relief_yield_blend8"
    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", motion="continuous", join_blend=8,
                                   goal_relief="off", parked_yield="off") == "safety_on_k16_ucy_walk_continuous_blend8"
    run_tables.write_results(tmp_path, {}, "perfect", 50, motion="continuous", join_blend=8)
    reproduce = (tmp_path / "RESULTS.md").read_text().split("Reproduce: ")[1]
    assert "--motion continuous" in reproduce and "--join-blend 8`" in reproduce


def test_gentle_acceleration_sets_the_layer_and_old_folders_resume_without_it(tmp_path, monkeypatch):
    """--gentle-acceleration A sets SafetyConfig.gentle_acceleration (None: off, the default); a folder
    written before the option ran without it and resumes as such; a value above the layer's hard limit,
    --safety off and a baseline are refused; the tables get their own folder and Reproduce line."""
    from pathlib import Path

    from mrrd_jax.evaluation import eval_plan_config

    off, on = EvalOptions(crowd="social_force"), EvalOptions(crowd="social_force", gentle_acceleration=3.0)
    assert eval_plan_config(off).safety.gentle_acceleration is None
    assert eval_plan_config(on).safety.gentle_acceleration == 3.0
    _legacy_folder_resumes_only_as_before(tmp_path, on, off, "gentle_acceleration", "safety", "gentle_acceleration")
    with pytest.raises(EvalError, match=r"--gentle-acceleration 9.0: a number of m/s\^2 in \(0, 8.0\]"):
        check_options(EvalOptions(crowd="social_force", gentle_acceleration=9.0), tmp_path / "x")
    with pytest.raises(EvalError, match="--gentle-acceleration sets the MRRD planners' safety layer"):
        check_options(EvalOptions(crowd="social_force", gentle_acceleration=3.0, safety="off"), tmp_path / "x")
    with pytest.raises(EvalError, match="--gentle-acceleration sets the MRRD planners' safety layer"):
        check_options(EvalOptions(planner="orca", crowd="social_force", gentle_acceleration=3.0), tmp_path / "y")
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    import run_tables

    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", gentle_acceleration=3.0) == \
        "safety_on_k16_ucy_walk_smooth_relief_yield_gentle3"
    run_tables.write_results(tmp_path, {}, "perfect", 50, gentle_acceleration=2.5)
    reproduce = (tmp_path / "RESULTS.md").read_text().split("Reproduce: ")[1]
    assert "--gentle-acceleration 2.5`" in reproduce


def test_goal_relief_is_on_by_default_at_the_layers_clearance_and_old_folders_resume_without_it(tmp_path,
                                                                                                  monkeypatch):
    """The MRRD planners' goal relief is on by default (SamplerConfig.goal_relief, since 2026-12-25) at
    the safety layer's human_margin, and --goal-relief off turns it off (None); a folder written before
    the option ran without it and resumes as such; a baseline records "off" and refuses "on"; the
    tables' folders say "_relief" when it is on."""
    from pathlib import Path

    from mrrd_jax.config import PlanConfig
    from mrrd_jax.evaluation import eval_plan_config, resolved_options

    on, off = EvalOptions(crowd="social_force"), EvalOptions(crowd="social_force", goal_relief="off")
    assert PlanConfig().sampler.goal_relief == PlanConfig().safety.human_margin > 0
    assert resolved_options(on).goal_relief == "on"
    assert eval_plan_config(off).sampler.goal_relief is None
    assert eval_plan_config(on).sampler.goal_relief == eval_plan_config(on).safety.human_margin > 0
    _legacy_folder_resumes_only_as_before(tmp_path, on, off, "goal_relief", "sampler", "goal_relief")
    assert resolved_options(EvalOptions(planner="orca", crowd="social_force")).goal_relief == "off"
    with pytest.raises(EvalError, match="--goal-relief 'maybe': choose one of on, off"):
        check_options(EvalOptions(crowd="social_force", goal_relief="maybe"), tmp_path / "x")
    with pytest.raises(EvalError, match="--goal-relief sets the MRRD planners' guidance"):
        check_options(EvalOptions(planner="orca", crowd="social_force", goal_relief="on"), tmp_path / "y")
    scripts = Path(__file__).resolve().parents[1] / "eval"
    monkeypatch.syspath_prepend(str(scripts))
    import run_tables

    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", parked_yield="off") == \
        "safety_on_k16_ucy_walk_smooth_relief"
    assert run_tables.variant_name("mrrd", "on", 16, "ucy", replay_entry="walk", goal_relief="off",
                                   parked_yield="off") == "safety_on_k16_ucy_walk_smooth"
    run_tables.write_results(tmp_path, {}, "perfect", 50, goal_relief="off", parked_yield="off")
    results = (tmp_path / "RESULTS.md").read_text()
    assert "goal relief off, parked yield off" in results
    assert "--goal-relief off --parked-yield off`" in results.split("Reproduce: ")[1]


def test_upsert_row_replaces_its_row_and_keeps_the_files_other_keys(tmp_path, monkeypatch):
    import json
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    import common

    out = tmp_path / "tune.json"
    common.upsert_row(out, {"variant": "a", "seed": 1, "rh": 0.1}, ("variant", "seed"), "cmd one", {"cpu": "x"})
    common.upsert_row(out, {"variant": "b", "seed": 1, "rh": 0.2}, ("variant", "seed"), "cmd two", {"cpu": "x"})
    document = json.loads(out.read_text())
    document["about"], document["outcome"] = "hand-written", {"kept": True}
    common.write_json(out, document)

    common.upsert_row(out, {"variant": "a", "seed": 1, "rh": 0.0}, ("variant", "seed"), "cmd three", {"cpu": "x"})
    got = json.loads(out.read_text())
    assert got["about"] == "hand-written" and got["outcome"] == {"kept": True}  # a rerun keeps the notes
    assert [(r["variant"], r["rh"], r["command"]) for r in got["rows"]] == [("b", 0.2, "cmd two"), ("a", 0.0, "cmd three")]
    assert got["command"] == "cmd three" and "loadavg_after" in got["machine"]


def test_compare_learned_marks_the_target_cell_by_cell_and_draws_the_figure(tmp_path, monkeypatch):
    """eval/compare_learned.py on hand-made summaries of two cells: learned_blend meets the target where its R-H
    is lower than constant velocity's and its SR not lower, not where R-H ties; a learned predictor not run is
    not counted and prints "-"; the figure is written and linked, and not drawn when nothing was run."""
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from compare_learned import main

    def write(predictor, safety, cell, rh, sr):
        folder = tmp_path / "after_bounds_fix" / "mrrd" / predictor / f"safety_{safety}_k16_ucy_walk_smooth_relief_yield"
        (folder / cell).mkdir(parents=True)
        (folder / cell / "summary.json").write_text(json.dumps({"rh": rh, "sr": sr, "arrival": 0.8}))

    write("constant_velocity", "on", "t1_empty_6", 0.04, 0.96)
    write("learned_blend", "on", "t1_empty_6", 0.02, 0.98)  # lower R-H, SR not lower: met
    write("constant_velocity", "on", "t1_empty_9", 0.02, 0.98)
    write("learned_blend", "on", "t1_empty_9", 0.02, 0.98)  # a tie: not met
    out = main(["--tables", str(tmp_path), "--out", str(tmp_path / "cmp.md")])
    text = out.read_text()
    on = text.split("### Safety layer on")[1].split("###")[0]
    assert "Target met: learned blend: 1 of 2 cells run." in on  # learned was not run: not counted
    assert "| empty, 6 robots | learned | - | - |" in on
    assert "| empty, 6 robots | learned blend | 0.02 |" in on and on.count("| yes |") == 1 and on.count("| no |") == 1
    assert (tmp_path / "cmp.png").stat().st_size > 1000 and "](cmp.png)" in text
    empty = main(["--tables", str(tmp_path / "none"), "--out", str(tmp_path / "none.md")])
    assert not (tmp_path / "none.png").exists() and "no cell run" in empty.read_text()


def test_compare_paired_pairs_the_trials_and_tests_the_discordant_ones(tmp_path, monkeypatch):
    """eval/compare_paired.py on two hand-made table sets of two cells (10 trials each): in t1_empty_6, A
    collides in trials 0-5 and B in none (6 discordant, all one way: p = 2 / 2^6), and A's Acc is lower in
    every trial (p = 2 / 2^10); in t3_spheres_10 the two agree. Trials that are not the same are refused."""
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "eval"))
    from compare_paired import main, sign_test

    assert sign_test(0, 0) == 1.0 and sign_test(3, 6) == 1.0
    assert sign_test(0, 6) == pytest.approx(2 / 64) and sign_test(6, 6) == pytest.approx(2 / 64)
    assert sign_test(1, 5) == pytest.approx(2 * 6 / 32)

    def write(folder, cell, rows):
        (folder / cell).mkdir(parents=True)
        (folder / cell / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))

    def trial(i, rh, acc, walkers=30, **kw):
        return {"trial": i, "rh": rh, "rh_full": rh, "collision": rh, "arrival": True, "acc": acc, "gr": 0.1,
                "num_robots": 6, "walkers": walkers, **kw}

    a, b = tmp_path / "a", tmp_path / "b"
    write(a, "t3_spheres_10", [trial(i, False, 0.5) for i in range(10)])  # written first: the order is the paper's
    write(b, "t3_spheres_10", [trial(i, False, 0.5) for i in range(10)])
    write(a, "t1_empty_6", [trial(i, i < 6, 0.4) for i in range(10)])
    write(b, "t1_empty_6", [trial(i, False, 0.6) for i in range(10)])
    out = tmp_path / "paired.json"
    results = main([str(a), str(b), "--out", str(out)])
    assert [r["cell"] for r in results] == ["t1_empty_6", "t3_spheres_10"]
    rh = results[0]["binary"]["rh"]
    assert (rh["a"], rh["b"], rh["only_a"], rh["only_b"]) == (0.6, 0.0, 6, 0) and rh["p"] == pytest.approx(2 / 64)
    acc = results[0]["continuous"]["acc"]
    assert (acc["a_lower"], acc["b_lower"]) == (10, 0) and acc["p"] == pytest.approx(2 / 1024)
    assert results[1]["binary"]["rh"]["p"] == 1.0 and results[1]["continuous"]["acc"]["a_lower"] == 0
    saved = json.loads(out.read_text())
    assert saved["pooled"]["binary"]["rh"] == {"only_a": 6, "only_b": 0, "p": pytest.approx(2 / 64)}
    assert saved["command"].startswith("python eval/compare_paired.py")
    # one cell folder against another compares that cell alone
    assert len(main([str(a / "t1_empty_6"), str(b / "t1_empty_6")])) == 1
    # not the same trials: a missing trial, or another crowd
    write(tmp_path / "c", "t1_empty_6", [trial(i, False, 0.6) for i in range(9)])
    with pytest.raises(SystemExit, match="different trials"):
        main([str(a), str(tmp_path / "c")])
    write(tmp_path / "d", "t1_empty_6", [trial(i, False, 0.6, walkers=31 if i == 4 else 30) for i in range(10)])
    with pytest.raises(SystemExit, match="trial 4 has walkers 30 in A and 31 in B"):
        main([str(a), str(tmp_path / "d")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit, match="no cell folder"):
        main([str(a), str(tmp_path / "empty")])
