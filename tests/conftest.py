"""Shared fixtures: the default model, the paper's targets, a controller per law."""

from __future__ import annotations

import numpy as np
import pytest

from controller.dynamics import PlatformDynamics
from description.params import SystemParams

PAPER_QR_DES = np.array([np.pi / 4, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="session")
def params() -> SystemParams:
    return SystemParams()


@pytest.fixture(scope="session")
def dynamics(params: SystemParams) -> PlatformDynamics:
    return PlatformDynamics(params)


def random_states(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """n random (q, qdot) pairs within the model's usual range."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = np.concatenate(
            [
                rng.uniform(-0.3, 0.3, 2),
                rng.uniform(-np.pi, np.pi, 1),
                rng.uniform(-0.7, 0.7, 2),
                rng.uniform(-1.5, 1.5, 7),
            ]
        )
        qdot = rng.normal(scale=0.5, size=12)
        out.append((q, qdot))
    return out
