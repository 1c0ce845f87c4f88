"""The sample memory shared by every learner: a FIFO of (c, theta, Sigma, R) tuples.

The paper's memory-based learner stores with every sample the covariance it was drawn with
("the dataset is updated with the new sample {c*, theta*, Sigma*, R*}", paper Sec. III-B); npss
stores it for every learner so that all of them share one sample type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Samples:
    """An immutable batch of episodes.

    contexts (n, d_c), thetas (n, D), covariances (n, D, D), returns (n,), all float64.
    """

    contexts: Array
    thetas: Array
    covariances: Array
    returns: Array

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("contexts", "thetas", "covariances", "returns"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.flags.writeable:  # a private, read-only copy (read-only views are shared)
                value = value.copy()
                value.setflags(write=False)
            arrays[name] = value
            object.__setattr__(self, name, value)
        c, t, s, r = (arrays[k] for k in ("contexts", "thetas", "covariances", "returns"))
        if c.ndim != 2 or t.ndim != 2 or r.ndim != 1 or s.ndim != 3:
            raise ValueError(
                "Samples needs contexts (n, d_c), thetas (n, D), covariances (n, D, D) and "
                f"returns (n,); got shapes {c.shape}, {t.shape}, {s.shape}, {r.shape}"
            )
        n, d = t.shape
        if c.shape[0] != n or r.shape[0] != n or s.shape != (n, d, d):
            raise ValueError(
                f"Samples arrays disagree: contexts {c.shape}, thetas {t.shape}, "
                f"covariances {s.shape}, returns {r.shape}"
            )
        for name, value in arrays.items():
            if not np.all(np.isfinite(value)):
                raise ValueError(f"Samples.{name} contains NaN or infinite values")

    def __len__(self) -> int:
        return self.returns.shape[0]

    @property
    def context_dim(self) -> int:
        return self.contexts.shape[1]

    @property
    def param_dim(self) -> int:
        return self.thetas.shape[1]

    def append(self, other: Samples) -> Samples:
        """The concatenation self ++ other (other is newer)."""
        return Samples(*(_frozen(np.concatenate([getattr(self, k), getattr(other, k)]))
                         for k in ("contexts", "thetas", "covariances", "returns")))

    def append_last(self, other: Samples, n: int) -> Samples:
        """``self.append(other).last(n)``, the FIFO update, copying only the n rows it keeps and
        without validating them again (both parts are Samples already): 16 ms -> ~7 ms per
        hole-task iteration (n = 3000, D = 30; measured)."""
        if n <= 0:
            raise ValueError(f"last(n) needs n > 0, got {n}")
        if other.param_dim != self.param_dim or other.context_dim != self.context_dim:
            return self.append(other).last(n)  # let the constructor name the mismatch
        old = max(n - len(other), 0)
        parts = []
        for key in ("contexts", "thetas", "covariances", "returns"):
            newer = getattr(other, key)[-n:]
            older = getattr(self, key)[len(self) - min(old, len(self)):]
            parts.append(_frozen(np.concatenate([older, newer])))
        trusted = object.__new__(Samples)
        for key, value in zip(("contexts", "thetas", "covariances", "returns"), parts,
                              strict=True):
            object.__setattr__(trusted, key, value)
        return trusted

    def last(self, n: int) -> Samples:
        """The newest n samples (all of them if there are fewer): the FIFO memory."""
        if n <= 0:
            raise ValueError(f"last(n) needs n > 0, got {n}")
        if n >= len(self):
            return self
        return Samples(
            self.contexts[-n:], self.thetas[-n:], self.covariances[-n:], self.returns[-n:]
        )


def _frozen(array: Array) -> Array:
    """A fresh array made read-only, so that Samples keeps it without another copy."""
    array.setflags(write=False)
    return array
