"""The policy-fitting step shared by the memory-based and hybrid learners: steps 3-6 of local
CECER for all Q queries (Alg. 2 and 3 "Fit local generalizing policy"; docs/algorithms.md#sec-6.3
steps 3-6, docs/algorithms.md#sec-7, docs/algorithms.md#sec-8.1 steps 3-6, docs/algorithms.md#sec-9
items 6-7). Step 7, theta* ~ N(mu, Sigma*) with the jitter policy of docs/algorithms.md#sec-9 item
7, is done for every learner by ``Learner.ask``.

Given fit weights P (Q, n) (the local REPS weights p for the memory learner, u = q d / sum for the
hybrid) and the locality q (Q, n)::

    x_i = [1, c^_i - c-bar],  beta = (X^T P X + rho J)^{-1} X^T P Theta,  mu(c*) = beta^T x*
    rho = ridge_scale tr(sum_i p_i (x_i - x*)(x_i - x*)^T) / k'     (k' non-constant features)
    S = sum_i p_i r_i r_i^T around the new fit,  Sigma_old(c*) = sum_{i in G} q_i Sigma_i / q(G)
    Sigma* = CECER(S, Sigma_old(c*), gamma)

Three options change the published fit (``LocalFitConfig``; docs/algorithms.md#sec-6.3):
``covariance_source`` = "steps" takes S from the exploration steps, S = sum_i p_i s_i s_i^T with
s_i = theta_i - mu_i and mu_i the proposal mean that drew theta_i (``Samples.means``), instead of
the residuals r_i, and ``steps_share`` = a blends the two, S = (1 - a) S_residuals + a S_steps;
``mean_correction_width`` = w in (0, 1) adds to mu(c*) the weighted mean residual of a window w
times as wide, sum_i p'_i r_i with p' = P q^(1 / w^2 - 1) normalised.

``local_features`` = "squares" appends the squares (c^_i - c-bar)^2 of each coordinate to x_i,
"quadratic" also the products of every pair of coordinates (the full quadratic in c^).

G, the reference set of the entropy bound (``entropy_reference``), is every stored sample
("memory", the reconstruction of the local CECER papers, the default) or the newest generation of
the memory, the samples the previous policy drew ("previous"); see ``LocalFitConfig``.
``GenerationTracker`` finds the newest generation from consecutive memories.

The query-independent rows x_i give the same slope and mean as the query-centred form because the
intercept is not penalised (docs/algorithms.md#sec-6.3 step 3), so every moment is one GEMM shared
by all queries.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import wait
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from npss.fitting.cecer import BISECTION_STEPS, CecerResult, cecer
from npss.fitting.regression import (
    PSD_TOLERANCE,
    Design,
    prepare_design,
    solve_mean,
    solve_moments,
    weighted_moments,
)
from npss.numerics import (
    blas_threads,
    flush_tiny,
    jittered_cholesky,
    kept_pool,
    pack,
    unpack,
)
from npss.preprocessing import linear_features, standardise_returns
from npss.samples import Array, Samples
from npss.weighting.locality import Locality, adaptive_locality, locality_coordinates

ENTROPY_REFERENCES = ("previous", "memory")
ENTROPY_TARGETS = ("covariance", "entropy")
REFERENCE_PRECISIONS = ("float64", "float32")
#: Reference weights (of a row sum of 1) below this become 0 in the float32 product: below
#: 1.2e-38 they would be float32 subnormals, and dropping them moves an entry of Sigma_old(c*)
#: by at most n 1e-30 max_i |Sigma_i,ab|, far below float32 rounding.
FLOAT32_FLUSH = 1e-30
ENTROPY_RULES = ("bound", "schedule")
LOCAL_FEATURES = ("linear", "squares", "quadratic")
COVARIANCE_SOURCES = ("residuals", "steps")


#: Upper bound of ``gamma_per_dim`` (nats per parameter and iteration): far above any useful
#: value (0.005-0.1), and gamma = gamma_per_dim * D stays finite.
MAX_GAMMA_PER_DIM = 1e6


#: Smallest ``mean_correction_width`` other than 0: q^(1 / w^2) of a narrower window underflows
#: for every sample not at the query itself (and 1 / w^2 overflows for w below ~1e-154).
MIN_CORRECTION_WIDTH = 1e-3


def check_gamma_per_dim(value: float) -> None:
    """The check of ``learner.gamma_per_dim`` that every entropy-controlled learner shares:
    0 <= value <= MAX_GAMMA_PER_DIM."""
    if not 0 <= float(value) <= MAX_GAMMA_PER_DIM:
        raise ValueError(f"learner.gamma_per_dim must lie in [0, {MAX_GAMMA_PER_DIM:g}], got "
                         f"{value}")


def scheduled_gamma(gamma_per_dim: float, final: float, iterations: int, step: int) -> float:
    """CECER's reduction per parameter after tell ``step`` (0 for the first): a linear move from
    ``gamma_per_dim`` to ``final`` over ``iterations`` tells, then ``final``; ``gamma_per_dim``
    at every step when ``final`` is 0."""
    if final <= 0:
        return float(gamma_per_dim)
    return float(gamma_per_dim + (final - gamma_per_dim) * min(step / iterations, 1.0))


@dataclass(frozen=True)
class LocalFitConfig:
    """Local linear-Gaussian fit and CECER (docs/algorithms.md#sec-6.3 steps 3-7 and
    docs/algorithms.md#sec-10)."""

    gamma_per_dim: float = 0.02
    """CECER entropy reduction per update, gamma = gamma_per_dim * D nats (0.6 for the 30-D hole
    task, 0.08 for the 4-D cart-pole policy; the hybrid's cart-pole default is 0.04,
    ``HybridLearner.task_defaults``). Default (not from the paper), measured
    (docs/ablations.md): with the default whole-memory reference the realised drop is ~0.11
    nats per iteration of 0.6 on the hole task; against the previous policy
    (``entropy_reference`` = previous, ``entropy_target`` = entropy) it follows gamma where
    CECER binds, and there 0.02 contracts too fast for the hole task's 500 iterations
    (docs/ablations.md, section 9: 0.006 then tracks the default rule). On cart-pole (2 trials
    x 100 iterations, previous-policy rule) the final exploratory return was 496.7 (memory) and
    499.6 (hybrid) at 0.02 but 488.2 and 489.4 at 0.01."""
    gamma_per_dim_final: float = 0.0
    """CECER's entropy reduction per parameter after ``gamma_decay_iterations`` tells: the
    reduction of the asks after the k-th tell (k = 0 for the first) is gamma_per_dim +
    (gamma_per_dim_final - gamma_per_dim) min(k / gamma_decay_iterations, 1), a linear fall (or
    rise) that then stays (``scheduled_gamma``); 0 keeps ``gamma_per_dim`` constant, as in the
    paper. Default (not from the paper): 0; the hybrid's ``hole_toolbox`` default contracts fast
    during the approach and slower at the end (``HybridLearner.task_defaults``,
    docs/ablations.md, sections 48 and 49)."""
    gamma_decay_iterations: int = 500
    """The tells over which CECER's reduction moves from ``gamma_per_dim`` to
    ``gamma_per_dim_final``; default 500, the length of the paper's hole schedules."""
    local_features: str = "linear"
    """Inputs x of the local regression of theta on the context: "linear", [1, c^ - c-bar] (the
    locally weighted linear Gaussian of the papers), "squares", [1, c^ - c-bar, (c^ -
    c-bar)^2] with the square of each coordinate (no products), a local model whose mean can
    bend within the kernel window, or "quadratic", the squares and the product of every pair of
    coordinates (1 + 9 inputs for d_c = 3), the full quadratic in c^. Default (not from the
    paper): linear, as published; the memory learner overrides it (squares with epsilon 0.5,
    ``MemoryConfig``), the hybrid on hole reaching (``HybridLearner.task_defaults``). Measured
    (docs/ablations.md#sec-12, 5 trials x 500 iterations of hole reaching): squares brought the
    hybrid's held-out distance to 0.0128 m against 0.0588 m at the same held-out return, with
    more exploratory collisions (0.188 against 0.157); on cart-pole its final exploratory return
    fell to 485.6 against 491.0, below the 490 it must reach. For "quadratic" see
    docs/ablations.md#sec-33."""
    ridge_scale: float = 1e-4
    """Ridge rho = ridge_scale * tr(E_p[(x - x*)(x - x*)^T]) / k' on the k' non-constant inputs
    (the slope for linear features). Default (not from the paper): scale-aware, keeps the normal
    equations regular for collinear neighbourhoods (docs/algorithms.md#sec-9 item 6)."""
    query_chunk: int = 300
    """Queries processed together; bounds memory at ~5 (query_chunk x n) float64 arrays. Default
    (not from the paper): the 600 hole-reaching queries in two chunks (7 MB per array at n =
    3000), so that ``query_threads`` = 2 can run them in parallel. On one thread chunks of 300
    and 600 take the same time within the noise (measured, memory learner on the hole task:
    median ``t_iteration`` of iterations 11-30 0.305 s against 0.312 s; its ask on a memory
    after 150 iterations 0.256-0.279 s against 0.261-0.264 s). The chunks do not change the
    numbers beyond the dual's tolerance (the Newton iterations of a chunk's rows share their
    matrix products: the memory learner's thetas moved by 1e-8 in that ask, the hybrid's not at
    all)."""
    query_threads: int = 0
    """Threads that process the query chunks at once (1: one chunk after the other; 0: as many
    as the process may keep busy, ``npss.numerics.available_threads``, resolved when the learner
    is made). numpy and LAPACK release the GIL, so on a machine with idle cores the chunks run in
    parallel, with the same numbers as one after the other; each chunk's BLAS calls stay on one
    thread (``fit_threads`` and the memory learner's ``dual_threads`` must then be 1; with
    another value 0 means 1). Default (not from the paper): 0. A lone run on the idle 2-core
    machine then uses both cores (hole, iterations 11-30 of a fresh trial: memory 0.160 s median
    against 0.217 s on one thread, hybrid 0.173 s mean against 0.215 s), and the jobs of a
    parallel study, whose workers Hydra's joblib launcher and ``jobs`` > 1 limit to their share
    of the cores, stay on one thread each (docs/algorithms.md#sec-8.2)."""
    jitter_scale: float = 1e-10
    """Jitter delta = jitter_scale * tr(Sigma_old) / D, only if the Cholesky of Sigma_old(c*) fails.
    Default (not from the paper), docs/algorithms.md#sec-9 item 7 (Sigma* is jittered by
    Learner.ask)."""
    psd_tolerance: float = PSD_TOLERANCE
    """Recompute S exactly if lambda_min(S) < -psd_tolerance tr(S). Default (not from the paper):
    docs/algorithms.md#sec-8.2, guards the cancellation of the moment form."""
    cecer_bisection_steps: int = BISECTION_STEPS
    """Bisection steps for the CECER lambda on [0, 1 - 1e-12]. Default (not from the paper):
    50 halvings resolve lambda to ~1e-15 (docs/algorithms.md#sec-10)."""
    entropy_reference: str = "memory"
    """Which stored covariances Sigma_old(c*), the reference of the entropy bound, averages (with
    the locality weights q, renormalised): "memory", every stored sample (the reconstruction of
    the local CECER papers, 5 generations at keep / per_iteration = 5), or "previous", the newest
    generation of the memory (the samples drawn by the previous policy). Default (not from the
    paper), measured (docs/ablations.md, sections 1 and 9): with "memory" the bound lags the
    policy (a q-average over 5 generations sits ~2 generations back, and log det of an average
    exceeds the average log det), so the proposals' entropy falls 0.11 nats per iteration at a
    bound of 0.6 on the hole task; with "previous" and the "entropy" target it falls 0.37, as the
    bound says. But the slower contraction learns better over the paper's 500 iterations: held-out
    distance 0.036 / 0.049 m (seeds 0 / 1, ``benchmarks/hole_probe.py`` loop) at iterations 500 /
    300 against 0.088 / 0.128 m with "previous" and "entropy", which had matched it at iteration
    150. The faster rule is one key away (with ``gamma_per_dim`` 0.006 it tracks this default)."""
    reference_precision: str = "float64"
    """The precision of the q-average Sigma_old(c*) = sum_i q_i Sigma_i (``old_covariances``):
    "float64", or "float32", where the stored covariances are kept packed in float32 and the
    product (m, n) x (n, D (D + 1) / 2) runs in single precision (twice as fast; the result is
    float64 again). Every entry then errs by at most gamma_(n+2) sqrt(Sigma_aa Sigma_bb)
    (gamma_k = k u / (1 - k u), u = 2^-24: the stored entries are PSD, so sum_i q_i |Sigma_i,ab|
    <= sqrt(Sigma_aa Sigma_bb)); the means do not depend on it. Default (not from the paper):
    "float64", the precision of the committed studies (results/). Measured (docs/algorithms.md
    Sec. 8.2): the product of 300 queries took 9.2 ms against 18.2 ms, and late on the hole task
    (iteration 500) Sigma_old(c*) whitened by the float64 one stayed within 2.1e-4 of the
    identity; whole lone hole runs were 0-12 % faster (memory) and 1-5 % (hybrid). On trials 0 and
    1 x 500 iterations of hole reaching both learners then learnt as well as in float64, every
    difference within the spread of the 5 float64 trials (docs/ablations.md#sec-52). Every number
    of both learners moves with it, so it waits for the next rerun of the studies."""
    entropy_target: str = "covariance"
    """The target entropy of CECER: "covariance", H(Sigma_old(c*)) - gamma, as published, or
    "entropy", (the q-weighted mean of the reference samples' own entropies) - gamma, which
    removes the Jensen gap of averaging covariances of neighbouring contexts (the interpolation
    reference stays Sigma_old(c*); the gap is logged as ``entropy_gap_mean``, 0.4-2 nats on the
    hole task). Default (not from the paper): the published rule, which goes with the "memory"
    reference (see ``entropy_reference``). Measured (docs/ablations.md): with "previous" and
    "covariance" the realised drop was a third of gamma (0.202 of 0.6); with "previous" and
    "entropy" it is gamma for every query where CECER binds (0.366 of 0.6 on average over all
    queries of the hole task, 0.500 of 0.5 on the quadratic task)."""
    entropy_rule: str = "bound"
    """"bound": CECER as published, the entropy falls by at most gamma (lambda = 1 when the
    sample covariance S already loses less); "schedule": in addition, a Sigma* whose entropy
    stays above the target H_tgt (lambda = 1) is scaled by exp(2 (H_tgt - H) / D), so the
    entropy falls by exactly gamma per iteration. Default (not from the paper), measured on the
    hole task (docs/ablations.md)."""
    entropy_uniform_share: float = 0.0
    """Share of the entropy drop gamma taken by scaling the whole covariance, the rest by CECER:
    Sigma* = exp(-2 share gamma / D) CECER(S, Sigma_old(c*), (1 - share) gamma). CECER lowers the
    entropy only where S is narrower than Sigma_old; a direction where the weighted neighbours
    spread as widely as the old policy (on the hole task the goal angles) never shrinks, and
    the uniform part shrinks every direction alike, as the step size of CMA-ES does. 0 is CECER
    as published. Default (not from the paper), docs/ablations.md."""
    cecer_max_expansion: float = 0.0
    """Largest factor by which CECER may grow the variance of any direction over Sigma_old(c*)
    (the whitened eigenvalues of S are clipped at it; 0: no limit, CECER as published; 1:
    shrink-only; config values must be finite, so 0 stands for infinity).
    CECER fixes only the total entropy: it may pay for an expansion along the directions where
    S is wide (on the hole task the goal angles, where neighbouring good solutions differ) by
    collapsing others. Default (not from the paper), docs/ablations.md."""
    moment_weight_floor: float = 1e-30
    """Samples whose fit weight is at most this times the row sum in every query are left out
    of the moment GEMM of steps 3-4 when they are at least a quarter of the memory (0: every
    sample enters; ``npss.numerics.negligible_columns``, ``SKIP_MIN_SHARE``). Each normalised
    moment changes by at most (samples left out) x moment_weight_floor x the largest per-sample
    product, far below float64 rounding at 1e-30. Default (not from the paper): on the hole task
    the colliding episodes (20-41 % of the memory) have weights below 1e-38 in every query, the
    others above 1e-10; at 36 % the moment GEMM of 600 queries at n = 3000 took 31 ms instead of
    41 ms and the fitting step of an ask 8-11 ms less (docs/algorithms.md#sec-8.2)."""
    covariance_source: str = "residuals"
    """Where CECER's sample covariance S comes from: "residuals", the weighted residuals of the
    local regression, S = sum_i p_i r_i r_i^T (the locally weighted linear Gaussian, as
    published), or "steps", the weighted exploration steps, S = sum_i p_i s_i s_i^T with s_i =
    theta_i - mu_i around the mean mu_i of the proposal that drew theta_i (``Samples.means``;
    the weighted steps about the old mean, as in CMA-ES's rank-mu update). The residuals also
    hold the local model's misfit across the kernel window and the mean's drift over the
    memory's generations, which keep the exploration wide along the directions that move the
    hole task's tip (docs/ablations.md, sections 17 and 46). Default (not from the paper): the
    published "residuals"."""
    steps_share: float = 0.0
    """With ``covariance_source`` = "residuals", the share a in [0, 1] of CECER's sample
    covariance taken from the exploration steps: S = (1 - a) S_residuals + a S_steps (S_steps as
    for "steps"; a = 0 is the published fit, a = 1 the steps alone). A shrinkage between the two
    estimators: the residuals keep the exploration covering the local model's misfit and the
    mean's drift, which the mean needs, and the steps narrow the spread of the hole task's tip
    (docs/ablations.md, sections 17, 46 and 47). Default (not from the paper): 0; the hybrid's
    ``hole`` and ``hole_toolbox`` defaults and the memory learner's ``hole_toolbox`` default
    (0.25, ``task_defaults``) are measured in docs/ablations.md, sections 47-49."""
    mean_correction_width: float = 0.0
    """0: the mean is the local regression's mu(c*) = beta^T x*, as published. w in (0, 1): the
    weighted mean residual of a window w times as wide is added, mu(c*) + sum_i p'_i (theta_i -
    beta^T x_i) with p' = P q^(1 / w^2 - 1) normalised (q^(1 / w^2) is the Gaussian locality
    at w h): a local-constant correction of the regression's bias across its window
    ("twicing"). Default (not from the paper): 0 (docs/ablations.md, sections 45 and 46)."""
    fit_threads: int = 1
    """BLAS threads of the local fit (0: the BLAS default). Default (not from the paper):
    measured on this 2-core machine, 2 threads made the memory learner's ask ~10 % faster when
    the machine was idle but ~40 % slower while one other process ran (e.g. parallel trials)."""

    @property
    def design_steps_share(self) -> float:
        """The share of S that the design takes from the steps (``prepare_memory``): 1 for
        ``covariance_source`` = "steps", else ``steps_share``."""
        return 1.0 if self.covariance_source == "steps" else float(self.steps_share)

    def gamma_at(self, step: int) -> float:
        """CECER's reduction per parameter for the asks after tell ``step`` (0 for the first)."""
        return scheduled_gamma(self.gamma_per_dim, self.gamma_per_dim_final,
                               self.gamma_decay_iterations, step)

    def __post_init__(self) -> None:
        check_gamma_per_dim(self.gamma_per_dim)
        if not 0 <= float(self.gamma_per_dim_final) <= MAX_GAMMA_PER_DIM:
            raise ValueError(f"learner.gamma_per_dim_final must lie in [0, "
                             f"{MAX_GAMMA_PER_DIM:g}] (0: a constant gamma_per_dim), got "
                             f"{self.gamma_per_dim_final}")
        for key in ("ridge_scale", "jitter_scale", "psd_tolerance", "moment_weight_floor"):
            if not float(getattr(self, key)) >= 0:
                raise ValueError(f"learner.{key} must be >= 0, got {getattr(self, key)}")
        for key in ("query_chunk", "cecer_bisection_steps", "gamma_decay_iterations"):
            if int(getattr(self, key)) < 1:
                raise ValueError(f"learner.{key} must be >= 1, got {getattr(self, key)}")
        if int(self.query_threads) < 0:
            raise ValueError(f"learner.query_threads must be >= 0 (0: as many as the process "
                             f"may use), got {self.query_threads}")
        if self.entropy_reference not in ENTROPY_REFERENCES:
            raise ValueError(f"learner.entropy_reference must be one of {ENTROPY_REFERENCES}, "
                             f"got {self.entropy_reference!r}")
        if self.entropy_target not in ENTROPY_TARGETS:
            raise ValueError(f"learner.entropy_target must be one of {ENTROPY_TARGETS}, "
                             f"got {self.entropy_target!r}")
        if self.reference_precision not in REFERENCE_PRECISIONS:
            raise ValueError(f"learner.reference_precision must be one of "
                             f"{REFERENCE_PRECISIONS}, got {self.reference_precision!r}")
        if not 0.0 <= float(self.entropy_uniform_share) <= 1.0:
            raise ValueError("learner.entropy_uniform_share must lie in [0, 1], got "
                             f"{self.entropy_uniform_share}")
        if not (float(self.cecer_max_expansion) == 0.0 or float(self.cecer_max_expansion) >= 1.0):
            raise ValueError("learner.cecer_max_expansion must be 0 (no limit) or >= 1, got "
                             f"{self.cecer_max_expansion}")
        if self.local_features not in LOCAL_FEATURES:
            raise ValueError(f"learner.local_features must be one of {LOCAL_FEATURES}, "
                             f"got {self.local_features!r}")
        if self.entropy_rule not in ENTROPY_RULES:
            raise ValueError(f"learner.entropy_rule must be one of {ENTROPY_RULES}, "
                             f"got {self.entropy_rule!r}")
        if self.covariance_source not in COVARIANCE_SOURCES:
            raise ValueError(f"learner.covariance_source must be one of {COVARIANCE_SOURCES}, "
                             f"got {self.covariance_source!r}")
        share = float(self.steps_share)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"learner.steps_share must lie in [0, 1], got {self.steps_share}")
        if share > 0.0 and self.covariance_source != "residuals":
            raise ValueError("learner.steps_share blends the steps into the residuals' "
                             "covariance: it needs learner.covariance_source=residuals, got "
                             f"{self.covariance_source!r}")
        width = float(self.mean_correction_width)
        if not (width == 0.0 or MIN_CORRECTION_WIDTH <= width < 1.0):
            raise ValueError("learner.mean_correction_width must be 0 (no correction) or lie "
                             f"in [{MIN_CORRECTION_WIDTH:g}, 1), got {self.mean_correction_width}")
        if int(self.fit_threads) < 0:
            raise ValueError(f"learner.fit_threads must be >= 0, got {self.fit_threads}")
        if int(self.query_threads) > 1 and int(self.fit_threads) != 1:
            raise ValueError("learner.query_threads > 1 runs every query chunk on one BLAS "
                             f"thread: learner.fit_threads must then be 1, got {self.fit_threads}")
        parent = getattr(super(), "__post_init__", None)
        if parent is not None:
            parent()


