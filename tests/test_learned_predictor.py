"""The learned human motion predictor (mrrd_jax.world.learned): observation, network, training,
checkpoints and its use as a rollout predictor.

Tiny configs (hidden 16, 6 observed / 8 predicted steps) with untrained weights for shapes,
masks, determinism and tracing; the bundled weights for the one behavioural check that needs a
trained model (a straight walker is predicted near straight); a fake ETH/UCY folder of synthetic
walkers for the ``train-predictor`` command.
"""

from __future__ import annotations

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from mrrd_jax.checkpoint import CheckpointError
from mrrd_jax.config import ConfigError, PredictorConfig, PredictorModelConfig, PredictorTrainConfig
from mrrd_jax.data.motion import (EVAL_SCENES, STANDARD_SCENES, SceneGrid, build_examples, protocol_splits)
from mrrd_jax.world.crowds import Crowd
from mrrd_jax.world.learned import (BUNDLED_DIR, create_predictor, export_predictor, load_predictor,
                                    make_learned_predictor, observe, predict, predictor_graphdef)
from mrrd_jax.world.predictors import PREDICTORS, get_predictor

TINY = PredictorModelConfig(obs_steps=6, pred_steps=8, neighbours=3, hidden=16, latent=4)
TINY_CFG = PredictorConfig(model=TINY, train=PredictorTrainConfig(steps=4, batch_size=8, samples=3, log_every=2,
                                                                  val_every=2, checkpoint_every=2))
KEY = jax.random.PRNGKey(0)


def tiny_params(cfg: PredictorModelConfig = TINY, seed: int = 0):
    return nnx.split(create_predictor(cfg, jax.random.PRNGKey(seed)), nnx.Param)[1]


def walkers(steps: int = 40, dt: float = 0.1) -> Crowd:
    """4 humans: 0 walks +x from step 0, 1 stands still, 2 appears at step 20, 3 is never there."""
    t = dt * np.arange(steps, dtype=np.float32)
    pos = np.zeros((4, steps, 2), np.float32)
    pos[0] = np.stack([-3 + 1.2 * t, np.zeros_like(t)], -1)
    pos[1] = [1.0, 1.0]
    pos[2] = np.stack([np.full_like(t, 2.0), -2 + 1.0 * t], -1)
    present = np.ones((4, steps), bool)
    present[2, :20] = False
    present[3] = False
    return Crowd(positions=jnp.asarray(pos), present=jnp.asarray(present))


# ---------------------------------------------------------------------------------------------- observation


def test_observe_masks_short_histories_and_absent_humans():
    crowd = walkers()
    obs = observe(crowd.positions, crowd.present, 22, TINY)
    o = TINY.obs_steps
    assert obs.history.shape == (4, o, 2) and obs.neighbours.shape == (4, TINY.neighbours, o, 2)
    np.testing.assert_array_equal(obs.history_mask[0], np.ones(o, bool))
    np.testing.assert_array_equal(obs.history_mask[2], [False] * (o - 3) + [True] * 3)  # seen since step 20
    assert not obs.history_mask[3].any()
    assert not np.asarray(obs.history)[2, : o - 3].any()  # unseen steps are zeros, not the absent positions
    np.testing.assert_allclose(obs.history[0, -1], crowd.positions[0, 22])
    # at step 2 only 3 steps exist
    early = observe(crowd.positions, crowd.present, 2, TINY)
    np.testing.assert_array_equal(early.history_mask[0], [False] * (o - 3) + [True] * 3)


def test_neighbours_are_the_nearest_present_humans_nearest_first():
    crowd = walkers()
    obs = observe(crowd.positions, crowd.present, 22, TINY)
    now = np.asarray(crowd.positions[:, 22])
    # human 1's neighbours: 0 and 2 (3 is absent), nearest first; the third slot is empty
    d0, d2 = np.linalg.norm(now[0] - now[1]), np.linalg.norm(now[2] - now[1])
    first, second = (0, 2) if d0 < d2 else (2, 0)
    np.testing.assert_allclose(obs.neighbours[1, 0, -1], now[first], atol=1e-6)
    np.testing.assert_allclose(obs.neighbours[1, 1, -1], now[second], atol=1e-6)
    assert not obs.neighbour_mask[1, 2].any()
    assert not obs.neighbour_mask[3].any()  # an absent human has no neighbours
    far = dataclasses.replace(TINY, neighbour_radius=0.5)
    assert not observe(crowd.positions, crowd.present, 22, far).neighbour_mask.any()


