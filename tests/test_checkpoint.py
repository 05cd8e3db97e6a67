"""Tests of mrrd_jax.checkpoint and mrrd_jax.planner: export/load round trips, clear errors, sampling."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from conftest import TRAINED_STEPS, leaves_equal
from mrrd_jax.checkpoint import (CARD_FILE, CONFIG_FILE, MANIFEST_FILE, PARAMS_DIR, CheckpointError, check_array_store,
                                 export_params, load_params, read_config, verify_manifest, write_manifest)
from mrrd_jax.planner import BUNDLED_MODEL, Planner, load_planner, planner_from_params
from mrrd_jax.train import CHECKPOINT_DIR

BUNDLED_COBL_MODEL = BUNDLED_MODEL.parent / "cobl_model"

N = 256  # samples per Planner.sample call (the model card's count: one compile for both)


@pytest.fixture(scope="module")
def ema(trained_run):
    return trained_run["state"].ema_params


@pytest.fixture(scope="module")
def exported(tmp_path_factory, trained_run, tiny_cfg, ema) -> Path:
    path = tmp_path_factory.mktemp("exported") / "planner"
    assert export_params(path, ema, tiny_cfg, card={"name": "tiny", "steps": TRAINED_STEPS}) == path.resolve()
    return path


@pytest.fixture(scope="module")
def planner(exported) -> Planner:
    return load_planner(exported)


def _copy(src, dst, keep_manifest: bool = False) -> Path:
    """A copy to damage or edit. Without its manifest (the default) the damage reaches the checks
    behind it (config parsing, the array store, orbax, shapes), as in a pre-manifest export."""
    shutil.copytree(src, dst)
    if not keep_manifest:
        (dst / MANIFEST_FILE).unlink(missing_ok=True)
    return dst


def _data_files(params_dir: Path) -> list[Path]:
    """The array data files of an OCDBT store (params/d/* and params/ocdbt.process_0/d/*)."""
    return sorted(f for f in params_dir.rglob("*") if f.is_file() and f.parent.name == "d")


def _largest_data_file(params_dir: Path) -> Path:
    """A data file the store certainly reads (array chunks). Files are named at random, and some
    under ocdbt.process_0/d/ (the per-process B-tree) are not read once merged into the root."""
    return max(_data_files(params_dir), key=lambda f: (f.stat().st_size, f.name))


def _edit_config(path: Path, section: str, **changes) -> None:
    data = json.loads((path / CONFIG_FILE).read_text())
    data[section].update(changes)
    (path / CONFIG_FILE).write_text(json.dumps(data))


# ---------------------------------------------------------------------------------------
# round trips
# ---------------------------------------------------------------------------------------


def test_export_then_load_is_bit_identical(exported, tiny_cfg, ema):
    assert sorted(p.name for p in exported.iterdir()) == sorted([CONFIG_FILE, CARD_FILE, PARAMS_DIR, MANIFEST_FILE])
    cfg, params = load_params(exported)
    assert cfg == tiny_cfg
    assert jax.tree.structure(params) == jax.tree.structure(ema)
    for (path, a), b in zip(jax.tree_util.tree_flatten_with_path(ema)[0], jax.tree.leaves(params)):
        assert a.dtype == b.dtype and a.shape == b.shape, jax.tree_util.keystr(path)
        assert np.array_equal(np.asarray(a), np.asarray(b)), jax.tree_util.keystr(path)


def test_export_overwrites_an_earlier_export(tmp_path, exported, tiny_cfg, ema):
    path = _copy(exported, tmp_path / "planner")
    scaled = jax.tree.map(lambda x: x * 2.0, ema)
    export_params(path, scaled, tiny_cfg)
    _, params = load_params(path)
    assert leaves_equal(params, scaled)
    assert (path / CARD_FILE).exists()  # an export without a card keeps the earlier card


def test_load_params_of_a_training_directory_gives_the_ema_weights(trained_run, tiny_cfg, ema):
    cfg, params = load_params(trained_run["out_dir"])
    assert cfg == tiny_cfg
    assert leaves_equal(params, ema)
    assert not leaves_equal(params, trained_run["state"].params)  # EMA, not the raw weights


def test_load_planner_from_export_and_from_training_directory(exported, trained_run, ema):
    a = load_planner(exported)
    b = load_planner(trained_run["out_dir"])
    assert isinstance(a, Planner) and isinstance(b, Planner)
    assert a.card == {"name": "tiny", "steps": TRAINED_STEPS} and b.card is None
    assert a.path == str(exported) and a.horizon == b.horizon == 16
    assert leaves_equal(a.params, ema) and leaves_equal(b.params, ema)


def test_read_config_round_trip(exported, tiny_cfg):
    assert read_config(exported) == tiny_cfg


# ---------------------------------------------------------------------------------------
# errors: every failure is a CheckpointError naming the path
# ---------------------------------------------------------------------------------------


def test_missing_directory_raises(tmp_path):
    missing = tmp_path / "nowhere"
    with pytest.raises(CheckpointError, match=rf"{missing}.*does not exist|does not exist.*{missing}"):
        load_params(missing)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_planner(missing)


def test_directory_without_config_raises(tmp_path):
    with pytest.raises(CheckpointError, match=rf"{tmp_path}: no config\.json"):
        load_params(tmp_path)


def test_config_without_weights_raises(tmp_path, exported):
    shutil.copy(exported / CONFIG_FILE, tmp_path / CONFIG_FILE)
    with pytest.raises(CheckpointError, match=r"neither an exported planner \(params/\) nor a training directory"):
        load_params(tmp_path)


@pytest.mark.parametrize(
    "text, problem",
    [("{not json", "not valid JSON"), ("[1, 2]", "expected a JSON object"), ('{"model": {"wings": 2}}', r"unknown field\(s\) \['wings'\]")],
)
def test_garbage_config_json_raises_naming_the_file(tmp_path, exported, text, problem):
    path = _copy(exported, tmp_path / "planner")
    (path / CONFIG_FILE).write_text(text)
    with pytest.raises(CheckpointError, match=rf"{path / CONFIG_FILE}.*{problem}"):
        load_params(path)


def test_config_that_cannot_build_a_model_raises_naming_the_file(tmp_path, exported):
    path = _copy(exported, tmp_path / "planner")
    _edit_config(path, "model", groups=3)  # 3 groups do not divide 8 channels
    with pytest.raises(CheckpointError, match=rf"{path / CONFIG_FILE}: the model config cannot build a model.*groups"):
        load_params(path)


def test_config_with_other_channel_width_raises_mentioning_shapes(tmp_path, exported):
    path = _copy(exported, tmp_path / "planner")
    _edit_config(path, "model", base_channels=16)
    with pytest.raises(CheckpointError, match=rf"{path}: weights do not match the config's model .*expected shape \(16,\), found \(8,\)"):
        load_params(path)


def test_config_with_other_depth_raises(tmp_path, exported):
    path = _copy(exported, tmp_path / "planner")
    _edit_config(path, "model", channel_mults=[1, 2, 4])
    with pytest.raises(CheckpointError, match=rf"{path}: cannot restore weights .*Structure mismatch"):
        load_params(path)


def test_training_directory_with_other_config_raises_mentioning_shapes(tmp_path, trained_run):
    path = _copy(trained_run["out_dir"], tmp_path / "run")
    _edit_config(path, "model", base_channels=16)
    with pytest.raises(CheckpointError, match=rf"{path}: cannot restore training checkpoint step {TRAINED_STEPS}: the stored weights do not "
                       r"match the config's model \(ema_params\..*: expected shape \(16,\), found \(8,\)"):
        load_params(path)


def _corrupt_truncate(params_dir: Path) -> None:
    for f in _data_files(params_dir):
        f.write_bytes(f.read_bytes()[:7])


def _corrupt_overwrite(params_dir: Path) -> None:
    for f in _data_files(params_dir):
        f.write_bytes(b"\x00garbage" * 8)


def _corrupt_delete_one(params_dir: Path) -> None:
    _largest_data_file(params_dir).unlink()


def _corrupt_delete_index(params_dir: Path) -> None:
    (params_dir / "manifest.ocdbt").unlink()


def _corrupt_metadata(params_dir: Path) -> None:
    (params_dir / "_METADATA").write_text("}{")


def _corrupt_empty(params_dir: Path) -> None:
    for f in list(params_dir.rglob("*")):
        if f.is_file():
            f.unlink()


@pytest.mark.parametrize("corrupt", [_corrupt_truncate, _corrupt_overwrite, _corrupt_delete_one, _corrupt_delete_index, _corrupt_metadata, _corrupt_empty])
def test_corrupt_exported_weights_raise_naming_the_path(tmp_path, exported, corrupt):
    path = _copy(exported, tmp_path / "planner")
    corrupt(path / PARAMS_DIR)
    with pytest.raises(CheckpointError, match=rf"{path}: cannot restore weights from {path / PARAMS_DIR}"):
        load_params(path)


def test_corrupt_training_checkpoint_raises_naming_the_path(tmp_path, trained_run):
    path = _copy(trained_run["out_dir"], tmp_path / "run")
    _corrupt_overwrite(path / CHECKPOINT_DIR / str(TRAINED_STEPS) / "state")
    with pytest.raises(CheckpointError, match=rf"{path}: cannot restore training checkpoint step {TRAINED_STEPS}"):
        load_params(path)


def test_training_directory_without_steps_raises(tmp_path, trained_run):
    path = tmp_path / "run"
    path.mkdir()
    shutil.copy(Path(trained_run["out_dir"]) / CONFIG_FILE, path / CONFIG_FILE)
    (path / CHECKPOINT_DIR).mkdir()
    with pytest.raises(CheckpointError, match="contains no checkpoint steps"):
        load_params(path)


def test_non_finite_weights_raise(tmp_path, tiny_cfg, ema):
    bad = jax.tree.map(lambda x: x.at[(0,) * x.ndim].set(np.nan) if x.ndim else x, ema)
    path = export_params(tmp_path / "planner", bad, tiny_cfg)
    with pytest.raises(CheckpointError, match="NaN or infinite"):
        load_params(path)


def test_export_refuses_weights_of_another_model(tmp_path, tiny_cfg, ema):
    from mrrd_jax.config import replace

    other = replace(tiny_cfg, model=replace(tiny_cfg.model, base_channels=16))
    with pytest.raises(CheckpointError, match="expected shape"):
        export_params(tmp_path / "planner", ema, other)
    assert not (tmp_path / "planner").exists()


def test_missing_bundled_model_is_a_clear_error(monkeypatch, tmp_path):
    import mrrd_jax.planner as planner_mod

    monkeypatch.setattr(planner_mod, "BUNDLED_MODEL", tmp_path / "absent")
    with pytest.raises(CheckpointError, match="bundled model is missing"):
        load_planner()


def test_array_store_check_reads_every_array_and_names_the_damage(tmp_path, exported):
    shapes = check_array_store(exported / PARAMS_DIR)
    assert len(shapes) == len(jax.tree.leaves(load_params(exported)[1])) and all(isinstance(s, tuple) for s in shapes.values())
    path = _copy(exported, tmp_path / "planner")
    victim = _largest_data_file(path / PARAMS_DIR)
    victim.write_bytes(victim.read_bytes()[:7])
    with pytest.raises(ValueError, match=rf"unreadable array \S+\.value: .*{path / PARAMS_DIR}"):  # the array and the store
        check_array_store(path / PARAMS_DIR)
    victim.unlink()
    with pytest.raises(ValueError, match=rf"unreadable array \S+\.value: .*{path / PARAMS_DIR}"):
        check_array_store(path / PARAMS_DIR)


# ---------------------------------------------------------------------------------------
# the sha256 manifest of an export
# ---------------------------------------------------------------------------------------


def _all_files(path: Path) -> list[str]:
    return sorted(f.relative_to(path).as_posix() for f in path.rglob("*") if f.is_file() and f.name != MANIFEST_FILE)


def test_export_writes_a_manifest_that_verifies(exported):
    data = json.loads((exported / MANIFEST_FILE).read_text())
    assert data["format"] == 1 and data["algorithm"] == "sha256"
    assert sorted(data["files"]) == _all_files(exported)  # every file but the manifest itself
    assert {CONFIG_FILE, CARD_FILE, f"{PARAMS_DIR}/_METADATA"} <= set(data["files"])
    entry = data["files"][CONFIG_FILE]
    assert entry["size"] == (exported / CONFIG_FILE).stat().st_size and len(entry["sha256"]) == 64
    assert verify_manifest(exported) is True


@pytest.mark.parametrize("model_dir", [BUNDLED_MODEL, BUNDLED_COBL_MODEL], ids=["model", "cobl_model"])
def test_bundled_models_verify_against_their_manifest(model_dir):
    t0 = time.perf_counter()
    assert verify_manifest(model_dir) is True
    assert time.perf_counter() - t0 < 2.0  # ~2 MB of hashing: milliseconds
    assert sorted(json.loads((model_dir / MANIFEST_FILE).read_text())["files"]) == _all_files(model_dir)


def _flip_a_byte(path: Path) -> str:
    f = _largest_data_file(path / PARAMS_DIR)
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    return f.relative_to(path).as_posix() + r" differs \(sha256\)"


def _delete_a_file(path: Path) -> str:
    f = _data_files(path / PARAMS_DIR)[0]
    f.unlink()
    return f.relative_to(path).as_posix() + " is missing"


def _truncate_a_file(path: Path) -> str:
    f = path / PARAMS_DIR / "_METADATA"
    size = f.stat().st_size
    f.write_bytes(f.read_bytes()[:10])
    return rf"{PARAMS_DIR}/_METADATA has 10 bytes, expected {size}"


def _edit_the_config(path: Path) -> str:
    _edit_config(path, "diffusion", steps=7)  # still a valid config: only the manifest notices
    return r"config\.json "


@pytest.mark.parametrize("damage", [_flip_a_byte, _delete_a_file, _truncate_a_file, _edit_the_config])
def test_damaged_copy_with_manifest_names_the_file(tmp_path, exported, damage):
    path = _copy(exported, tmp_path / "planner", keep_manifest=True)
    problem = damage(path)
    with pytest.raises(CheckpointError, match=rf"{path}: files differ from {MANIFEST_FILE} \({problem}"):
        load_params(path)
    with pytest.raises(CheckpointError, match=problem):
        load_planner(path)


def test_directory_without_manifest_still_loads(tmp_path, exported, ema):
    path = _copy(exported, tmp_path / "planner")
    assert not (path / MANIFEST_FILE).exists() and verify_manifest(path) is False
    assert leaves_equal(load_params(path)[1], ema)
    assert leaves_equal(load_planner(path).params, ema)


def test_unreadable_manifest_raises_naming_it(tmp_path, exported):
    path = _copy(exported, tmp_path / "planner", keep_manifest=True)
    (path / MANIFEST_FILE).write_text('{"format": 1, "algorithm": "sha256", "files": [1]}')
    with pytest.raises(CheckpointError, match=rf"{path / MANIFEST_FILE}: unreadable manifest"):
        load_params(path)


def test_files_added_by_the_export_helpers_join_the_manifest(tmp_path, exported, trained_run):
    from mrrd_jax.workflows import copy_training_record

    path = _copy(exported, tmp_path / "planner", keep_manifest=True)
    copy_training_record(trained_run["out_dir"], path)
    listed = json.loads((path / MANIFEST_FILE).read_text())["files"]
    assert {"loss.png", "training_history.json"} <= set(listed) and verify_manifest(path)
    (path / "notes.txt").write_text("unlisted files are ignored")
    assert verify_manifest(path)
    write_manifest(path)
    assert "notes.txt" in json.loads((path / MANIFEST_FILE).read_text())["files"]


_LOAD_DAMAGED = textwrap.dedent(
    """
    import sys
    from mrrd_jax.checkpoint import CheckpointError
    from mrrd_jax.planner import load_planner
    for path in sys.argv[1:]:
        try:
            load_planner(path)
        except CheckpointError as exc:
            print("CheckpointError:", exc, file=sys.stderr)
        else:
            print("loaded", path, file=sys.stderr)
    """
)


def test_loading_damaged_copies_prints_only_the_errors(tmp_path, exported, trained_run):
    """Orbax's failed parallel reads used to print 'RuntimeError: Event loop is closed' tracebacks
    (a race: none to ~200 per load, also at interpreter exit). One process loads several damaged
    copies, with and without a manifest; its stderr must be exactly one line per copy."""
    copies = []
    for i, corrupt in enumerate([_corrupt_delete_one, _corrupt_truncate, _corrupt_delete_one, _corrupt_overwrite]):
        path = _copy(exported, tmp_path / f"planner{i}", keep_manifest=i >= 2)
        corrupt(path / PARAMS_DIR)
        copies.append(path)
    run = _copy(trained_run["out_dir"], tmp_path / "run")
    _largest_data_file(run / CHECKPOINT_DIR / str(TRAINED_STEPS) / "state").unlink()
    bad_config = _copy(exported, tmp_path / "config")
    (bad_config / CONFIG_FILE).write_text("{not json")
    copies += [run, bad_config]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", _LOAD_DAMAGED, *map(str, copies)], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for noise in ("Event loop is closed", "Traceback", "RuntimeError"):
        assert noise not in proc.stderr, proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith("CheckpointError: ")]
    assert len(errors) == len(copies), proc.stderr[-3000:]
    for path, line in zip(copies, errors):
        assert str(path) in line


# ---------------------------------------------------------------------------------------
# Planner.sample
# ---------------------------------------------------------------------------------------


def test_sample_shape_start_finite_and_deterministic(planner):
    start, goal = np.array([1.5, -2.25], np.float32), np.array([6.0, 1.0], np.float32)
    key = jax.random.PRNGKey(0)
    a = planner.sample(key, start, goal, 40, N)
    b = planner.sample(key, start, goal, 40, N)
    c = planner.sample(jax.random.PRNGKey(1), start, goal, 40, N)
    assert a.shape == (N, planner.horizon, 2) and a.dtype == np.float32
    assert np.all(np.isfinite(a))
    np.testing.assert_array_equal(a[:, 0], np.broadcast_to(start, (N, 2)))  # exactly the start
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(c[:, 0] == start)


def test_sample_with_velocity_pins_the_second_waypoint(planner):
    start, vel = np.array([0.0, 1.0], np.float32), np.array([1.2, -0.4], np.float32)
    paths = planner.sample(jax.random.PRNGKey(2), start, [5.0, 5.0], 60, N, velocity=vel)
    np.testing.assert_array_equal(paths[:, 0], np.broadcast_to(start, (N, 2)))
    np.testing.assert_allclose(paths[:, 1], np.broadcast_to(start + 0.1 * vel, (N, 2)), atol=1e-6)
    assert np.all(np.isfinite(paths))


def test_sample_with_respaced_steps(planner):
    paths = planner.sample(jax.random.PRNGKey(3), [0.0, 0.0], [3.0, 0.0], 30, N, steps=3)
    assert paths.shape == (N, planner.horizon, 2) and np.all(np.isfinite(paths))
    assert np.all(paths[:, 0] == 0.0)


def test_sample_does_not_depend_on_the_planner_object(planner, exported):
    again = load_planner(exported)
    key = jax.random.PRNGKey(4)
    np.testing.assert_array_equal(planner.sample(key, [0, 0], [4, 4], 50, N), again.sample(key, [0, 0], [4, 4], 50, N))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(start=[np.nan, 0.0]), r"start contains NaN"),
        (dict(start=[0.0, 0.0, 0.0]), r"start must have shape \(2,\), got \(3,\)"),
        (dict(goal=[[1.0, 2.0]]), r"goal must have shape \(2,\), got \(1, 2\)"),
        (dict(goal=[np.inf, 1.0]), r"goal contains NaN or infinite"),
        (dict(velocity=[0.0, np.nan]), r"velocity contains NaN"),
        (dict(n=0), r"n must be a positive integer, got 0"),
        (dict(n=2.5), r"n must be a positive integer, got 2\.5"),
        (dict(urgency=40.5), r"urgency must be an integer number of waypoints"),
        (dict(steps=0), r"sample_steps must be in \[1, 10\]"),
    ],
)
def test_sample_rejects_bad_inputs_naming_the_field(planner, kwargs, match):
    args = dict(start=[0.0, 0.0], goal=[4.0, 0.0], urgency=40, n=4)
    args.update(kwargs)
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match=match):
        planner.sample(key, args.pop("start"), args.pop("goal"), args.pop("urgency"), args.pop("n"), **args)


def test_planner_from_params_matches_loaded_planner(planner, tiny_cfg, ema):
    fresh = planner_from_params(tiny_cfg, ema)
    key = jax.random.PRNGKey(5)
    np.testing.assert_array_equal(fresh.sample(key, [1, 1], [2, 2], 35, N), planner.sample(key, [1, 1], [2, 2], 35, N))


def test_bench_sampling_reports_throughput(planner):
    from mrrd_jax.bench import bench_sampling, machine_info

    row = bench_sampling(planner, N, None, repeats=1)
    assert row["batch"] == N and row["denoising_steps"] == planner.config.diffusion.steps
    assert row["finite"] is True and row["paths_per_s"] > 0 and row["first_call_s"] >= row["compile_s"] >= 0
    info = machine_info()
    assert info["jax_backend"] == jax.default_backend() and info["device_count"] >= 1
    with pytest.raises(ValueError, match="repeats must be >= 1"):
        bench_sampling(planner, N, None, repeats=0)
