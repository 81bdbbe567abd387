"""Shared fixtures and helpers."""

from __future__ import annotations

import numpy as np

from brnes.config import AttackConfig, RunConfig, SharingConfig, scale_grid


def run_config(scale: str = "small", framework: str = "brnes", attackers: float = 0.0, strategy: str = "paper", **kw: object) -> RunConfig:
    episodes = int(kw.pop("episodes", 50))  # type: ignore[call-overload]
    seed = int(kw.pop("seed", 1))  # type: ignore[call-overload]
    return RunConfig(
        grid=scale_grid(scale, **kw),
        sharing=SharingConfig(framework=framework),  # type: ignore[arg-type]
        attack=AttackConfig(fraction=attackers, strategy=strategy),  # type: ignore[arg-type]
        episodes=episodes,
        seed=seed,
    )


def honest_sg(history: list) -> np.ndarray:  # type: ignore[type-arg]
    return np.array([m.honest_mean(m.steps.astype(float)) for m in history])
