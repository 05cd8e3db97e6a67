"""Frozen configuration dataclasses, serialisable to and from JSON.

Every value has a unit in its comment. Defaults follow ``../shared/DESIGN.md`` section 2;
where the paper is silent the default was chosen by measurement (see the docs of each
field and the benchmark files under ``eval/results``).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Type, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or file is invalid."""


def _check_fields(cls: Type[Any], data: dict, where: str) -> None:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown} for {cls.__name__}")


def _from_dict(cls: Type[T], data: dict, where: str) -> T:
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected an object for {cls.__name__}, got {type(data).__name__}")
    _check_fields(cls, data, where)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        if isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Physical conventions shared by every module (DESIGN section 2)."""

    dt: float = 0.1  # s, time between waypoints
    horizon: int = 32  # H, waypoints per planned segment (includes the start)
    execute: int = 16  # K, steps executed per segment
    max_iterations: int = 11  # rolling-horizon iterations per trial
    goal_tolerance: float = 0.2  # m, delta: a robot this close to its goal has arrived
    robot_radius: float = 0.15  # m
    human_radius: float = 0.30  # m
    substeps: int = 5  # linear sub-steps between waypoints in every collision check
    workspace: tuple = (-10.0, -10.0, 10.0, 10.0)  # m, (xmin, ymin, xmax, ymax)

    @property
    def robot_robot_distance(self) -> float:
        """m, centre distance below which two robots collide."""
        return 2.0 * self.robot_radius

    @property
    def robot_human_distance(self) -> float:
        """m, centre distance below which a robot and a human collide."""
        return self.robot_radius + self.human_radius


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Temporal U-net over (H, 2) paths, conditioned on step, goal and urgency."""

    horizon: int = 32  # H, path length in waypoints
    base_channels: int = 16  # channels at the finest resolution (measured: ~0.46M params)
    channel_mults: tuple = (1, 2, 4)  # one resolution level per entry; H halves per level
    kernel_size: int = 5  # 1-D convolution width (waypoints)
    groups: int = 8  # GroupNorm groups
    context_dim: int = 64  # width of the context vector injected into every block
    u_min: int = 32  # smallest urgency in the embedding table (waypoints); = H
    u_max: int = 200  # one past the largest urgency (waypoints); = T
    position_scale: float = 4.0  # m; path offsets from the start are divided by this
    goal_scale: float = 10.0  # m; goal offsets from the start are divided by this

    @property
    def num_urgencies(self) -> int:
        return self.u_max - self.u_min


@dataclasses.dataclass(frozen=True)
class DiffusionConfig:
    """DDPM noise schedule and conditioning by inpainting."""

    steps: int = 25  # S, training diffusion steps
    schedule: str = "cosine"  # "cosine" (Nichol & Dhariwal) or "linear"
    beta_start: float = 1e-4  # linear schedule only
    beta_end: float = 0.02  # linear schedule only
    pinned: int = 2  # most leading waypoints fixed to known values (1: start; 2: start + velocity)
    p_velocity: float = 0.5  # training: probability that a window pins 2 waypoints (velocity known)
    clip_denoised: float = 0.0  # clip predicted x0 to +-this (normalised units); 0 disables


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings for `mrrd_jax.train`."""

    steps: int = 16000
    batch_size: int = 128  # measured: more windows/s on 2 CPU cores than 256
    learning_rate: float = 2e-4
    warmup_steps: int = 500
    weight_decay: float = 1e-4
    grad_clip: float = 1.0  # global gradient-norm clip
    ema_decay: float = 0.999
    seed: int = 0
    log_every: int = 100  # steps between progress-bar / history updates
    val_every: int = 1000  # steps between validation-loss evaluations
    val_batches: int = 8  # batches of held-out windows per validation
    checkpoint_every: int = 1000  # steps between orbax checkpoints
    max_to_keep: int = 2  # checkpoints kept on disk
    max_turn_deg: float = 180.0  # deg, random rotation range for augmentation (+-)
    balance_urgency: bool = True  # draw u uniformly first, then a window that reaches it


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Everything needed to rebuild a trained model: stored as JSON next to every checkpoint."""

    model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = dataclasses.field(default_factory=DiffusionConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict, where: str = "config") -> "PlannerConfig":
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a JSON object")
        _check_fields(cls, data, where)
        return cls(
            model=_from_dict(ModelConfig, data.get("model", {}), f"{where}.model"),
            diffusion=_from_dict(DiffusionConfig, data.get("diffusion", {}), f"{where}.diffusion"),
            train=_from_dict(TrainConfig, data.get("train", {}), f"{where}.train"),
        )

    @classmethod
    def from_json(cls, text: str, where: str = "config") -> "PlannerConfig":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{where}: not valid JSON ({exc})") from exc
        return cls.from_dict(data, where)


def replace(cfg: T, **changes: Any) -> T:
    """`dataclasses.replace` re-exported for convenience."""
    return dataclasses.replace(cfg, **changes)
