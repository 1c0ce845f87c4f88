"""Shared fixtures: a seeded rng, the learner names, tiny run configs."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from npss.experiment.config import RunConfig, Schedule
from npss.learners import LEARNERS

def golden_path(name: str) -> Path:
    """A reference file of shared/golden/: $NPSS_GOLDEN, else shared/ beside the repository
    (where CI puts it), else /work/shared. A missing file fails the test: never skipped."""
    candidates = [Path(os.environ["NPSS_GOLDEN"])] if "NPSS_GOLDEN" in os.environ else []
    candidates += [Path(__file__).resolve().parents[2] / "shared" / "golden",
                   Path("/work/shared/golden")]
    for folder in candidates:
        if (folder / name).exists():
            return folder / name
    raise FileNotFoundError(f"golden file {name} not found in {[str(c) for c in candidates]}")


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