@dataclass(frozen=True)
class MemoryArrays:
    """Query-independent arrays of the memory (computed in ``tell``): box-normalised contexts c^
    (n, d_c; in the locality's coordinates, ``npss.weighting.locality.locality_coordinates``),
    their mean c-bar (d_c,), dual features phi = c^ - c-bar (n, d_c), standardised returns (n,)
    and whether they were degenerate, the regression design on x = [1, c^ - c-bar], the stored
    covariances packed (n, D (D + 1) / 2; float32 for ``reference_precision`` = "float32"), the
    size of the newest generation (the last
    ``newest`` rows), the stored covariances' log determinants (n,) (None unless the
    entropy target needs them; NaN on rows the entropy reference does not read)."""

    contexts: Array
    centre: Array
    features: Array
    returns: Array
    degenerate: bool
    design: Design
    packed_covariances: Array
    newest: int = 0
    log_dets: Array | None = None
    local_features: str = "linear"


@dataclass(frozen=True)
class LocalPolicies:
    """Local Gaussians for m queries: mean (m, D), covariance Sigma* (m, D, D), CECER lambda,
    entropy and old entropy (m,), old_jittered (Sigma_old(c*) needed jitter) and psd_recomputed
    (m,) bool, the slope ridge (m,), and the Jensen gap added to gamma by the "entropy" target
    (m,) (0 otherwise)."""

    mean: Array
    covariance: Array
    lam: Array
    entropy: Array
    old_entropy: Array
    old_jittered: np.ndarray
    psd_recomputed: np.ndarray
    ridge: Array
    target_gap: Array


