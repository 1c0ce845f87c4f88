"""The sample memory shared by every learner: a FIFO of (c, theta, Sigma, R) tuples, and the
proposal means mu where they are known.

The paper's memory-based learner stores with every sample the covariance it was drawn with
("the dataset is updated with the new sample {c*, theta*, Sigma*, R*}", paper Sec. III-B); npss
stores it for every learner so that all of them share one sample type. npss also stores the mean
mu* of the Gaussian each theta was drawn from (``Samples.means``; optional, None for samples
whose proposal is not known): the exploration step theta - mu is what the local fit's
``covariance_source`` = "steps" reads (docs/algorithms.md#sec-6.3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Samples:
    """An immutable batch of episodes.

    contexts (n, d_c), thetas (n, D), covariances (n, D, D), returns (n,), all float64; means
    (n, D), the proposal means the thetas were drawn around, or None (not known).
    """

    contexts: Array
    thetas: Array
    covariances: Array
    returns: Array
    means: Array | None = None

    def __post_init__(self) -> None:
        self._validate(covariances=True)

    def _validate(self, covariances: bool) -> None:
        """Own read-only float64 copies of the fields, checked: shapes, finite values and, with
        ``covariances``, ``check_covariances``."""
        arrays = {}
        for name in self._fields():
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
        if self.means is not None and arrays["means"].shape != (n, d):
            raise ValueError(f"Samples.means must have the shape of thetas {t.shape}, got "
                             f"{arrays['means'].shape}")
        for name, value in arrays.items():
            if not np.all(np.isfinite(value)):
                raise ValueError(f"Samples.{name} contains NaN or infinite values")
        if covariances:
            check_covariances(s)

    @classmethod
    def of_proposals(
        cls, contexts: Array, thetas: Array, covariances: Array, returns: Array,
        means: Array | None = None,
    ) -> Samples:
        """Samples of episodes a learner drew: every check of the constructor except that of the
        covariances (``check_covariances``, ~10 ms per 600 samples of D = 30), which
        ``Learner.ask`` factorised to draw the thetas, so they are covariances by construction."""
        samples = object.__new__(cls)
        for name, value in zip(FIELDS, (contexts, thetas, covariances, returns, means),
                               strict=True):
            object.__setattr__(samples, name, value)
        samples._validate(covariances=False)
        return samples

    def __len__(self) -> int:
        return self.returns.shape[0]

    @property
    def context_dim(self) -> int:
        return self.contexts.shape[1]

    @property
    def param_dim(self) -> int:
        return self.thetas.shape[1]

    def _fields(self, other: Samples | None = None) -> tuple[str, ...]:
        """The fields that self (and other) hold: the means only where both know them."""
        known = self.means is not None and (other is None or other.means is not None)
        return FIELDS if known else FIELDS[:-1]

    def append(self, other: Samples) -> Samples:
        """The concatenation self ++ other (other is newer); the means only if both have them."""
        return Samples(*(_frozen(np.concatenate([getattr(self, k), getattr(other, k)]))
                         for k in self._fields(other)))

    def append_last(self, other: Samples, n: int) -> Samples:
        """``self.append(other).last(n)``, the FIFO update, copying only the n rows it keeps and
        without validating them again (both parts are Samples already): 16 ms -> ~7 ms per
        hole-task iteration (n = 3000, D = 30; measured)."""
        if n <= 0:
            raise ValueError(f"last(n) needs n > 0, got {n}")
        if other.param_dim != self.param_dim or other.context_dim != self.context_dim:
            return self.append(other).last(n)  # let the constructor name the mismatch
        old = max(n - len(other), 0)
        keys = self._fields(other)
        parts = []
        for key in keys:
            newer = getattr(other, key)[-n:]
            older = getattr(self, key)[len(self) - min(old, len(self)):]
            parts.append(_frozen(np.concatenate([older, newer])))
        trusted = object.__new__(Samples)
        object.__setattr__(trusted, "means", None)
        for key, value in zip(keys, parts, strict=True):
            object.__setattr__(trusted, key, value)
        return trusted

    def last(self, n: int) -> Samples:
        """The newest n samples (all of them if there are fewer): the FIFO memory."""
        if n <= 0:
            raise ValueError(f"last(n) needs n > 0, got {n}")
        if n >= len(self):
            return self
        return Samples(*(getattr(self, k)[-n:] for k in self._fields()))


#: The fields of Samples in order; the last, ``means``, is optional.
FIELDS = ("contexts", "thetas", "covariances", "returns", "means")


def check_covariances(covariances: Array, tolerance: float = 1e-8) -> None:
    """ValueError naming the first sample whose covariance (n, D, D) is not symmetric (to
    ``tolerance`` of its largest diagonal entry) or not positive semi-definite (its smallest
    eigenvalue below -``tolerance`` times its largest)."""
    if covariances.shape[0] == 0:
        return
    scale = np.abs(np.diagonal(covariances, axis1=1, axis2=2)).max(axis=1)
    asymmetry = np.abs(covariances - covariances.transpose(0, 2, 1)).max(axis=(1, 2))
    bad = np.flatnonzero(asymmetry > tolerance * scale)
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"Samples.covariances[{i}] is not symmetric (largest |S - S^T| "
                         f"{asymmetry[i]:.3g}, largest diagonal entry {scale[i]:.3g})")
    try:
        np.linalg.cholesky(covariances)  # the fast path: all positive definite
        return
    except np.linalg.LinAlgError:
        pass
    eigenvalues = np.linalg.eigvalsh(covariances)
    bad = np.flatnonzero(eigenvalues[:, 0] < -tolerance * np.abs(eigenvalues).max(axis=1))
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"Samples.covariances[{i}] is not positive semi-definite (smallest "
                         f"eigenvalue {eigenvalues[i, 0]:.3g})")


def _frozen(array: Array) -> Array:
    """A fresh array made read-only, so that Samples keeps it without another copy."""
    array.setflags(write=False)
    return array
