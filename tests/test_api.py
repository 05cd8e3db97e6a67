"""The public surface: top-level names, the pluggable search, config-taking evaluation, recorded worlds."""

import dataclasses
import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

import mrrd_jax
from mrrd_jax.cbs import find_conflicts
from mrrd_jax.config import CBSConfig, DiffusionConfig, ModelConfig, PlanConfig, SamplerConfig, TrainedModelConfig, WorldConfig
from mrrd_jax.evaluation import EvalError, EvalOptions, eval_plan_config, recompute_summary, run_eval
from mrrd_jax.model import create_model
from mrrd_jax.planner import planner_from_params
from mrrd_jax.search import Search, SegmentPlan
from mrrd_jax.segment import SegmentState, make_compiled_planner, plan_segment
from mrrd_jax.status import STATUS_NO_FEASIBLE, STATUS_OK

TINY = TrainedModelConfig(model=ModelConfig(base_channels=8, channel_mults=(1, 2), context_dim=16, groups=4),
                          diffusion=DiffusionConfig(clip_denoised=1.0))
CONFIG = PlanConfig(sampler=SamplerConfig(samples=4, steps=3, guidance_inner_steps=1, final_guidance_steps=1,
                                          speed_limit=100.0),
                    cbs=CBSConfig(max_expansions=3, node_capacity=7))


@pytest.fixture(scope="module")
def tiny_planner():
    _, params = nnx.split(create_model(TINY.model, jax.random.PRNGKey(0)), nnx.Param)
    return planner_from_params(TINY, params)


def test_every_public_name_resolves_and_no_submodule_shadows_it():
    import importlib

    for name in mrrd_jax.__all__:
        assert getattr(mrrd_jax, name) is not None
    # importing every submodule sets package attributes: none may replace a public function
    for module in ("segment", "rolling", "evaluation", "train", "metrics", "viz", "planner", "search", "status",
                   "config", "checkpoint", "model", "training_data", "world.scenarios"):
        importlib.import_module(f"mrrd_jax.{module}")
    shadowed = [n for n in mrrd_jax.__all__ if isinstance(getattr(mrrd_jax, n), types.ModuleType)]
    assert shadowed == []
    assert mrrd_jax.rollout.__module__ == "mrrd_jax.rolling" and mrrd_jax.evaluate.__module__ == "mrrd_jax.evaluation"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        mrrd_jax.nope  # noqa: B018


def test_key_is_keyword_only():
    state = SegmentState.create(positions=[[0.0, 0.0]], goals=[[1.0, 0.0]])
    with pytest.raises(TypeError):
        plan_segment(state, None, jax.random.PRNGKey(0))  # noqa: the key must be named
    with pytest.raises(TypeError, match="key"):
        mrrd_jax.rollout(None)  # the rollouts require their key


def root_only_search(generate, config: PlanConfig) -> Search:
    """A different search plugged into the same drivers: the root sample of every robot, no search."""
    world = config.world

    def init(params, key, query, scene):
        return generate(params, jax.random.fold_in(key, 0), query, scene)

    def step(tree, params, key, query, scene):  # never called: done from the start
        return tree

    def finish(batch, query):
        conflicts = find_conflicts(batch.path, query, world).count
        return SegmentPlan(paths=batch.path, urgency=batch.chosen_urgency,
                           status=jnp.where(batch.any_feasible, STATUS_OK, STATUS_NO_FEASIBLE).astype(jnp.int32),
                           expansions=jnp.zeros((), jnp.int32), solved=conflicts == 0, remaining_conflicts=conflicts,
                           search_conflicts=conflicts, best_node=jnp.zeros((), jnp.int32))

    return Search(init=init, step=step, done=lambda batch: jnp.asarray(True), finish=finish)


