"""Tests of mrrd_jax.train (and the train part of the CLI): learning, determinism, resume."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from conftest import TRAINED_STEPS, cached_eval_loss, cached_train_step, leaves_equal, tiny_model_config
from mrrd_jax import cli
from mrrd_jax import train as train_lib
from mrrd_jax.checkpoint import CONFIG_FILE, CheckpointError, load_params
from mrrd_jax.config import DiffusionConfig, TrainedModelConfig, replace
from mrrd_jax.train import CHECKPOINT_DIR, init_state, train

# a failed orbax restore (corrupt-checkpoint test) leaves callbacks on a closed asyncio loop
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


def _steps_on_disk(out_dir) -> list[int]:
    return sorted(int(p.name) for p in (out_dir / CHECKPOINT_DIR).iterdir() if p.name.isdigit())


def _copy_run(trained_run, dst):
    shutil.copytree(trained_run["out_dir"], dst)
    return dst


def test_loss_decreases_on_a_tiny_set(tiny_cfg, train_bank):
    step = cached_train_step(tiny_cfg)
    state = init_state(tiny_cfg)
    losses = []
    for _ in range(150):
        state, loss = step(state, train_bank)
        losses.append(float(loss))
    losses = np.asarray(losses)
    assert np.all(np.isfinite(losses))
    first, last = losses[:20].mean(), losses[-20:].mean()
    assert 0.7 < first < 1.3  # the zero-initialised output predicts eps = 0: loss ~ 1
    assert last < 0.6 * first, (first, last)


def test_same_seed_gives_bit_identical_state(tiny_cfg, train_bank):
    step = cached_train_step(tiny_cfg)
    a, b = init_state(tiny_cfg), init_state(tiny_cfg)
    assert leaves_equal(a, b)
    for _ in range(5):
        a, _ = step(a, train_bank)
    for _ in range(5):
        b, _ = step(b, train_bank)
    assert int(a.step) == int(b.step) == 5
    assert leaves_equal(a.params, b.params)
    assert leaves_equal(a.ema_params, b.ema_params)
    assert leaves_equal(a.opt_state, b.opt_state)
    assert np.array_equal(np.asarray(a.key), np.asarray(b.key))


def test_other_seed_gives_other_weights(tiny_cfg):
    other = replace(tiny_cfg, train=replace(tiny_cfg.train, seed=1))
    assert not leaves_equal(init_state(tiny_cfg).params, init_state(other).params)


def test_train_writes_run_directory(trained_run, tiny_cfg):
    out = trained_run
    run = Path(out["out_dir"])
    assert out["start_step"] == 0 and out["final_step"] == TRAINED_STEPS == int(out["state"].step)
    assert TrainedModelConfig.from_json((run / CONFIG_FILE).read_text()) == tiny_cfg
    steps = _steps_on_disk(run)
    assert steps[-1] == TRAINED_STEPS and len(steps) <= tiny_cfg.train.max_to_keep
    history = json.loads((run / "history.json").read_text())
    assert history == out["history"]
    assert [h["step"] for h in history] == list(range(5, TRAINED_STEPS + 1, 5))
    vals = [h["val_loss"] for h in history if "val_loss" in h]
    assert len(vals) == TRAINED_STEPS // 50 and all(np.isfinite(vals))
    assert history[-1]["loss"] < history[0]["loss"]
    assert (run / "loss.png").stat().st_size > 0
    assert out["steps_per_s"] > 0 and out["compile_s"] >= 0
    leaves = jax.tree.leaves(out["state"].ema_params)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves)


def _interrupt_at(monkeypatch, cfg, n: int) -> None:
    """Make train() see a Ctrl-C when it is about to take step n + 1."""
    real_step = cached_train_step(cfg)

    def interrupting_step_factory(_cfg):
        def step(state, bank):
            if int(state.step) == n:
                raise KeyboardInterrupt
            return real_step(state, bank)

        return step

    monkeypatch.setattr(train_lib, "make_train_step", interrupting_step_factory)
    monkeypatch.setattr(train_lib, "make_eval_loss", cached_eval_loss)


def test_interrupt_then_rerun_equals_straight_run(tmp_path, tiny_cfg, train_bank, val_bank, trained_run, monkeypatch, capsys):
    """N steps, Ctrl-C, rerun train() in the same directory to 2N == 2N steps straight."""
    n = TRAINED_STEPS // 2  # 75: a logging step but not a checkpoint step (those are 50, 100, 150)
    _interrupt_at(monkeypatch, tiny_cfg, n)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_cfg, train_bank, val_bank, tmp_path, progress=False)
    assert _steps_on_disk(tmp_path)[-1] == n  # the interrupt saved a checkpoint first
    assert f"saved checkpoint at step {n}" in capsys.readouterr().out

    monkeypatch.setattr(train_lib, "make_train_step", cached_train_step)
    resumed = train(tiny_cfg, train_bank, val_bank, tmp_path, progress=False)
    straight = trained_run
    assert resumed["start_step"] == n and resumed["final_step"] == TRAINED_STEPS
    for field in ("params", "ema_params", "opt_state", "key", "step"):
        assert leaves_equal(getattr(resumed["state"], field), getattr(straight["state"], field)), field
    assert resumed["history"] == straight["history"]


def test_rerun_of_a_finished_run_does_nothing(tmp_path, tiny_cfg, train_bank, trained_run, fast_train):
    run = _copy_run(trained_run, tmp_path / "run")
    out = train(tiny_cfg, train_bank, None, run, progress=False)
    assert out["start_step"] == out["final_step"] == TRAINED_STEPS
    assert out["steps_per_s"] is None
    assert leaves_equal(out["state"].params, trained_run["state"].params)


def test_no_resume_starts_over_and_replaces_old_checkpoints(tmp_path, tiny_cfg, train_bank, trained_run, monkeypatch):
    # the old run holds steps 100 and 150; a fresh run stopped at step 60 must leave 50 and 60,
    # not silently keep serving the old step 150 (orbax skips saves at steps <= its latest)
    run = _copy_run(trained_run, tmp_path / "run")
    _interrupt_at(monkeypatch, tiny_cfg, 60)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_cfg, train_bank, None, run, resume=False, progress=False)
    assert _steps_on_disk(run) == [50, 60]
    assert json.loads((run / "history.json").read_text())[-1]["step"] == 60
    _, ema = load_params(run)  # the new run's step-60 weights, not the old run's step 150
    assert not leaves_equal(ema, trained_run["state"].ema_params)


def test_resume_with_other_model_config_raises_naming_config_json(tmp_path, trained_run, tiny_cfg, train_bank):
    shutil.copy(trained_run["out_dir"] + "/" + CONFIG_FILE, tmp_path / CONFIG_FILE)
    other = replace(tiny_cfg, model=tiny_model_config(base_channels=16))
    with pytest.raises(CheckpointError, match=r"config\.json: the model config stored there differs"):
        train(other, train_bank, None, tmp_path, progress=False)
    other = replace(tiny_cfg, diffusion=DiffusionConfig(steps=20))
    with pytest.raises(CheckpointError, match=r"config\.json: the diffusion config stored there differs"):
        train(other, train_bank, None, tmp_path, progress=False)
    # the stored config was left as it was
    assert TrainedModelConfig.from_json((tmp_path / CONFIG_FILE).read_text()) == tiny_cfg


def test_resume_with_corrupt_checkpoint_raises(tmp_path, tiny_cfg, train_bank, trained_run):
    run = _copy_run(trained_run, tmp_path / "run")
    latest = run / CHECKPOINT_DIR / str(TRAINED_STEPS)
    for f in (latest / "state").rglob("*"):
        if f.is_file():
            f.write_bytes(b"\0garbage")
    with pytest.raises(CheckpointError, match=rf"cannot restore training checkpoint step {TRAINED_STEPS}"):
        train(tiny_cfg, train_bank, None, run, progress=False)


def test_train_and_export_python_api(tmp_path, trained_run, tiny_cfg, train_bank, val_bank, fast_train):
    """What `mrrd-jax train --export` runs, on the tiny model (the CLI default model is slow)."""
    from mrrd_jax.planner import load_planner
    from mrrd_jax.workflows import train_and_export

    run = _copy_run(trained_run, tmp_path / "run")  # finished: train() resumes and stops at once
    result = train_and_export(tiny_cfg, train_bank, val_bank, {"source": "test"}, run, export=tmp_path / "export", progress=False)
    summary = result["summary"]
    assert summary["resumed_from_step"] == summary["steps"] == TRAINED_STEPS
    assert np.isfinite(summary["final_train_loss"]) and np.isfinite(summary["final_val_loss"])
    card = json.loads((tmp_path / "export" / "model_card.json").read_text())
    assert card["parameters"] > 0 and card["data"] == {"source": "test"}
    assert card["sample_statistics"]["checks"]["no_nan"] is True
    # how raw samples continue a pinned velocity (issue 14's join): every row measured, finite
    join = card["join_statistics"]["rows"]
    assert {(r["urgency"], r["start"]) for r in join} == {(u, s) for u in (50, 80, 120) for s in ("straight", "turned")}
    assert all(np.isfinite([r["acc_join"], r["acc_next"], r["acc_later"]]).all() for r in join)
    planner = load_planner(tmp_path / "export")
    assert planner.card == card
    assert leaves_equal(planner.params, result["state"].ema_params)
    # the Markdown card train/train_bundled.py writes beside it (with the data block a real run records)
    from mrrd_jax.model_card import write_markdown_card

    card["data"] = {"source": "test", "scenes": ["synthetic"], "dt_s": 0.1, "train_tracks": 1, "train_window_starts": 1,
                    "val_tracks": 1, "track_length_s": {}, "starts_reaching_u": {}}
    (tmp_path / "export" / "model_card.json").write_text(json.dumps(card))
    write_markdown_card(tmp_path / "export")
    text = (tmp_path / "export" / "MODEL_CARD.md").read_text()
    assert "## The join" in text and text.count("| turned | no |") == 3
    assert load_planner(tmp_path / "export").card == card  # the refreshed manifest lists both files


# ---------------------------------------------------------------------------------------
# CLI (`mrrd-jax train`)
# ---------------------------------------------------------------------------------------


def test_cli_train_plumbs_arguments(tmp_path, monkeypatch, capsys):
    # The real 3-step run at the default model size takes ~35 s on 2 busy cores (compile plus a
    # validation every step), so the training itself is stubbed; test_train_and_export_python_api
    # runs the same workflow for real on the tiny model.
    import mrrd_jax.workflows as workflows

    seen = {}

    def fake_train_and_export(cfg, train_bank, val_bank, data_info, out_dir, *, export=None, resume=True, progress=True):
        seen.update(cfg=cfg, data_info=data_info, out_dir=out_dir, export=export, resume=resume, progress=progress, bank=train_bank)
        return {"summary": {"steps": cfg.train.steps, "out_dir": str(out_dir)}, "state": None}

    monkeypatch.setattr(workflows, "train_and_export", fake_train_and_export)
    rc = cli.main(["train", "--data", "synthetic", "--steps", "3", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    cfg = seen["cfg"]
    assert cfg.train.steps == 3
    assert cfg.train.checkpoint_every <= 3 and cfg.train.val_every <= 3 and cfg.train.warmup_steps <= 3
    assert cfg.model == TrainedModelConfig().model  # the CLI trains the default model
    assert seen["out_dir"] == str(tmp_path) and seen["export"] is None and seen["resume"] is True
    assert seen["data_info"]["source"] == "synthetic"
    assert seen["bank"].horizon == cfg.model.horizon
    out = capsys.readouterr().out
    assert "data: synthetic" in out
    assert json.loads(out[out.index("{"):])["steps"] == 3


def test_cli_train_missing_data_dir_returns_2(tmp_path, capsys):
    missing = tmp_path / "nonexistent"
    rc = cli.main(["train", "--data", str(missing), "--steps", "3", "--out", str(tmp_path / "run")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "mrrd-jax train: error" in err and str(missing) in err
    assert not (tmp_path / "run").exists()


def test_cli_train_rejects_nonpositive_steps(tmp_path, capsys):
    rc = cli.main(["train", "--data", "synthetic", "--steps", "0", "--out", str(tmp_path)])
    assert rc == 2 and "mrrd-jax train: error: --steps must be >= 1, got 0" in capsys.readouterr().err


def test_cli_demo_rejects_zero_robots_like_eval(tmp_path, capsys):
    rc = cli.main(["demo", "--robots", "0", "--out", str(tmp_path / "demo")])
    assert rc == 2 and "mrrd-jax demo: error: --robots must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()


@pytest.mark.parametrize("asset", ["model", "model_velocity"])
def test_a_bundled_planners_markdown_card_is_what_its_json_card_renders(asset, tmp_path):
    # MODEL_CARD.md is derived from model_card.json: a renderer change or a card edited by hand
    # without re-rendering shows here (python train/train_bundled.py --refresh-card --export DIR)
    import shutil
    from pathlib import Path

    from mrrd_jax.model_card import write_markdown_card

    folder = Path(__file__).resolve().parents[1] / "mrrd_jax" / "assets" / asset
    for name in ("model_card.json", "loss.png"):  # the card shows the loss curve where the file is
        if (folder / name).exists():
            shutil.copy(folder / name, tmp_path / name)
    write_markdown_card(tmp_path)
    assert (tmp_path / "MODEL_CARD.md").read_text() == (folder / "MODEL_CARD.md").read_text()