def packed_covariances(covariances: Array, precision: str = "float64") -> Array:
    """The stored covariances (n, D, D) packed (n, D (D + 1) / 2) in ``precision``; in float32
    with the entries that would be subnormals (|x| < 1.2e-38) set to 0."""
    packed = pack(covariances)
    if precision == "float64":
        return packed
    packed = packed.astype(np.float32)
    packed[np.abs(packed) < np.finfo(np.float32).tiny] = 0.0
    return packed


def prepare_memory(
    samples: Samples, low: Array, high: Array, newest: int | None = None,
    log_dets: str | None = None, return_transform: str = "none", local_features: str = "linear",
    bandwidth_scales: tuple[float, ...] | None = None, steps_share: float = 0.0,
    reference_precision: str = "float64",
) -> MemoryArrays:
    """The query-independent precomputation over the memory (cheap, done once per ``tell``):
    ``newest`` rows form the newest generation (None: all), ``log_dets`` also computes log det
    Sigma_i of the stored covariances the entropy reference reads: "all" rows, or only the
    "newest" generation (NaN elsewhere, rows the reference never reads); ``return_transform`` is
    applied to the returns before they are standardised
    (``npss.preprocessing.transform_returns``); ``local_features`` selects the regression inputs
    (``LocalFitConfig.local_features``); the contexts are in the locality's coordinates
    (``npss.weighting.locality.locality_coordinates`` with ``bandwidth_scales``); ``steps_share``
    blends the exploration steps theta_i - mu_i (``Samples.means``) into the design's second
    moments (``LocalFitConfig.design_steps_share``); ``reference_precision`` is the dtype of the
    packed covariances (``LocalFitConfig.reference_precision``)."""
    n = len(samples)
    share = float(steps_share)
    if share > 0.0 and samples.means is None:
        raise ValueError("learner.covariance_source=steps (or learner.steps_share > 0) needs "
                         "the proposal means of the memory's samples (Samples.means), which "
                         "these samples lack")
    newest = n if newest is None else int(min(max(newest, 1), n))
    dets = None
    if log_dets:
        rows = slice(n - newest, n) if log_dets == "newest" else slice(0, n)
        dets = np.full(n, np.nan)
        sign, values = np.linalg.slogdet(samples.covariances[rows])
        dets[rows] = np.where(sign > 0, values, -np.inf)
    contexts = locality_coordinates(samples.contexts, low, high, bandwidth_scales)
    features = linear_features(contexts)
    returns, degenerate = standardise_returns(samples.returns, return_transform)
    inputs = np.concatenate([np.ones((len(samples), 1)), regression_features(
        features, local_features)], axis=1)
    return MemoryArrays(
        contexts=contexts,
        centre=contexts.mean(axis=0),
        features=features,
        returns=returns,
        degenerate=degenerate,
        design=prepare_design(inputs, samples.thetas,
                              samples.thetas - samples.means if share > 0.0 else None, share),
        packed_covariances=packed_covariances(samples.covariances, reference_precision),
        newest=newest,
        log_dets=dets,
        local_features=local_features,
    )


