"""Locality weights of the memory-based and hybrid learners (Alg. 2 "Compute locality
weightings w_j^k"; docs/algorithms.md#sec-6.3 step 1, docs/algorithms.md#sec-8.1 step 1,
docs/algorithms.md#sec-9 item 5).

The paper does not give the kernel. The default is a Gaussian on box-normalised contexts c^, the
usual choice in locally weighted regression (Atkeson, paper ref. 9)::

    log w_ji = -1/2 ||c^_i - c^*_j||^2 / h_j^2,   log q_ji = log w_ji - logsumexp_i(log w_ji)
    ESS_q,j  = 1 / sum_i q_ji^2

for all Q queries at once: log w is one GEMM expansion (Q, n) of row coefficients (the bandwidth
folded in) with a per-sample basis; rows are normalised without a shift where their sum allows
it, and far queries, whose raw w all underflow, go through the log domain (logsumexp with the row
maximum), so they still get a normalised q. The
bandwidth h_j adapts per query (docs/algorithms.md#sec-6.3): start at h0, widen by a factor while
ESS_q,j is below its target (at most a few times, h <= h_max); only the rows that widen are
renormalised.

Here and in the local fits, "box-normalised" c^ means the locality's coordinates
(``locality_coordinates``): (c - low) / (high - low), divided per dimension by
``LocalityConfig.bandwidth_scales`` when it is set, so that one h is a per-dimension width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from npss.numerics import blas_threads, flush_tiny
from npss.preprocessing import box_normalise
from npss.samples import Array

#: Smallest locality bandwidth (box units): below it every neighbourhood is one sample, and
#: the kernel's 1 / h^2 heads for overflow (1e-300 gave NaN weights).
MIN_BANDWIDTH = 1e-6


@dataclass(frozen=True)
class LocalityConfig:
    """Locality kernel and adaptive bandwidth (docs/algorithms.md#sec-6.3 step 1 and
    docs/algorithms.md#sec-10)."""

    bandwidth: float = 0.15
    """h0, the Gaussian locality bandwidth per context dimension in box units. Default (not from
    the paper): an interior query then has ESS_q ~ 450 at n = 3000, d_c = 3
    (docs/algorithms.md#sec-6.3)."""
    adapt_bandwidth: bool = True
    """Widen h per query until ESS_q reaches its target. Default (not from the paper): corner
    queries have ~1/8 of the interior ESS_q and would otherwise collapse
    (docs/algorithms.md#sec-6.3)."""
    bandwidth_growth: float = 1.2
    """Factor by which h widens per step. Default (not from the paper),
    docs/algorithms.md#sec-6.3."""
    bandwidth_max_widenings: int = 5
    """At most this many widening steps per query. Default (not from the paper),
    docs/algorithms.md#sec-6.3."""
    bandwidth_max: float = 0.5
    """Upper limit of h in box units. Default (not from the paper): keeps the fit local."""
    min_ess_q_per_dim: float = 4.0
    """Target ESS_q >= min_ess_q_per_dim * D (120 for D = 30). Default (not from the paper):
    enough neighbours for a D-dimensional covariance (docs/algorithms.md#sec-6.3)."""
    bandwidth_scales: tuple[float, ...] | None = None
    """Per-context-dimension factors of the kernel's width: along dimension k it is h *
    bandwidth_scales[k] box units (``bandwidth``, its widening and ``bandwidth_max`` act on the
    common factor h). None: 1 for every dimension, an isotropic kernel. Default (not from the
    paper): None; the hole-reaching tasks set their own (the learners' ``task_defaults``,
    docs/algorithms.md#sec-6.3)."""

    def __post_init__(self) -> None:
        for key in ("bandwidth", "bandwidth_max"):
            if not float(getattr(self, key)) >= MIN_BANDWIDTH:
                raise ValueError(f"learner.{key} must be >= {MIN_BANDWIDTH:g} (box units), got "
                                 f"{getattr(self, key)}")
        if not float(self.min_ess_q_per_dim) > 0:
            raise ValueError(f"learner.min_ess_q_per_dim must be > 0, got {self.min_ess_q_per_dim}")
        if not self.bandwidth_growth > 1:
            raise ValueError(f"learner.bandwidth_growth must be > 1, got {self.bandwidth_growth}")
        if self.bandwidth_scales is not None and not (
                len(self.bandwidth_scales) > 0
                and all(0 < float(v) < np.inf for v in self.bandwidth_scales)):
            raise ValueError("learner.bandwidth_scales must be a list of finite values > 0, one "
                             f"per context dimension, or null; got {self.bandwidth_scales}")
        if int(self.bandwidth_max_widenings) < 0:
            raise ValueError(
                f"learner.bandwidth_max_widenings must be >= 0, got {self.bandwidth_max_widenings}"
            )
        parent = getattr(super(), "__post_init__", None)
        if parent is not None:
            parent()


@dataclass(frozen=True)
class Locality:
    """Locality of Q queries over n samples: log q (Q, n) row-normalised, q = exp(log q) (Q, n),
    ESS_q (Q,), the bandwidth h used per query (Q,), how often it was widened (Q,) int, the
    box-normalised queries c^* (Q, d_c) and the log normalisers log Z_j = logsumexp_i log w_ji
    (Q,) (both None if not recorded)."""

    log_q: Array
    q: Array
    ess: Array
    bandwidth: Array
    widenings: np.ndarray
    queries: Array | None = None
    log_normaliser: Array | None = None


def locality_coordinates(
    contexts: Array, low: Array, high: Array, scales: tuple[float, ...] | None = None
) -> Array:
    """The coordinates in which the locality kernel is isotropic: the box-normalised contexts
    c^ = (c - low) / (high - low) (n, d_c), divided per dimension by ``scales``
    (``LocalityConfig.bandwidth_scales``; None: c^ itself)."""
    normalised = box_normalise(contexts, low, high)
    if scales is None:
        return normalised
    return normalised / np.asarray(scales, dtype=np.float64)


def squared_distances(queries: Array, contexts: Array) -> Array:
    """||c*_j - c_i||^2 for queries (Q, d) and contexts (n, d) by the expansion
    ||a||^2 + ||b||^2 - 2 a.b as one GEMM (no (Q, n, d) temporary): (Q, n). The GEMM is only d
    deep, so it runs on one BLAS thread (measured: 2 threads gained nothing when the machine was
    idle and were several times slower while another process ran)."""
    centre = contexts.mean(axis=0)  # centring keeps the expansion's cancellation small
    a, b = queries - centre, contexts - centre
    with blas_threads(1):
        distances = a @ b.T
    distances *= -2.0
    distances += np.einsum("ij,ij->i", a, a)[:, None]
    distances += np.einsum("ij,ij->i", b, b)[None, :]
    return np.maximum(distances, 0.0, out=distances)


def _normalise_in_place(log_w: Array) -> tuple[Array, Array, Array, Array]:
    """normalise_log_weights, overwriting the caller's own temporary log_w with log q; also the
    log normalisers logsumexp_i log w_i (m,)."""
    peak = log_w.max(axis=1, keepdims=True)
    log_w -= peak
    q = np.exp(log_w)
    total = q.sum(axis=1, keepdims=True)
    q /= total
    log_total = np.log(total)
    log_w -= log_total
    return log_w, q, 1.0 / np.einsum("ij,ij->i", q, q), (peak + log_total)[:, 0]


def normalise_log_weights(log_w: Array) -> tuple[Array, Array, Array]:
    """Row-normalise log weights (Q, n) in the log domain: (log q, q, ESS_q = 1/sum q^2)."""
    return _normalise_in_place(np.array(log_w, dtype=np.float64))[:3]


#: A row of exp(log w) (log w <= 0, no shift) whose sum is at least this is normalised as it is:
#: its largest log weight is then >= log(1e-10 / n), so no entry within ~670 nats of the row's
#: maximum underflows. Rows below it are shifted by their maximum first, as logsumexp does.
SHIFT_FREE_TOTAL = 1e-10


def gaussian_coefficients(offsets: Array, bandwidth: Array) -> tuple[Array, Array, Array]:
    """The Gaussian log kernel -||b_i - a_j||^2 / (2 h_j^2) of query offsets a_j (m, d) and
    bandwidths h_j (m,) as row coefficients of the sample basis [b_i, 1, ||b_i||^2] (offsets and
    b in the same centred coordinates): (a_j / h_j^2 (m, d), -||a_j||^2 / (2 h_j^2) (m,),
    -1 / (2 h_j^2) (m,))."""
    inverse = 1.0 / np.asarray(bandwidth, dtype=np.float64) ** 2
    offsets = np.asarray(offsets, dtype=np.float64)
    return (offsets * inverse[:, None], -0.5 * inverse * np.einsum("ij,ij->i", offsets, offsets),
            -0.5 * inverse)


def _gaussian_basis(contexts: Array, centre: Array) -> Array:
    """The per-sample basis [c_i - c0, 1, ||c_i - c0||^2] (n, d + 2) of ``_gaussian``."""
    b = contexts - centre
    return np.concatenate([b, np.ones((b.shape[0], 1)), np.einsum("ij,ij->i", b, b)[:, None]],
                          axis=1)


def _gaussian(
    queries: Array, basis: Array, centre: Array, bandwidth: Array
) -> tuple[Array, Array, Array, Array]:
    """Normalised Gaussian locality of queries (m, d) with bandwidths (m,) over the samples of
    ``basis`` (``_gaussian_basis``), and its log normalisers (m,).

    log w_ji = -||c_i - c*_j||^2 / (2 h_j^2) is one GEMM, d + 2 deep, of the row coefficients
    [a_j / h_j^2, -||a_j||^2 / (2 h_j^2), -1 / (2 h_j^2)] (a_j = c*_j - c0, inputs centred on
    the memory mean c0 so that the expansion's cancellation stays small) with the basis, clipped at
    0; then q = exp(log w) / sum without shifting by the row maximum where that is safe
    (``SHIFT_FREE_TOTAL``). That is 5 passes over the (m, n) array fewer than the distances, a
    scaled copy and the shift (docs/algorithms.md#sec-8.2); the same q to ~1e-14 (relative)."""
    linear, constant, quadratic = gaussian_coefficients(queries - centre, bandwidth)
    coefficients = np.concatenate([linear, constant[:, None], quadratic[:, None]], axis=1)
    with blas_threads(1):  # d + 2 deep: one thread (see squared_distances)
        log_w = coefficients @ basis.T
    np.minimum(log_w, 0.0, out=log_w)
    with np.errstate(under="ignore"):
        q = np.exp(log_w)
    total = q.sum(axis=1)
    shifted = np.flatnonzero(~(total >= SHIFT_FREE_TOTAL))
    if shifted.size:  # far queries: logsumexp with the row maximum (log_w[shifted] is a copy)
        redone = _normalise_in_place(log_w[shifted])
        total[shifted] = 1.0
    q /= total[:, None]
    log_total = np.log(total)
    log_w -= log_total[:, None]
    with np.errstate(divide="ignore"):  # the shifted rows are still 0 here
        ess = 1.0 / np.einsum("ij,ij->i", q, q)
    if shifted.size:
        log_w[shifted], q[shifted], ess[shifted], log_total[shifted] = redone
    return log_w, q, ess, log_total


def adaptive_locality(
    queries: Array, contexts: Array, config: LocalityConfig, min_ess: float
) -> Locality:
    """Locality of box-normalised queries (Q, d_c) over box-normalised contexts (n, d_c), with the
    bandwidth widened per query until ESS_q >= min_ess (docs/algorithms.md#sec-6.3), when adaptation
    is on."""
    queries = np.asarray(queries, dtype=np.float64)
    centre = contexts.mean(axis=0)
    basis = _gaussian_basis(contexts, centre)
    bandwidth = np.full(queries.shape[0], float(config.bandwidth))
    widenings = np.zeros(queries.shape[0], dtype=np.int64)
    log_q, q, ess, log_normaliser = _gaussian(queries, basis, centre, bandwidth)
    steps = int(config.bandwidth_max_widenings) if config.adapt_bandwidth else 0
    for _ in range(steps):  # at most a handful of passes, each over the failing rows only
        rows = np.flatnonzero((ess < min_ess) & (bandwidth < config.bandwidth_max))
        if rows.size == 0:
            break
        bandwidth[rows] = np.minimum(bandwidth[rows] * config.bandwidth_growth,
                                     config.bandwidth_max)
        widenings[rows] += 1
        log_q[rows], q[rows], ess[rows], log_normaliser[rows] = _gaussian(
            queries[rows], basis, centre, bandwidth[rows])
    return Locality(log_q, q, ess, bandwidth, widenings, queries, log_normaliser)


#: Default (not from the paper): rows of q * d summing below this are redone in the log domain.
UNDERFLOW = 1e-250



def reweight(locality: Locality, log_d: Array) -> tuple[Array, Array, Array]:
    """Hybrid weights u_j = q_j d / sum_i q_ji d_i (docs/algorithms.md#sec-7) from the global
    weights given as log d (n,) (finite): (u (Q, n), KL(u_j || q_j) (Q,), ESS_u (Q,)).

    q is already normalised, so the product is formed directly and KL = u.log d - log(q.d) is one
    matrix-vector product; only rows whose sum underflows (every neighbour has a negligible
    global weight) are redone in the log domain."""
    u = locality.q * np.exp(log_d)
    total = u.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u /= total[:, None]
        kl = u @ log_d - np.log(total)
    low = np.flatnonzero(~(total > UNDERFLOW))
    if low.size:
        log_u, u[low], _, _ = _normalise_in_place(locality.log_q[low] + log_d)
        kl[low] = np.einsum("ij,ij->i", u[low], log_u - locality.log_q[low])
    flush_tiny(u)
    return u, np.maximum(kl, 0.0), 1.0 / np.einsum("ij,ij->i", u, u)


LOCALITY_DIAGNOSTICS = ("ess_q_min", "ess_q_median", "bandwidth_widened", "bandwidth_max")


def locality_diagnostics(ess: Array, widenings: np.ndarray, bandwidth: Array) -> dict[str, float]:
    """Per-query summaries of the locality (keys LOCALITY_DIAGNOSTICS): ESS_q, how many queries
    had their bandwidth widened, and the widest bandwidth used."""
    return {
        "ess_q_min": float(ess.min()),
        "ess_q_median": float(np.median(ess)),
        "bandwidth_widened": float(np.count_nonzero(widenings)),
        "bandwidth_max": float(bandwidth.max()),
    }
