"""Shared fixtures: a seeded rng, the learner names, tiny run configs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from npss.experiment.config import RunConfig, Schedule
from npss.learners import LEARNERS

#: Reference data of independent implementations, with provenance: tests/data/README.md.
DATA = Path(__file__).resolve().parent / "data"


def golden_path(name: str) -> Path:
    """A reference file of tests/data/; a missing file fails the test, it is never skipped."""
    path = DATA / name
    if not path.is_file():
        raise FileNotFoundError(f"reference file {path} is missing from the repository")
    return path


TINY = Schedule(initial=30, per_iteration=10, keep=30, iterations=3, eval_contexts=5)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture(params=sorted(LEARNERS))
def learner_name(request: pytest.FixtureRequest) -> str:
    return request.param


def tiny_config(**changes: object) -> RunConfig:
    """A run of seconds: the quadratic task, 2 trials, 3 iterations."""
    base = dict(task="quadratic", learner="memory", schedule=TINY, trials=2, seed=0,
                progress=False)
    base.update(changes)
    return RunConfig(**base)  # type: ignore[arg-type]