def regression_features(offsets: Array, local_features: str) -> Array:
    """The non-constant regression inputs (m, k') from offsets c^ - c-bar (m, d_c): the offsets
    ("linear"), the offsets and their squares ("squares"), or those and the products of every
    pair of coordinates i < j in row-major order ("quadratic")."""
    if local_features == "linear":
        return offsets
    columns = [offsets, offsets**2]
    if local_features == "quadratic":
        rows, cols = np.triu_indices(offsets.shape[1], k=1)
        columns.append(offsets[:, rows] * offsets[:, cols])
    return np.concatenate(columns, axis=1)


class GenerationTracker:
    """Finds the newest generation of the FIFO memory, the samples drawn by the previous policy,
    without knowing the schedule: ``update(samples)`` locates the row that was newest in the
    previous memory (the marker: its return and the first and last entries of its theta, compared
    exactly) and counts the rows after it. With no marker (the first ``tell``: the memory is the
    initial batch, one generation) or no match (the whole memory was replaced) every row is
    newest. The marker is part of the learner's state (plain floats), so a resumed run finds the
    same generation."""

    KEYS = ("generation_marker_set", "generation_marker_return", "generation_marker_first",
            "generation_marker_last")

    def __init__(self) -> None:
        self.marker: tuple[float, float, float] | None = None

    def update(self, samples: Samples) -> int:
        """The size of the newest generation of ``samples``; remembers its newest row."""
        n, newest = len(samples), len(samples)
        if self.marker is not None:
            ret, first, last = self.marker
            hits = np.flatnonzero((samples.returns == ret) & (samples.thetas[:, 0] == first)
                                  & (samples.thetas[:, -1] == last))
            if hits.size:
                newest = max(n - 1 - int(hits[-1]), 1)
        self.marker = (float(samples.returns[-1]), float(samples.thetas[-1, 0]),
                       float(samples.thetas[-1, -1]))
        return newest

    def state_dict(self) -> dict[str, float]:
        """Plain finite floats (checkpoints refuse non-finite state): a flag and the marker."""
        values = (0.0, 0.0, 0.0) if self.marker is None else self.marker
        return dict(zip(self.KEYS, (float(self.marker is not None), *values), strict=True))

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if all(key in state for key in self.KEYS):
            values = tuple(float(state[key]) for key in self.KEYS[1:])
            self.marker = values if float(state["generation_marker_set"]) else None