def test_neighbour_slots_are_padded_when_there_are_few_humans():
    crowd = walkers()
    two = observe(crowd.positions[:2], crowd.present[:2], 22, TINY)  # 2 humans, 3 neighbour slots
    assert two.neighbours.shape == (2, TINY.neighbours, TINY.obs_steps, 2)
    np.testing.assert_allclose(two.neighbours[0, 0, -1], crowd.positions[1, 22], atol=1e-6)
    assert two.neighbour_mask[0, 0].all() and not two.neighbour_mask[0, 1:].any()
    one = observe(crowd.positions[:1], crowd.present[:1], 22, TINY)
    assert one.neighbours.shape == (1, TINY.neighbours, TINY.obs_steps, 2) and not one.neighbour_mask.any()
    none = observe(crowd.positions[:0], crowd.present[:0], 22, TINY)
    assert none.neighbours.shape == (0, TINY.neighbours, TINY.obs_steps, 2)


def test_a_model_on_another_time_step_is_refused_and_typed_keys_work():
    standard = dataclasses.replace(TINY_CFG, model=dataclasses.replace(TINY, dt=0.4))
    with pytest.raises(ValueError, match="dt = 0.4 s"):
        make_learned_predictor(standard, tiny_params(), key=KEY)
    typed = make_learned_predictor(TINY_CFG, tiny_params(), key=jax.random.key(0), samples=2)
    raw = make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, samples=2)
    np.testing.assert_array_equal(np.asarray(typed(walkers(), 22, 8)[0]), np.asarray(raw(walkers(), 22, 8)[0]))


def test_examples_hold_the_recorded_future():
    crowd = walkers(steps=30)
    grid = SceneGrid("test", np.asarray(crowd.positions), np.asarray(crowd.present))
    ex = build_examples(grid, TINY)
    # human 0 and 1 from step 1 to 30 - 8 - 1; human 2 from step 21 (seen at t - 1 and t)
    assert len(ex) == 2 * 21 + 1
    i = int(np.nonzero(np.all(ex.history[:, -1] == np.asarray(crowd.positions[0, 5]), axis=1))[0][0])
    np.testing.assert_allclose(ex.future[i], crowd.positions[0, 6:14])


def test_protocols_keep_test_scenes_out_of_training():
    planner = protocol_splits("planner")
    assert not {s for s, _ in planner["train"] + planner["val"]} & set(EVAL_SCENES)
    for scene in STANDARD_SCENES:
        parts = protocol_splits("standard", scene)
        assert scene not in {s for s, _ in parts["train"] + parts["val"]}
        assert parts["test"] == [(scene, "all")]
    with pytest.raises(ValueError, match="needs --test-scene"):
        protocol_splits("standard")


def test_bad_predictor_configs_are_refused():
    with pytest.raises(ConfigError, match="predictor.model.decoder"):
        PredictorModelConfig(decoder="gan")
    with pytest.raises(ConfigError, match="obs_steps must be >= 2"):
        PredictorModelConfig(obs_steps=1)
    with pytest.raises(ConfigError, match="short_history"):
        PredictorTrainConfig(short_history=1.5)


# ---------------------------------------------------------------------------------------------- network


@pytest.mark.parametrize("decoder", ["latent", "multihead"])
def test_predictions_have_the_right_shapes_and_depend_only_on_the_key(decoder):
    cfg = dataclasses.replace(TINY, decoder=decoder, heads=5)
    params = tiny_params(cfg)
    crowd = walkers()
    obs = observe(crowd.positions, crowd.present, 22, cfg)
    g = predictor_graphdef(cfg)
    point, many = predict(g, params, obs, key=KEY, samples=4)
    assert point.shape == (4, cfg.pred_steps, 2) and many.shape == (4, 4, cfg.pred_steps, 2)
    assert np.isfinite(np.asarray(many)).all() and np.isfinite(np.asarray(point)).all()
    again = predict(g, params, obs, key=KEY, samples=4)[1]
    np.testing.assert_array_equal(np.asarray(many), np.asarray(again))
    other = predict(g, params, obs, key=jax.random.PRNGKey(1), samples=4)[1]
    assert not np.allclose(np.asarray(many), np.asarray(other))


