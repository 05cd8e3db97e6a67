"""mrrd_jax: JAX-native Multi-Robot Rolling Diffusion.

The entry point is :func:`plan_segment` (``mrrd_jax.segment``), imported lazily so that
``import mrrd_jax`` stays light.
"""

__version__ = "0.1.0"

_LAZY = {
    "plan_segment": "mrrd_jax.segment",
    "plan_segment_compiled": "mrrd_jax.segment",
    "make_compiled_planner": "mrrd_jax.segment",
    "PlanConfig": "mrrd_jax.segment",
    "SegmentState": "mrrd_jax.segment",
    "SegmentPlan": "mrrd_jax.segment",
    "CBSConfig": "mrrd_jax.config",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'mrrd_jax' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