def query_chunks(count: int, size: int) -> list[slice]:
    """Consecutive slices of at most ``size`` queries covering range(count)."""
    return [slice(start, min(start + size, count)) for start in range(0, count, size)]


def old_cholesky(cov: Array, jitter_scale: float, tries: int = 8) -> tuple[Array, Array, Array]:
    """Lower Cholesky factors of Sigma_old (m, D, D); a failing row gets jitter delta I, delta =
    jitter_scale tr / D, growing x100 per retry. Returns (chol, covariance used, jittered (m,))."""
    chol = jittered_cholesky(cov, tuple(jitter_scale * 100.0**k for k in range(tries + 1)))
    if chol.failed.any():
        j = int(np.flatnonzero(chol.failed)[0])
        raise ValueError(f"covariance of query {j} is not positive definite even with jitter")
    return chol.factors, chol.matrices, chol.levels > 0


def slope_ridge(gram: Array, offsets: Array, ridge_scale: float) -> Array:
    """rho (m,) = ridge_scale tr(E_p[(x - x*)(x - x*)^T]) / k' from G = E_p[x x^T] (m, k, k) on
    x = [1, features] and the queries' features x* (m, k' = k - 1), e.g. c^* - c-bar."""
    second = np.trace(gram[:, 1:, 1:], axis1=1, axis2=2)
    first = np.einsum("mk,mk->m", gram[:, 0, 1:], offsets)
    spread = second - 2.0 * first + np.einsum("mk,mk->m", offsets, offsets)
    return ridge_scale * np.maximum(spread, 0.0) / offsets.shape[1]


