"""A fast synthetic contextual task whose optimum depends non-linearly on the context.

    R(theta, c) = -||theta - f(c)||^2 (+ optional Gaussian return noise),
    f_j(c) = amplitude * sin(omega_j . c + phase_j),   j = 1..D

with c uniform in [-1, 1]^d_c. The frequencies omega_j (d_c,) and phases phase_j are fixed by
``f_seed``, so the task is deterministic given its config. A linear-in-context policy cannot
represent f exactly, a non-parametric one can. Used for tests and quick demos.

| config key    | default | meaning                                                   |
|---------------|---------|-----------------------------------------------------------|
| param_dim     | 10      | D, dimension of theta                                     |
| context_dim   | 2       | d_c, dimension of the context                             |
| amplitude     | 1.0     | amplitude of the optimum f(c)                             |
| frequency     | 1.5     | scale of the random frequencies omega (non-linearity)     |
| f_seed        | 0       | seed of omega and phase                                   |
| noise_std     | 0.0     | std of additive return noise (drawn from the passed rng)  |
| init_mean     | 0.0     | initial search mean (every parameter)                     |
| init_std      | 1.0     | initial search std (every parameter); covers f's range    |
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from npss.tasks.base import Array, Episodes, Task


@dataclass(frozen=True)
class QuadraticConfig:
    param_dim: int = 10
    """D, the dimension of theta."""
    context_dim: int = 2
    """d_c, the dimension of the context (box [-1, 1]^d_c)."""
    amplitude: float = 1.0
    """Amplitude of the optimum f(c)."""
    frequency: float = 1.5
    """Scale of the random frequencies of f; larger is more non-linear."""
    f_seed: int = 0
    """Seed of the frequencies and phases of f (the task itself, not the experiment)."""
    noise_std: float = 0.0
    """Std of additive Gaussian noise on the returns, drawn from the rng passed to evaluate."""
    init_mean: float = 0.0
    """Mean of the initial search distribution, every parameter."""
    init_std: float = 1.0
    """Std of the initial search distribution, every parameter."""

    def __post_init__(self) -> None:
        for key in ("param_dim", "context_dim"):
            if int(getattr(self, key)) < 1:
                raise ValueError(f"task.{key} must be >= 1, got {getattr(self, key)}")
        for key in ("noise_std",):
            if not getattr(self, key) >= 0:
                raise ValueError(f"task.{key} must be >= 0, got {getattr(self, key)}")
        if not self.init_std > 0:
            raise ValueError(f"task.init_std must be > 0, got {self.init_std}")


class Quadratic(Task):
    """R = -||theta - f(c)||^2 with a smooth non-linear optimum f (see the module docstring)."""

    name: ClassVar[str] = "quadratic"
    Config: ClassVar[type] = QuadraticConfig
    detail_names: ClassVar[tuple[str, ...]] = ("steps", "distance")
    thread_safe_rollouts: ClassVar[bool] = True

    def __init__(self, config: QuadraticConfig | None = None) -> None:
        super().__init__(config)
        cfg = self.config
        gen = np.random.default_rng(cfg.f_seed)
        self.omega = cfg.frequency * gen.normal(size=(cfg.param_dim, cfg.context_dim))
        self.phase = gen.uniform(0.0, 2.0 * np.pi, size=cfg.param_dim)

    @property
    def context_low(self) -> Array:
        return -np.ones(self.config.context_dim)

    @property
    def context_high(self) -> Array:
        return np.ones(self.config.context_dim)

    @property
    def init_mean(self) -> Array:
        return np.full(self.config.param_dim, float(self.config.init_mean))

    @property
    def init_std(self) -> Array:
        return np.full(self.config.param_dim, float(self.config.init_std))

    def optimum(self, contexts: Array) -> Array:
        """f(c) for contexts (n, d_c): the best theta per context, (n, D)."""
        return self.config.amplitude * np.sin(contexts @ self.omega.T + self.phase)

    def _rollout(
        self, thetas: Array, contexts: Array, rng: np.random.Generator | None, **kwargs: Any
    ) -> Episodes:
        if kwargs:
            raise ValueError(f"quadratic: unexpected arguments {sorted(kwargs)}")
        sq = np.sum((thetas - self.optimum(contexts)) ** 2, axis=1)
        returns = -sq
        if self.config.noise_std > 0:
            if rng is None:
                raise ValueError("quadratic: noise_std > 0 needs an rng")
            returns = returns + self.config.noise_std * rng.normal(size=returns.shape)
        n = thetas.shape[0]
        return Episodes(returns, {"steps": np.ones(n, dtype=np.int64), "distance": np.sqrt(sq)})