def test_zero_residual_is_constant_velocity_in_the_own_frame():
    """With the network's last layers zeroed, the point prediction is the straight-line extrapolation."""
    params = jax.tree.map(jnp.zeros_like, tiny_params())
    crowd = walkers()
    obs = observe(crowd.positions, crowd.present, 22, TINY)
    point, _ = predict(predictor_graphdef(TINY), params, obs, key=KEY, samples=1)
    t = TINY.dt * np.arange(1, TINY.pred_steps + 1)
    np.testing.assert_allclose(point[0], np.asarray(crowd.positions[0, 22])[None] + t[:, None] * [1.2, 0.0], atol=1e-5)
    np.testing.assert_allclose(point[1], np.broadcast_to([1.0, 1.0], (TINY.pred_steps, 2)), atol=1e-6)  # standing


# ---------------------------------------------------------------------------------------------- predictor protocol


def test_rollout_predictor_rows_are_hypotheses_and_absent_humans_stay_absent():
    fn = make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, samples=3)
    crowd = walkers()
    positions, present = fn(crowd, 22, 12)  # a horizon past pred_steps + 1 = 9 is continued
    assert positions.shape == (12, 12, 2) and present.shape == (12, 12)
    np.testing.assert_array_equal(np.asarray(present[:, 0]), np.tile([True, True, True, False], 3))
    np.testing.assert_allclose(positions[4 * 2 + 0, 0], crowd.positions[0, 22])  # row s * M + i starts at human i
    obs = observe(crowd.positions, crowd.present, 22, TINY)
    _, many = predict(predictor_graphdef(TINY), tiny_params(), obs, key=jax.random.fold_in(KEY, 22), samples=3)
    for s_, i in ((0, 1), (2, 0), (1, 2)):  # row s * M + i holds sample s of human i
        np.testing.assert_allclose(positions[4 * s_ + i, 1 : TINY.pred_steps + 1], many[s_, i], atol=1e-5)
    point, pp = make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, rule="point")(crowd, 22, 5)
    assert point.shape == (4, 5, 2) and pp.shape == (4, 5)
    with pytest.raises(ValueError, match="rule must be one of"):
        make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, rule="mean")


def test_rollout_predictor_jits_vmaps_without_retracing_and_is_deterministic():
    traces = []
    inner = make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, samples=2)

    def counted(crowd, t0):
        traces.append(1)
        return inner(crowd, t0, 8)

    fn = jax.jit(counted)
    crowd = walkers()
    a = fn(crowd, jnp.int32(21))
    b = fn(crowd, jnp.int32(25))
    c = fn(crowd, jnp.int32(21))
    assert len(traces) == 1
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(c[0]))
    assert not np.allclose(np.asarray(a[0]), np.asarray(b[0]))
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), crowd)
    vm = jax.vmap(lambda cr, t: inner(cr, t, 8))(batch, jnp.asarray([21, 25], jnp.int32))
    np.testing.assert_allclose(np.asarray(vm[0][0]), np.asarray(a[0]), atol=1e-5)
    np.testing.assert_allclose(np.asarray(vm[0][1]), np.asarray(b[0]), atol=1e-5)


def test_first_step_uses_the_next_step_as_history_like_constant_velocity():
    fn = make_learned_predictor(TINY_CFG, jax.tree.map(jnp.zeros_like, tiny_params()), key=KEY, rule="point")
    crowd = walkers()
    positions, _ = fn(crowd, 0, 4)  # zero residual: constant velocity from steps 0 -> 1
    np.testing.assert_allclose(positions[0, :, 0], -3 + 1.2 * TINY.dt * np.arange(4), atol=1e-5)