def scale_entropy(result: CecerResult, drop: Array, dim: int) -> CecerResult:
    """Sigma -> exp(-2 drop / D) Sigma: the entropy falls by ``drop`` (Q,) in every row."""
    factor = np.exp(-2.0 * drop / dim)
    return CecerResult(lam=result.lam, covariance=result.covariance * factor[:, None, None],
                       entropy=result.entropy - drop, old_entropy=result.old_entropy)


def scale_to_target(result: CecerResult, gamma: Array, dim: int) -> CecerResult:
    """The "schedule" rule: rows whose entropy lies above H(Sigma_old) - gamma are scaled down to
    it (Sigma -> k Sigma changes the entropy by D/2 log k)."""
    excess = np.maximum(result.entropy - (result.old_entropy - gamma), 0.0)
    factor = np.exp(-2.0 * excess / dim)
    return CecerResult(lam=result.lam, covariance=result.covariance * factor[:, None, None],
                       entropy=result.entropy - excess, old_entropy=result.old_entropy)


def reference_weights(q: Array, newest: int, reference: str) -> tuple[slice, Array]:
    """The rows of the memory that Sigma_old(c*) averages and their weights (m, rows): all rows
    with q itself ("memory"), or the newest ``newest`` rows with q renormalised over them
    ("previous"); a query whose newest rows carry no weight at all (all underflow, far from every
    new sample) gets uniform weights over the newest generation."""
    n = q.shape[1]
    if reference == "memory" or newest >= n:
        return slice(0, n), q
    rows = slice(n - newest, n)
    restricted = q[:, rows]
    total = restricted.sum(axis=1)
    empty = ~(total > 1e-300)
    restricted = restricted / np.where(empty, 1.0, total)[:, None]
    restricted[empty] = 1.0 / newest
    return rows, restricted


def old_covariances(reference: Array, packed: Array, dim: int) -> Array:
    """Sigma_old(c*) (m, D, D) = reference @ packed for the reference weights (m, n) and packed
    covariances (n, D (D + 1) / 2), in the packed array's precision (float32: the weights are
    rounded to float32 and the product returned in float64; ``LocalFitConfig.
    reference_precision``)."""
    if packed.dtype == np.float32:
        # float32 subnormals would slow the GEMM 5-10x
        weights = flush_tiny(reference.astype(np.float32), FLOAT32_FLUSH)
        return unpack((weights @ packed).astype(np.float64), dim)
    return unpack(reference @ packed, dim)


def fit_local(
    memory: MemoryArrays, weights: Array, q: Array, queries: Array, config: LocalFitConfig
) -> LocalPolicies:
    """Steps 3-6 of docs/algorithms.md#sec-6.3 for m queries: fit weights (m, n), locality q
    (m, n), box-normalised queries c^* (m, d_c) -> LocalPolicies."""
    with blas_threads(config.fit_threads):
        return _fit_local(memory, weights, q, queries, config)


