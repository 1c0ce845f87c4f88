"""Standardisation of returns and contexts, and the context features of the duals.

docs/algorithms.md#sec-1 ("Standardisation"): returns are standardised over the
memory, eager kernels use standardised contexts c~, the locality kernel and the local regression use
box-normalised contexts c^ = (c - low) / (high - low) built from the task's known ranges.
"""

from __future__ import annotations

import numpy as np

from npss.samples import Array

RETURN_TRANSFORMS = ("none", "rank", "clip")
#: "clip" winsorises returns below median - CLIP_MADS * 1.4826 MAD (the MAD's normal-consistent
#: scale): a robust lower fence that ignores up to half of the memory on a cliff.
CLIP_MADS = 3.0


def transform_returns(returns: Array, transform: str = "none") -> Array:
    """The returns the duals see: unchanged ("none"), their ranks (ties averaged, "rank"), or
    winsorised at the robust lower fence median - CLIP_MADS * 1.4826 MAD ("clip"). Both
    transforms are monotone, so they change only how strongly a cliff (the hole task's -100
    collision penalty) dominates the standardised scale."""
    returns = np.asarray(returns, dtype=np.float64)
    if transform == "none":
        return returns
    if transform == "rank":
        from scipy.stats import rankdata

        return rankdata(returns).astype(np.float64)
    if transform == "clip":
        median = float(np.median(returns))
        mad = 1.4826 * float(np.median(np.abs(returns - median)))
        return np.maximum(returns, median - CLIP_MADS * mad)
    raise ValueError(f"return transform must be one of {RETURN_TRANSFORMS}, got {transform!r}")


#: Returns above this in magnitude are divided by the largest one before they are standardised
#: (the same standardised values up to rounding; below it nothing changes, bit for bit).
HUGE_RETURN = 1e150


def standardise_returns(returns: Array, transform: str = "none") -> tuple[Array, bool]:
    """(T(R) - mean T(R)) / std T(R) over the memory for the return transform T
    (``transform_returns``), and whether the returns were degenerate.

    All-equal returns carry no information (docs/algorithms.md#sec-9, item 13): they map to zeros
    and the flag is True, so that callers skip the dual and use the reference weights.
    """
    returns = transform_returns(returns, transform)
    peak = float(np.max(np.abs(returns), initial=0.0))
    if peak > HUGE_RETURN:  # their squares (and sums) would overflow: standardise R / peak
        returns = returns / peak
    centred = returns - returns.mean()
    scale = np.sqrt(np.mean(centred**2))
    if not scale > 1e-12 * max(1.0, float(np.max(np.abs(returns)))):
        return np.zeros_like(returns), True
    return centred / scale, False


def box_normalise(contexts: Array, low: Array, high: Array) -> Array:
    """c^ = (c - low) / (high - low) per dimension: (n, d_c) -> (n, d_c), [0, 1] on the box."""
    low = np.asarray(low, dtype=np.float64)
    return (np.asarray(contexts, dtype=np.float64) - low) / (np.asarray(high) - low)


def standardise_contexts(contexts: Array) -> tuple[Array, Array, Array]:
    """c~ = (c - mean) / std per dimension over the memory; returns (c~, mean, std).

    A dimension with zero spread (all contexts equal in it) keeps std 1.
    """
    contexts = np.asarray(contexts, dtype=np.float64)
    mean = contexts.mean(axis=0)
    std = contexts.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    return (contexts - mean) / std, mean, std


def linear_features(normalised: Array) -> Array:
    """phi(c) = c^ - mean(c^): linear, centred once over the memory, no constant (n, d_c).

    The constant is redundant with sum(p) = 1, and one global centring serves every local query
    (docs/algorithms.md#sec-3.3 and 6.3 step 2).
    """
    return normalised - normalised.mean(axis=0)


def quadratic_features(normalised: Array) -> Array:
    """Linear terms, squares and cross terms of the centred c^, without the constant:
    (n, d_c) -> (n, d_c + d_c (d_c + 1) / 2). With the constant dropped as in linear_features,
    this is the C-REPS quadratic feature set (10 features for d_c = 3 including the constant)."""
    centred = linear_features(normalised)
    rows, cols = np.triu_indices(centred.shape[1])
    second = centred[:, rows] * centred[:, cols]
    return np.concatenate([centred, second - second.mean(axis=0)], axis=1)