def test_learned_is_a_builtin_predictor():
    assert "learned" in PREDICTORS and get_predictor("learned") is PREDICTORS["learned"]
    assert "learned_blend" in PREDICTORS


def test_blend_runs_from_constant_velocity_to_the_point_prediction():
    from mrrd_jax.world.predictors import predict_constant_velocity

    crowd = walkers()
    point, _ = make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, rule="point")(crowd, 22, 12)

    def blend(a):
        return make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, rule="blend", blend=a)(crowd, 22, 12)

    (none, present), (full, _), (half, _) = blend(0.0), blend(1.0), blend(0.5)
    cv, cv_present = predict_constant_velocity(crowd, 22, 12)
    np.testing.assert_array_equal(np.asarray(present), np.asarray(cv_present))
    here = np.asarray(present[:, 0])  # human 2 appeared at step 20 (3 steps seen), human 3 is absent
    np.testing.assert_allclose(np.asarray(none)[here], np.asarray(cv)[here], atol=1e-5)
    np.testing.assert_allclose(np.asarray(full), np.asarray(point), atol=1e-5)
    np.testing.assert_allclose(np.asarray(half), 0.5 * (np.asarray(cv) + np.asarray(point)), atol=1e-5)
    np.testing.assert_allclose(np.asarray(half[3]), np.asarray(crowd.positions[3, 22])[None].repeat(12, 0))
    just_seen = Crowd(positions=crowd.positions, present=crowd.present.at[2, :22].set(False))
    once, _ = make_learned_predictor(TINY_CFG, jax.tree.map(jnp.zeros_like, tiny_params()), key=KEY, rule="blend",
                                     blend=0.5)(just_seen, 22, 6)
    np.testing.assert_allclose(np.asarray(once[2]), np.asarray(crowd.positions[2, 22])[None].repeat(6, 0), atol=1e-5)
    # at a timeline's first step steps 0 and 1 stand in for the past, as for constant velocity
    first, _ = make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, rule="blend", blend=0.0)(crowd, 0, 12)
    cv0, cv0_present = predict_constant_velocity(crowd, 0, 12)
    start = np.asarray(cv0_present[:, 0])
    assert start.sum() >= 1
    np.testing.assert_allclose(np.asarray(first)[start], np.asarray(cv0)[start], atol=1e-5)
    for bad in (-0.1, 1.5, float("nan"), True, "half"):
        with pytest.raises(ValueError, match="blend must be a number in"):
            make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, rule="blend", blend=bad)
    make_learned_predictor(TINY_CFG, tiny_params(), key=KEY, rule="blend", blend=np.float32(0.5))  # a numpy scalar


# ---------------------------------------------------------------------------------------------- bundled weights


@pytest.mark.skipif(not BUNDLED_DIR.is_dir(), reason="no bundled predictor")
def test_bundled_predictor_predicts_a_straight_walker_near_straight():
    cfg, params = load_predictor(BUNDLED_DIR)
    steps = 40
    t = cfg.model.dt * np.arange(steps, dtype=np.float32)
    pos = np.stack([-4 + 1.3 * t, 0.5 * np.ones_like(t)], -1)[None]
    crowd = Crowd(positions=jnp.asarray(pos), present=jnp.ones((1, steps), bool))
    obs = observe(crowd.positions, crowd.present, 20, cfg.model)
    point, many = predict(predictor_graphdef(cfg.model), params, obs, key=KEY, samples=20)
    truth = pos[0, 20] + 1.3 * cfg.model.dt * np.arange(1, cfg.model.pred_steps + 1)[:, None] * [1.0, 0.0]
    err = np.linalg.norm(np.asarray(point[0]) - truth, axis=-1)
    assert err.max() < 0.5, err  # 3.2 s ahead, at walking speed
    assert abs(float(point[0, -1, 1]) - 0.5) < 0.3  # no sideways drift
    assert np.median(np.linalg.norm(np.asarray(many[:, 0, -1]) - truth[-1], axis=-1)) < 1.5


# ---------------------------------------------------------------------------------------------- checkpoints and training