def fit_local_means(
    memory: MemoryArrays, weights: Array, q: Array, queries: Array, config: LocalFitConfig
) -> Array:
    """Step 3 of docs/algorithms.md#sec-6.3 alone, the local means mu(c*) (m, D) for fit weights
    (m, n), the locality q (m, n; read by ``mean_correction_width`` only) and box-normalised
    queries (m, d_c): the held-out evaluation of the policy mean needs no covariance
    (Sigma_old, CECER). On one BLAS thread (``fit_threads`` = 1, the default) the moments are
    the leading columns of the GEMM of ``fit_local`` in whole blocks (``weighted_moments(
    second=False)``); on several, whose split of the product depends on its width, the whole
    GEMM. Either way the means are those of ``fit_local`` bit for bit."""
    with blas_threads(config.fit_threads):
        design = memory.design
        offsets = regression_features(queries - memory.centre, memory.local_features)
        moments = weighted_moments(design, weights, second=int(config.fit_threads) != 1,
                                   column_floor=config.moment_weight_floor)
        ridge = slope_ridge(moments.gram, offsets, config.ridge_scale)
        beta = solve_mean(design, moments, ridge, np.arange(design.inputs.shape[1]) > 0)
        return _corrected(_local_mean(offsets, beta), design, weights, q, beta, config)


def mean_correction(design: Design, weights: Array, q: Array, beta: Array, width: float) -> Array:
    """The weighted mean residual (m, D) of the fit beta (m, k, D) in a window ``width`` (0 < w <
    1) times as wide as the locality q (m, n): sum_i p'_i (theta_i - beta^T x_i) with p' =
    weights q^(1 / w^2 - 1), normalised per row (``LocalFitConfig.mean_correction_width``)."""
    raw = weights * q ** (1.0 / width**2 - 1.0)
    total = raw.sum(axis=1, keepdims=True)
    narrow = raw / np.maximum(total, np.finfo(float).tiny)
    fitted = np.einsum("mk,mkd->md", narrow @ design.inputs, beta)
    # a window so narrow that every weight underflows holds no residual: no correction
    return np.where(total > 0, narrow @ design.centred + design.mean - fitted, 0.0)


def _row_normalised(weights: Array) -> Array:
    """weights (m, n) with every row summed to 1 (an all-zero row stays 0)."""
    return weights / np.maximum(weights.sum(axis=1, keepdims=True), np.finfo(float).tiny)


def _corrected(mean: Array, design: Design, weights: Array, q: Array, beta: Array,
               config: LocalFitConfig) -> Array:
    width = float(config.mean_correction_width)
    return mean if width == 0.0 else mean + mean_correction(design, weights, q, beta, width)


def _local_mean(offsets: Array, beta: Array) -> Array:
    """mu(c*) = beta^T [1, x*] (m, D) from the queries' regression features x* (m, k - 1), beta
    (m, k, D)."""
    x_star = np.concatenate([np.ones((offsets.shape[0], 1)), offsets], axis=1)
    return np.einsum("mk,mkd->md", x_star, beta)


def _fit_local(
    memory: MemoryArrays, weights: Array, q: Array, queries: Array, config: LocalFitConfig
) -> LocalPolicies:
    design = memory.design
    if design.steps_share != config.design_steps_share:
        raise ValueError(f"the memory's design blends steps_share={design.steps_share}, the "
                         f"fit asks for {config.design_steps_share} "
                         "(prepare_memory(steps_share=...))")
    offsets = regression_features(queries - memory.centre, memory.local_features)
    penalise = np.arange(design.inputs.shape[1]) > 0
    moments = weighted_moments(design, weights, column_floor=config.moment_weight_floor)
    ridge = slope_ridge(moments.gram, offsets, config.ridge_scale)
    dim = design.centred.shape[1]
    # S from the residuals, with the steps blended in by the design (all of it for "steps")
    fit = solve_moments(design, moments, weights, ridge, penalise, config.psd_tolerance)
    beta, sample_cov, recomputed = fit.beta, fit.covariance, fit.recomputed
    mean = _corrected(_local_mean(offsets, beta), design, weights, q, beta, config)
    rows, reference = reference_weights(q, memory.newest, config.entropy_reference)
    old_cov = old_covariances(reference, memory.packed_covariances[rows], dim)
    old_chol, old_cov, old_jittered = old_cholesky(old_cov, config.jitter_scale)
    gamma = np.full(offsets.shape[0], config.gamma_per_dim * dim)
    gap = np.zeros_like(gamma)
    if config.entropy_target == "entropy" and memory.log_dets is not None:
        old_log_det = 2.0 * np.log(np.diagonal(old_chol, axis1=1, axis2=2)).sum(axis=1)
        log_dets = memory.log_dets[rows]
        finite = np.isfinite(log_dets)
        mean_log_det = reference[:, finite] @ log_dets[finite]
        mean_log_det /= np.maximum(reference[:, finite].sum(axis=1), np.finfo(float).tiny)
        gap = np.maximum(0.5 * (old_log_det - mean_log_det), 0.0)  # Jensen: log det is concave
    share = float(config.entropy_uniform_share)
    result = cecer(sample_cov, old_cov, (1.0 - share) * gamma + gap, old_chol,
                   config.cecer_bisection_steps,
                   float(config.cecer_max_expansion) or np.inf)
    if share > 0:
        result = scale_entropy(result, share * gamma, dim)
    if config.entropy_rule == "schedule":
        result = scale_to_target(result, gamma + gap, dim)
    return LocalPolicies(
        mean=mean,
        covariance=result.covariance,
        lam=result.lam,
        entropy=result.entropy,
        old_entropy=result.old_entropy,
        old_jittered=old_jittered,
        psd_recomputed=recomputed,
        ridge=ridge,
        target_gap=gap,
    )


def concatenate_policies(parts: list[LocalPolicies]) -> LocalPolicies:
    """The LocalPolicies of consecutive query chunks joined along the query axis."""
    return LocalPolicies(
        **{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(parts[0])}
    )