def test_a_different_search_plugs_into_both_drivers(tiny_planner):
    from mrrd_jax.sampler import compiled_generate
    from mrrd_jax.segment import state_inputs

    state = SegmentState.create(positions=[[-3.0, 0.0], [3.0, 0.0], [0.0, 3.0]],
                                goals=[[3.0, 0.0], [-3.0, 0.0], [0.0, -3.0]])
    key = jax.random.PRNGKey(4)
    host = plan_segment(state, tiny_planner, key=key, config=CONFIG, search=root_only_search)
    compiled = jax.jit(make_compiled_planner(tiny_planner, CONFIG, search=root_only_search))(key, state)
    np.testing.assert_allclose(np.asarray(host.paths), np.asarray(compiled.paths), atol=1e-5)
    assert int(host.expansions) == 0
    # the plan is exactly the sampler's root draw
    query, scene = state_inputs(state, CONFIG.sampler.constraint_slots)
    gen = compiled_generate(tiny_planner.graphdef, tiny_planner.config, CONFIG.sampler, CONFIG.world)
    root = gen(tiny_planner.params, jax.random.fold_in(key, 0), query, scene)
    np.testing.assert_allclose(np.asarray(host.paths), np.asarray(root.path), atol=1e-5)
    with pytest.raises(mrrd_jax.config.ConfigError, match="sequential_root"):
        plan_segment(state, tiny_planner, key=key, config=CONFIG, search=root_only_search, sequential_root=True)


SMALL = EvalOptions(map="empty", robots=2, trials=1, crowd="social_force", seed=5)


def test_run_eval_takes_a_config_records_it_and_refuses_another_on_resume(tmp_path, tiny_planner):
    cfg = eval_plan_config(SMALL, base=CONFIG)
    assert cfg.sampler.prediction_margin_rate == 0.0 and cfg.cbs == CONFIG.cbs
    world = dataclasses.replace(cfg.world, max_iterations=2)
    cfg = dataclasses.replace(cfg, world=world)
    summary = run_eval(SMALL, tmp_path, config=cfg, planner=tiny_planner, progress=False)
    assert summary["config"]["world"]["max_iterations"] == 2
    recorded = PlanConfig.from_dict(json.loads((tmp_path / "plan_config.json").read_text()))
    assert recorded == cfg
    assert np.load(tmp_path / "trials.npz")["positions"].shape[2] == 2 * world.execute + 1  # the config's horizons ran
    run_eval(SMALL, tmp_path, config=cfg, planner=tiny_planner, progress=False)  # same config: resumes
    other = dataclasses.replace(cfg, cbs=CBSConfig(max_expansions=1))
    with pytest.raises(EvalError, match="another plan configuration"):
        run_eval(SMALL, tmp_path, config=other, planner=tiny_planner, progress=False)
    # the metrics are recomputed with the world the run recorded, not a fresh default
    again = recompute_summary(tmp_path / "trials.npz")
    for k in ("rr", "rh", "sr", "gr", "tt", "acc"):
        assert again[k] == pytest.approx(summary[k], nan_ok=True)


def test_recompute_summary_needs_a_recorded_world(tmp_path):
    np.savez(tmp_path / "trials.npz", positions=np.zeros((1, 1, 3, 2)))
    with pytest.raises(EvalError, match="no recorded world config"):
        recompute_summary(tmp_path / "trials.npz")


def test_baselines_refuse_a_plan_config():
    with pytest.raises(EvalError, match="does not use it"):
        run_eval(dataclasses.replace(SMALL, planner="cobl"), "/tmp/never_written", config=PlanConfig(), progress=False)


def test_world_constants_are_not_retyped():
    # the defaults of the lower layers read the WorldConfig, so changing a convention in one place holds
    import inspect

    from mrrd_jax import collisions
    from mrrd_jax.world.social_force import SocialForceParams

    w = WorldConfig()
    sig = inspect.signature(collisions.robot_human_collision).parameters
    assert sig["threshold"].default == w.robot_human_distance and sig["substeps"].default == w.substeps
    assert inspect.signature(collisions.robot_robot_conflicts).parameters["threshold"].default == w.robot_robot_distance
    assert inspect.signature(collisions.robot_obstacle_collision).parameters["robot_radius"].default == w.robot_radius
    p = SocialForceParams()
    assert (p.human_radius, p.robot_radius, p.dt) == (w.human_radius, w.robot_radius, w.dt)