def test_export_load_roundtrip_and_a_mismatched_checkpoint_is_a_clear_error(tmp_path):
    params = tiny_params()
    path = export_predictor(tmp_path / "p", params, TINY_CFG, {"note": "test"})
    cfg, loaded = load_predictor(path)
    assert cfg == TINY_CFG
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(loaded)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    wrong = tmp_path / "wrong"
    shutil.copytree(path, wrong)
    data = json.loads((wrong / "config.json").read_text())
    data["model"]["hidden"] = 32
    (wrong / "config.json").write_text(json.dumps(data))
    (wrong / "MANIFEST.sha256.json").unlink()  # an edited copy without its manifest
    with pytest.raises(CheckpointError, match="do not match config.json"):
        load_predictor(wrong)
    (path / "config.json").write_text(json.dumps(data))  # edited behind the manifest's back
    with pytest.raises(CheckpointError, match="config.json"):
        load_predictor(path)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_predictor(tmp_path / "nowhere")
    with pytest.raises(CheckpointError, match="not a predictor"):
        (tmp_path / "planner").mkdir()
        (tmp_path / "planner" / "config.json").write_text(json.dumps({"diffusion": {}}))
        load_predictor(tmp_path / "planner")


def _fake_data_root(root):
    """A folder laid out like shared/data/eth_ucy with the planner protocol's scenes: synthetic walkers."""
    rng = np.random.default_rng(0)

    def rows(frame_step, n=6, length=30):
        out = []
        for ped in range(n):
            start = rng.integers(0, 20)
            p0, v = rng.uniform(-5, 5, 2), rng.normal(0, 1.0, 2)
            for k in range(length):
                out.append((frame_step * (start + k), ped, *(p0 + 0.4 * k * v)))
        return out

    files = {"hotel/biwi_hotel.txt": 10, "extra/crowds_zara03.txt": 10, "extra/uni_examples.txt": 10}
    for rel, step in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text("".join(f"{f}\t{p}\t{x:.3f}\t{y:.3f}\n" for f, p, x, y in rows(step)))
    obsmat = root / "raw/eth/seq_eth/obsmat.txt"
    obsmat.parent.mkdir(parents=True)
    obsmat.write_text("".join(f"{f} {p} {x:.3f} 0 {y:.3f} 0 0 0\n" for f, p, x, y in rows(6)))
    return root


