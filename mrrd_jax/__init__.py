"""mrrd_jax: JAX-native Multi-Robot Rolling Diffusion.

The public API, imported lazily so that ``import mrrd_jax`` stays light:

* planning one segment: :func:`plan_segment`, :class:`SegmentState`, :class:`SegmentPlan`,
  :func:`load_planner`, :class:`PlanConfig`, :func:`make_compiled_planner`, :func:`warm_up`
  (compile before timing);
* executing trials: :func:`rollout` (one trial), :func:`rollout_batch` (vmapped / sharded
  trials), :func:`make_scenarios`;
* evaluating: :func:`evaluate` (what ``mrrd-jax eval`` runs), :func:`rollout_metrics`,
  :func:`batch_rollout_metrics`, :func:`summarize`, :func:`markdown_table`;
* pictures: :func:`plot_segments`, :func:`plot_trial`, :func:`animate_trial`,
  :func:`planning_time_histogram`;
* training: :func:`training_banks`, :func:`train_model`, :func:`export_params`, :func:`count_params`
  and the config dataclasses.

Where to plug in a new model, search or predictor: ``docs/ARCHITECTURE.md``.

``mrrd_jax.plan_segment(state)`` uses the bundled model and ``key=jax.random.PRNGKey(0)``
when no key is given (keyword-only ``key=``); the rollouts take their keys explicitly.

Importing the package turns on JAX's persistent compilation cache (a restart does not
recompile): ``~/.cache/mrrd_jax/xla`` by default, ``MRRD_JAX_COMPILATION_CACHE=off`` to opt out,
details in :mod:`mrrd_jax.compile_cache`.
"""

from mrrd_jax.compile_cache import enable_compilation_cache as _enable_compilation_cache

__version__ = "0.1.0"

_enable_compilation_cache()

_LAZY = {
    # planning one segment
    "plan_segment": "mrrd_jax.segment",
    "make_compiled_planner": "mrrd_jax.segment",
    "warm_up": "mrrd_jax.segment",
    "SegmentState": "mrrd_jax.segment",
    "SegmentPlan": "mrrd_jax.search",
    "STATUS_NAMES": "mrrd_jax.status",
    "load_planner": "mrrd_jax.planner",
    # configuration
    "PlanConfig": "mrrd_jax.config",
    "CBSConfig": "mrrd_jax.config",
    "SamplerConfig": "mrrd_jax.config",
    "WorldConfig": "mrrd_jax.config",
    "SafetyConfig": "mrrd_jax.config",
    "safe_step": "mrrd_jax.safety",
    "ModelConfig": "mrrd_jax.config",
    "DiffusionConfig": "mrrd_jax.config",
    "TrainConfig": "mrrd_jax.config",
    "TrainedModelConfig": "mrrd_jax.config",
    # executing and scoring trials
    "make_scenarios": "mrrd_jax.world.scenarios",
    "rollout": "mrrd_jax.rolling",
    "rollout_batch": "mrrd_jax.rolling",
    "pad_trials": "mrrd_jax.rolling",
    "rollout_metrics": "mrrd_jax.metrics",
    "batch_rollout_metrics": "mrrd_jax.metrics",
    "summarize": "mrrd_jax.metrics",
    "markdown_table": "mrrd_jax.metrics",
    "evaluate": "mrrd_jax.evaluation",
    # pictures
    "plot_segments": "mrrd_jax.viz",
    "plot_trial": "mrrd_jax.viz",
    "animate_trial": "mrrd_jax.viz",
    "planning_time_histogram": "mrrd_jax.viz",
    # training your own model
    "training_banks": "mrrd_jax.training_data",
    "train_model": "mrrd_jax.train:train",  # (not `train`: that is the mrrd_jax.train module)
    "export_params": "mrrd_jax.checkpoint",
    "CheckpointError": "mrrd_jax.checkpoint",
    "count_params": "mrrd_jax.model",
}

__all__ = sorted(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        module, _, attr = _LAZY[name].partition(":")
        return getattr(importlib.import_module(module), attr or name)
    raise AttributeError(f"module 'mrrd_jax' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
