"""Test-only tasks for fault injection, and a driver to run them in a subprocess.

The tasks wrap the quadratic task: ``SlowQuadratic`` sleeps in every rollout (so that a run can be
killed mid-way), ``FaultyQuadratic`` returns NaN or raises at a chosen iteration-sized call.

    python tests/plugins.py run|resume OUT_DIR JSON_CONFIG
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from npss.tasks import TASKS
from npss.tasks.quadratic import Quadratic, QuadraticConfig

TASKS.setdefault("slow_quadratic", "plugins:SlowQuadratic")
TASKS.setdefault("faulty_quadratic", "plugins:FaultyQuadratic")


@dataclass(frozen=True)
class SlowConfig(QuadraticConfig):
    delay: float = 0.01
    """Seconds of sleep per rollout call."""


class SlowQuadratic(Quadratic):
    name: ClassVar[str] = "slow_quadratic"
    Config: ClassVar[type] = SlowConfig

    def _rollout(self, thetas: Any, contexts: Any, rng: Any, **kwargs: Any) -> Any:
        time.sleep(self.config.delay)
        return super()._rollout(thetas, contexts, rng, **kwargs)


@dataclass(frozen=True)
class FaultyConfig(QuadraticConfig):
    fault: str = "nan"
    """"nan", "inf" or "raise"."""
    fault_episode: int = 3
    """Episode index (within the batch) that fails."""
    fault_after: float = 0.5
    """Only episodes whose first context coordinate exceeds this fail."""


class FaultyQuadratic(Quadratic):
    name: ClassVar[str] = "faulty_quadratic"
    Config: ClassVar[type] = FaultyConfig

    def _rollout(self, thetas: Any, contexts: Any, rng: Any, **kwargs: Any) -> Any:
        episodes = super()._rollout(thetas, contexts, rng, **kwargs)
        bad = contexts[:, 0] > self.config.fault_after
        if not bad.any():
            return episodes
        if self.config.fault == "raise":
            raise RuntimeError("simulated simulator crash")
        value = np.nan if self.config.fault == "nan" else np.inf
        returns = np.where(bad, value, episodes.returns)
        return type(episodes)(returns, episodes.details)


def slow_down_writing(delay: float) -> None:
    """Sleep inside every log write and checkpoint (between the CSV row, the MCAP message and the
    checkpoint's temporary file), so that a kill at a random moment often lands mid-write."""
    import npss.experiment.checkpoint
    import npss.experiment.runlog
    import npss.experiment.runner

    write, save = npss.experiment.runlog.RunLog.write, npss.experiment.checkpoint.save_checkpoint

    def slow_write(self: Any, topic: str, record: dict) -> None:
        time.sleep(delay)
        write(self, topic, record)
        time.sleep(delay)

    def slow_save(*args: Any) -> None:
        time.sleep(delay)
        save(*args)

    npss.experiment.runlog.RunLog.write = slow_write
    npss.experiment.runner.save_checkpoint = slow_save


def main() -> None:
    import os

    from npss.experiment.config import RunConfig
    from npss.experiment.runner import RunError, resume, run

    if os.environ.get("NPSS_TEST_WRITE_DELAY"):
        slow_down_writing(float(os.environ["NPSS_TEST_WRITE_DELAY"]))
    mode, out_dir, config = sys.argv[1], Path(sys.argv[2]), json.loads(sys.argv[3])
    cfg = RunConfig.from_dict(config)
    try:
        if mode == "run":
            run(cfg, out_dir)
        else:
            resume(out_dir, cfg)
    except RunError as error:  # one line, as npss-run prints it
        print(f"error: {error}", file=sys.stderr)
        sys.exit(getattr(error, "exit_code", 1))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    main()
