"""The trained model packaged for planning: :class:`Planner` and :func:`load_planner`."""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from mrrd_jax.checkpoint import CARD_FILE, CheckpointError, load_params
from mrrd_jax.config import TrainedModelConfig, WorldConfig
from mrrd_jax.diffusion import VELOCITY_IN_CONTEXT, Schedule, make_schedule
from mrrd_jax.denoiser import denoise
from mrrd_jax.model import model_graphdef

BUNDLED_MODEL = Path(__file__).resolve().parent / "assets" / "model"
# the same U-net trained with ModelConfig.velocity_context (issue 14's join; `--motion continuous`)
VELOCITY_MODEL = Path(__file__).resolve().parent / "assets" / "model_velocity"


@dataclasses.dataclass(frozen=True, eq=False)
class Planner:
    """A trained temporal U-net plus its configuration.

    ``params`` are the EMA weights; ``graphdef`` the static model structure (hashable, used
    as a static argument of the compiled samplers so each planner compiles once per shape).
    """

    config: TrainedModelConfig
    graphdef: Any
    params: Any
    card: dict | None = None
    path: str | None = None

    @property
    def horizon(self) -> int:
        return self.config.model.horizon

    def schedule(self, steps: int | None = None) -> Schedule:
        return make_schedule(self.config.diffusion, steps)

    def sample(
        self,
        key: jax.Array,
        start,
        goal,
        urgency: int,
        n: int,
        velocity=None,
        steps: int | None = None,
        velocity_in_context: bool | None = None,
    ) -> np.ndarray:
        """Unguided samples for inspection: (n, H, 2) paths in metres.

        start, goal: (2,) m; urgency: waypoints to the goal (clamped to the trained range);
        velocity: (2,) m/s or None (None pins only the start; a velocity also pins waypoint 1
        at start + velocity * dt, dt = WorldConfig.dt); steps: denoising steps (None = the
        training steps); velocity_in_context: with a velocity, whether a model with
        ``ModelConfig.velocity_context`` also reads it in its context (n_pins 3; None: yes for
        such a model; ValueError for a model without the option).
        """
        if velocity_in_context and not self.config.model.velocity_context:
            raise ValueError("velocity_in_context=True needs a model trained with model.velocity_context")
        if velocity_in_context is None:
            velocity_in_context = self.config.model.velocity_context
        start = _vec2("start", start)
        goal = _vec2("goal", goal)
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if not isinstance(urgency, (int, np.integer)):
            raise ValueError(f"urgency must be an integer number of waypoints, got {urgency!r}")
        vel = np.zeros(2, np.float32) if velocity is None else _vec2("velocity", velocity)
        mc = self.config.model
        dt = WorldConfig().dt
        pins = np.stack([np.zeros(2, np.float32), vel * dt / mc.position_scale])
        pins = jnp.broadcast_to(jnp.asarray(pins), (n, 2, 2))
        n_pins = jnp.full((n,), 1 if velocity is None else VELOCITY_IN_CONTEXT if velocity_in_context else 2, jnp.int32)
        goal_n = jnp.broadcast_to(jnp.asarray((goal - start) / mc.goal_scale), (n, 2))
        urg = jnp.full((n,), int(urgency), jnp.int32)
        keys = jax.random.split(key, n)
        x = _sample_unguided(self.graphdef, self.config, self.params, self.schedule(steps), keys, pins, n_pins, goal_n, urg)
        return np.asarray(x) * mc.position_scale + start[None, None, :]


@functools.partial(jax.jit, static_argnums=(0, 1))
def _sample_unguided(graphdef, cfg: TrainedModelConfig, params, sched, keys, pins, n_pins, goal_n, urgency):
    model = nnx.merge(graphdef, params)
    return denoise(model, sched, keys, pins, n_pins, goal_n, urgency, cfg.model.horizon, clip=cfg.diffusion.clip_denoised)


def _vec2(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float32)
    if arr.shape != (2,):
        raise ValueError(f"{name} must have shape (2,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values: {arr.tolist()}")
    return arr


def planner_from_params(cfg: TrainedModelConfig, params: Any, card: dict | None = None, path: str | None = None) -> Planner:
    params = jax.tree.map(jnp.asarray, params)
    return Planner(config=cfg, graphdef=model_graphdef(cfg), params=params, card=card, path=path)


def load_planner(path: str | Path | None = None) -> Planner:
    """Load the bundled planner (no argument) or any directory the trainer or export wrote.

    A directory with a ``MANIFEST.sha256.json`` (every export, the bundled models) is first
    checked against it: a damaged or edited file is a CheckpointError naming it. Directories
    without one (older exports, training directories) load without that check.
    """
    if path is None:
        path = BUNDLED_MODEL
        if not (path / "config.json").exists():
            raise CheckpointError(f"the bundled model is missing from {path}; reinstall mrrd-jax or pass a path")
    cfg, params = load_params(path)
    card_file = Path(path) / CARD_FILE
    card = json.loads(card_file.read_text()) if card_file.exists() else None
    return planner_from_params(cfg, params, card=card, path=str(path))