def test_train_predictor_command_trains_resumes_and_exports(tmp_path, monkeypatch, capsys):
    from mrrd_jax import predictor_train
    from mrrd_jax.cli import main

    data = _fake_data_root(tmp_path / "data")
    tiny_model = TINY
    monkeypatch.setattr("mrrd_jax.data.motion.protocol_model", lambda protocol: tiny_model)
    monkeypatch.setattr(predictor_train, "PredictorConfig",
                        lambda model=None, train=None: PredictorConfig(model=model or tiny_model,
                                                                       train=train or TINY_CFG.train))
    out = tmp_path / "run"
    assert main(["train-predictor", "--data", str(data), "--out", str(out), "--steps", "2", "--no-progress"]) == 0
    history = json.loads((out / "history.json").read_text())
    assert history[-1]["step"] == 2 and np.isfinite(history[-1]["val_best_ade"])
    capsys.readouterr()
    assert main(["train-predictor", "--data", str(data), "--out", str(out), "--steps", "4", "--no-progress",
                 "--export", str(tmp_path / "exported")]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["final_step"] == 4 and [h["step"] for h in json.loads((out / "history.json").read_text())] == [1, 2, 3, 4]
    cfg, params = load_predictor(tmp_path / "exported")
    assert cfg.model == tiny_model and (tmp_path / "exported" / "MODEL_CARD.md").is_file()
    _, from_run = load_predictor(out)  # a run directory loads too (its latest EMA weights)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(from_run)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert main(["train-predictor", "--data", str(data), "--protocol", "standard", "--out", str(tmp_path / "s")]) == 2


def test_training_reduces_the_error_on_straight_walkers():
    from mrrd_jax.predictor_train import DeviceExamples, init_predictor_state, make_predictor_eval, make_predictor_train_step

    crowd = walkers(steps=60)
    grid = SceneGrid("w", np.asarray(crowd.positions), np.asarray(crowd.present))
    ex = build_examples(grid, TINY)
    cfg = dataclasses.replace(TINY_CFG, train=dataclasses.replace(TINY_CFG.train, steps=60, batch_size=32, warmup_steps=5))
    step = make_predictor_train_step(cfg)
    evaluate = make_predictor_eval(cfg, chunk=64)
    data = DeviceExamples.of(ex)
    state = init_predictor_state(cfg)
    before = evaluate(state.params, data)
    for _ in range(60):
        state, _ = step(state, data)
    after = evaluate(state.params, data)
    assert after["point_ade"] < before["point_ade"] and after["best_ade"] < before["best_ade"]


def test_collision_share_counts_a_human_only_when_enough_hypotheses_are_hit():
    from mrrd_jax.config import SamplerConfig, WorldConfig
    from mrrd_jax.sampler import human_collisions, make_scene

    h = WorldConfig().horizon
    path = np.zeros((1, h, 2), np.float32)  # a robot standing at the origin
    near = np.zeros((h, 2), np.float32) + [0.2, 0.0]  # a hypothesis through the robot
    far = np.zeros((h, 2), np.float32) + [5.0, 0.0]
    # two humans x two hypotheses, sample-major: human 0 hit by one hypothesis of two, human 1 by none
    one_of_two = make_scene(np.stack([near, far, far, far]), np.ones((4, h), bool), "empty")
    both = make_scene(np.stack([near, far, near, far]), np.ones((4, h), bool), "empty")
    world = WorldConfig()
    union = SamplerConfig(human_hypotheses=2)
    majority = SamplerConfig(human_hypotheses=2, human_collision_share=0.5)
    assert bool(human_collisions(jnp.asarray(path), one_of_two, union, world)[0])
    assert not bool(human_collisions(jnp.asarray(path), one_of_two, majority, world)[0])
    assert bool(human_collisions(jnp.asarray(path), both, majority, world)[0])
    with pytest.raises(ValueError, match="does not divide"):
        human_collisions(jnp.asarray(path), make_scene(np.stack([near, far, far]), np.ones((3, h), bool), "empty"),
                         SamplerConfig(human_hypotheses=2, human_collision_share=0.5), world)
    with pytest.raises(ConfigError, match="human_collision_share"):
        SamplerConfig(human_collision_share=1.0)


def test_padding_keeps_each_hypothesis_block_together():
    from mrrd_jax.segment import SegmentState, pad_state
    from mrrd_jax.validation import InputError

    h = 32
    k, m = 3, 5  # 15 rows, sample-major
    humans = np.arange(k * m, dtype=np.float32)[:, None, None] * np.ones((1, h, 2), np.float32)
    state = SegmentState.create(positions=[[0.0, 0.0]], goals=[[5.0, 0.0]], humans=humans)
    padded = pad_state(state, hypotheses=k)
    per = padded.humans.shape[0] // k
    assert padded.humans.shape[0] == k * 16
    for s_ in range(k):  # block s holds hypothesis s of humans 0..m-1, then absent padding
        np.testing.assert_array_equal(np.asarray(padded.humans[s_ * per : s_ * per + m, 0, 0]), np.arange(m) + s_ * m)
        assert not np.asarray(padded.human_mask[s_ * per + m : (s_ + 1) * per]).any()
    with pytest.raises(InputError, match="not 2 hypotheses per human"):
        pad_state(state, hypotheses=2)


def test_the_evaluation_plans_each_learned_predictor_with_its_rule():
    from mrrd_jax.evaluation import EvalOptions, eval_plan_config

    off = eval_plan_config(EvalOptions(predictor="learned", safety="off"))
    assert off.sampler.prediction_margin_rate == 0.2 and off.sampler.human_hypotheses == 1
    on = eval_plan_config(EvalOptions(predictor="learned"))
    assert on.sampler.prediction_margin_rate == 0.0
    samples = eval_plan_config(EvalOptions(predictor="learned_samples", safety="off"))
    assert samples.sampler.human_hypotheses == 6 and samples.sampler.human_collision_share == 0.0
    blend_off = eval_plan_config(EvalOptions(predictor="learned_blend", safety="off"))
    assert blend_off.sampler.prediction_margin_rate == 0.2 and blend_off.sampler.human_hypotheses == 1
    assert eval_plan_config(EvalOptions(predictor="learned_blend")).sampler.prediction_margin_rate == 0.0
    assert eval_plan_config(EvalOptions(predictor="constant_velocity")).sampler.human_hypotheses == 1
    from mrrd_jax.config import BUILTIN_PREDICTORS
    from mrrd_jax.evaluation import PREDICTION_MARGIN_RATE, PREDICTION_MARGIN_RATE_WITH_SAFETY

    for table in (PREDICTION_MARGIN_RATE, PREDICTION_MARGIN_RATE_WITH_SAFETY):  # no built-in falls back to 0
        assert set(BUILTIN_PREDICTORS) <= set(table)


@pytest.mark.skipif(not BUNDLED_DIR.is_dir(), reason="no bundled predictor")
def test_the_bundled_blend_is_halfway_between_constant_velocity_and_the_learned_point():
    from mrrd_jax.world.learned import BLEND_WEIGHT, predict_learned, predict_learned_blend
    from mrrd_jax.world.predictors import predict_constant_velocity

    assert get_predictor("learned_blend") is PREDICTORS["learned_blend"]
    crowd = walkers(steps=64)
    blend, present = predict_learned_blend(crowd, 22, 16)
    point, _ = predict_learned(crowd, 22, 16)
    cv, _ = predict_constant_velocity(crowd, 22, 16)
    here = np.asarray(present[:, 0])
    expected = np.asarray(cv) + BLEND_WEIGHT * (np.asarray(point) - np.asarray(cv))
    np.testing.assert_allclose(np.asarray(blend)[here], expected[here], atol=1e-4)
    assert np.abs(np.asarray(point)[here] - np.asarray(cv)[here]).max() > 1e-3  # the two differ: the check can fail


@pytest.mark.skipif(not BUNDLED_DIR.is_dir(), reason="no bundled predictor")
def test_the_builtin_learned_predictors_drive_a_rollout():
    from mrrd_jax.config import WorldConfig
    from mrrd_jax.rolling import make_rollout, rollout_host
    from mrrd_jax.segment import STATUS_OK, SegmentPlan
    from mrrd_jax.world.maps import get_map
    from mrrd_jax.world.scenarios import Scenario

    world = WorldConfig(max_iterations=2)
    seen = []

    def stand_in(key, state):  # every robot copies human 0's predicted displacement
        seen.append(state.humans.shape)
        n = state.positions.shape[0]
        paths = state.positions[:, None] + (state.humans[0] - state.humans[0, :1])[None]
        zero = jnp.zeros((), jnp.int32)
        return SegmentPlan(paths=paths, urgency=jnp.zeros((n,), jnp.int32), status=jnp.full((n,), STATUS_OK, jnp.int32),
                           expansions=zero, solved=jnp.ones((), bool), remaining_conflicts=zero, search_conflicts=zero,
                           best_node=zero)

    crowd = walkers(steps=64)
    scenario = Scenario(starts=jnp.asarray([[-5.0, -4.0]]), goals=jnp.asarray([[9.0, -4.0]]), robot_mask=jnp.array([True]),
                        map=get_map("empty"), crowd=crowd)
    out = jax.jit(make_rollout(stand_in, world, "learned"))(KEY, scenario)
    assert seen[-1] == (4, world.horizon, 2)
    moved = float(out.positions[0, -1, 0] - out.positions[0, 0, 0])  # human 0 walks +x at 1.2 m/s
    assert 0.5 * 1.2 * 3.2 < moved < 1.5 * 1.2 * 3.2
    rollout_host(scenario, stand_in, KEY, world, "learned_samples", max_iterations=1)
    assert seen[-1] == (24, world.horizon, 2)  # 6 hypotheses x 4 human slots
    rollout_host(scenario, stand_in, KEY, world, "learned_blend", max_iterations=1)
    assert seen[-1] == (4, world.horizon, 2)