def map_chunks(function: Callable[[slice], Any], count: int, size: int, threads: int) -> list:
    """``function(rows)`` for the consecutive query chunks of range(count) (``query_chunks``), in
    order: one after the other, or on ``threads`` threads when there are several chunks (numpy
    and LAPACK release the GIL, so the chunks then run in parallel; each chunk's arithmetic is the
    same either way): the calling thread takes the first chunk and a kept pool the others.
    Measured against a new pool of ``threads`` workers per call (hole, iterations 11-30 of a
    fresh lone trial, six interleaved pairs on the idle 2-core machine): hybrid mean 0.176-0.193 s
    against 0.191-0.243 s, faster in all six; memory median within +-0.015 s either way."""
    chunks = query_chunks(count, size)
    if int(threads) <= 1 or len(chunks) <= 1:
        return [function(rows) for rows in chunks]
    pool = kept_pool("npss-chunk", min(int(threads), len(chunks)) - 1)
    rest = [pool.submit(function, rows) for rows in chunks[1:]]
    try:
        first = function(chunks[0])  # the calling thread takes the first chunk itself
    finally:
        wait(rest)  # no chunk outlives the call, whatever happened to the first
    return [first, *(future.result() for future in rest)]


def fit_queries(
    memory: MemoryArrays,
    queries: Array,
    config: Any,
    min_ess: float,
    weigh: Callable[[Locality], tuple[Array, dict[str, Array]]],
    weighting_phase: str,
) -> tuple[LocalPolicies, dict[str, Array], dict[str, float]]:
    """The per-query part of the memory-based and hybrid learners for box-normalised queries
    (Q, d_c), ``config.query_chunk`` at a time on ``config.query_threads`` threads: the adaptive
    locality and the learner's fit weights ``weigh(locality) -> (P (m, n), per-query diagnostic
    arrays)``, timed as ``weighting_phase``, then the local fit, timed as ``t_fitting``. The two
    learners differ only in ``weigh`` (a local dual, or the global weights times the locality) and
    in where that step counts. Returns the joined policies, the per-query arrays joined over the
    chunks, and the wall time of each phase (s): with several threads, the chunks' phase times
    are summed and scaled to the wall time of the whole loop, so the phases still add up to it."""

    def chunk(rows: slice) -> tuple[LocalPolicies, dict[str, Array], float, float]:
        start = time.perf_counter()
        locality = adaptive_locality(queries[rows], memory.contexts, config, min_ess)
        weights, record = weigh(locality)
        middle = time.perf_counter()
        policies = fit_local(memory, weights, locality.q, queries[rows], config)
        return policies, record, middle - start, time.perf_counter() - middle

    start = time.perf_counter()
    results = map_chunks(chunk, queries.shape[0], config.query_chunk, config.query_threads)
    wall = time.perf_counter() - start
    weighting, fitting = sum(r[2] for r in results), sum(r[3] for r in results)
    if int(config.query_threads) > 1 and len(results) > 1 and weighting + fitting > 0:
        scale = wall / (weighting + fitting)
        weighting, fitting = weighting * scale, fitting * scale
    times = {weighting_phase: weighting}
    times["t_fitting"] = times.get("t_fitting", 0.0) + fitting
    records = [r[1] for r in results]
    joined = {key: np.concatenate([record[key] for record in records]) for key in records[0]}
    return concatenate_policies([r[0] for r in results]), joined, times


def fit_query_means(
    memory: MemoryArrays,
    queries: Array,
    config: Any,
    min_ess: float,
    weigh: Callable[[Locality], tuple[Array, dict[str, Array]]],
) -> Array:
    """The local means alone (Q, D) for box-normalised queries (Q, d_c), ``config.query_chunk``
    at a time on ``config.query_threads`` threads: ``fit_queries`` without the covariances
    (Sigma_old, CECER), untimed."""

    def chunk(rows: slice) -> Array:
        locality = adaptive_locality(queries[rows], memory.contexts, config, min_ess)
        weights, _ = weigh(locality)
        return fit_local_means(memory, weights, locality.q, queries[rows], config)

    return np.concatenate(map_chunks(chunk, queries.shape[0], config.query_chunk,
                                     config.query_threads))


FIT_DIAGNOSTICS = (
    "cecer_lambda_mean", "cecer_lambda_min", "entropy_mean", "entropy_drop_mean",
    "old_jitter_count", "psd_recomputed", "ridge_median", "entropy_gap_mean",
)


def fit_diagnostics(policies: LocalPolicies) -> dict[str, float]:
    """Per-query summaries of the fitting step (keys FIT_DIAGNOSTICS)."""
    return {
        "cecer_lambda_mean": float(policies.lam.mean()),
        "cecer_lambda_min": float(policies.lam.min()),
        "entropy_mean": float(policies.entropy.mean()),
        "entropy_drop_mean": float((policies.old_entropy - policies.entropy).mean()),
        "old_jitter_count": float(policies.old_jittered.sum()),
        "psd_recomputed": float(policies.psd_recomputed.sum()),
        "ridge_median": float(np.median(policies.ridge)),
        "entropy_gap_mean": float(policies.target_gap.mean()),
    }


def prepare_for_fit(
    samples: Samples, low: Array, high: Array, tracker: GenerationTracker, config: Any
) -> tuple[MemoryArrays, dict[str, float]]:
    """``prepare_memory`` for a learner's ``tell``: the newest generation from ``tracker``, the
    stored log determinants if the entropy target needs them; and the tell diagnostic
    ``generation_size`` (rows in the newest generation)."""
    newest = tracker.update(samples)
    reference_rows = "newest" if config.entropy_reference == "previous" else "all"
    memory = prepare_memory(samples, low, high, newest,
                            log_dets=reference_rows if config.entropy_target == "entropy" else None,
                            return_transform=getattr(config, "return_transform", "none"),
                            local_features=config.local_features,
                            bandwidth_scales=config.bandwidth_scales,
                            steps_share=config.design_steps_share,
                            reference_precision=config.reference_precision)
    return memory, {"generation_size": float(memory.newest)}
