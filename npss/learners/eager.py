"""The eager learner: non-parametric REPS weights and a weighted GP policy (paper Alg. 1).

    for iteration: weighting step:      optimise the dual g for eta and alpha, global weights d
                   policy fitting step: fit the global non-parametric policy pi~(theta | c)
                   for episode j:       sample theta from pi~(theta | c_j)

docs/algorithms.md#sec-5.10. ``tell`` runs the weighting step
(``npss.weighting.global_weighting``, NP-REPS with whitened Nystrom features) and the fitting step:
mean-1 weights d = n p, the prior mean m(c) (``gp_prior_mean``: by default a weighted linear fit
of theta on the context, or on the context and its squares, or the weighted mean theta_p) and
the weighted std s of theta - m(c) per dimension, Y = (Theta - m(C)) / s,
ML-II of the GP hyperparameters on a deterministic weight-stratified subsample (warm-started,
capped), then the policy GP on all kept points: with ``gp_method`` = "sparse" (default) the DTC
GP on at most ``gp_inducing_points`` greedily chosen inducing contexts, O(n m^2)
(docs/algorithms.md#sec-5.13), with "exact" one full-n factorisation; either with the jitter
policy (docs/algorithms.md#sec-5.8): jitter levels, then the previous hyperparameters, then the
previous policy (before any policy exists: the task's initial distribution). ``ask`` evaluates
the GP at all Q contexts at once (docs/algorithms.md#sec-8.3) and returns the search distribution
N(m(c*) + s * mu(c*), kappa sigma_*^2(c*) diag(s) R diag(s)), R the correlation matrix of
``exploration_shape`` (I for "diagonal", R(c*) per context for "local"); the base class samples
it.

Exploration control (``exploration_control``, default "entropy"): the scalar kappa is set in
every ``tell`` so that the mean entropy of the new search distribution (over fixed reference
contexts, below) is the mean entropy of the newest generation's own covariances (the samples the
previous policy drew, found by ``GenerationTracker``) minus gamma = gamma_per_dim * D::

    H_raw(c) = 1/2 sum_j log(2 pi e s_j^2 sigma_*^2(c)) + 1/2 log det R(c),
    H_prev = mean_i H(Sigma_i), i newest
    log kappa = 2 (H_prev - gamma - mean_r H_raw(c_r)) / D

where H_raw is averaged over a fixed set of REFERENCE_CONTEXTS contexts drawn from the task's
context distribution (seeded, so runs and resumptions agree): like the previous policy's queries,
they are not training points, at which the GP variance would be smaller (measured: evaluating
H_raw at the newest samples' own contexts let the proposals' entropy *rise* 0.6 nats per
iteration at lengthscale 0.3). So the proposals' entropy falls by gamma per iteration while the GP
keeps the shape (per dimension s_j, and the context dependence sigma_*^2(c), "determined by
density of data"). With "none", kappa = 1: the exploration is the ML-II predictive variance,
which does not shrink (ML-II keeps sigma_n near the weighted spread of theta).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from npss.fitting.gp import (
    SparseGP,
    WeightedGP,
    fit_gp,
    fit_hyperparameters,
    fit_sparse_gp,
    pack,
    subsample_indices,
    unpack,
)
from npss.fitting.local_fit import GenerationTracker, check_gamma_per_dim, regression_features
from npss.learners.base import Learner, Timer
from npss.numerics import (
    JITTER_LEVELS,
    TINY_WEIGHT,
    blas_threads,
    jittered_cholesky,
    packed_products,
)
from npss.numerics import unpack as unpack_packed
from npss.preprocessing import standardise_contexts
from npss.samples import Array, Samples
from npss.weighting.global_weighting import GlobalWeighting, GlobalWeightingConfig
from npss.weighting.locality import normalise_log_weights, squared_distances

#: Contexts (drawn once, seeded) at which the controlled exploration compares entropies.
REFERENCE_CONTEXTS = 500
REFERENCE_SEED = 20160901

EXPLORATION_SHAPES = ("diagonal", "full", "posterior", "local")
#: Relative jitters tried on the residual correlation matrices of the "full", "posterior" and
#: "local" shapes.
SHAPE_JITTERS = JITTER_LEVELS

FALLBACKS = ("none", "previous hyperparameters", "previous policy", "initial distribution")


@dataclass(frozen=True)
class EagerConfig(GlobalWeightingConfig):
    """Global-dual fields (inherited) plus the GP policy; all defaults are not from the paper."""

    gp_lengthscale_bounds: tuple[float, float] = (2.0, 20.0)
    """ML-II bounds of every lengthscale (standardised context units). Not the usual small
    lower bound (0.05): ML-II drove every lengthscale to its lower bound in every measured
    run (bounds 0.05, 0.25, 0.5, 1): with the noise sigma_n^2 / d, a vanishing lengthscale turns
    K_f into weight-independent white noise, which the marginal likelihood prefers. The lower
    bound is thus in effect the lengthscale; at 0.05 the policy learnt no context dependence
    (quadratic task, 25 iterations: held-out return -4.8 -> -2.8, at 1.0: -4.8 -> -0.3).
    Default 2.0 rather than 1.0, measured (docs/ablations.md#sec-41, hole, 3 seeds x 5 trials x
    500 iterations): held-out distance 0.119 m against 0.142 m at iteration 500 (closer in 12 of
    15 trials) and about half as far at iteration 150 in all 15 (the weighted quadratic prior
    mean carries the context dependence; a more flexible residual slows the mean early); at 4.0
    the same as at 2.0, at 0.5 further (sec. 39). Cart-pole 490.1 against 493.4 (5 trials)."""
    gp_signal_std_bounds: tuple[float, float] = (0.05, 10.0)
    """ML-II bounds of s_f (units of the standardised theta); docs/algorithms.md#sec-5.7."""
    gp_noise_std_bounds: tuple[float, float] = (1e-3, 2.0)
    """ML-II bounds of sigma_n; docs/algorithms.md#sec-5.7 (keeps K_y conditioned)."""
    gp_lengthscale_start: float = 2.0
    """First-iteration lengthscales (the lower bound), then warm start;
    docs/algorithms.md#sec-5.7."""
    gp_signal_std_start: float = 1.0
    """First-iteration s_f, then warm start; docs/algorithms.md#sec-5.7."""
    gp_noise_std_start: float = 0.5
    """First-iteration sigma_n, then warm start; docs/algorithms.md#sec-5.7."""
    gp_maxiter: int = 20
    """L-BFGS-B iteration cap of ML-II per tell (warm-started); docs/algorithms.md#sec-5.7 says
    15-20."""
    gp_ftol: float = 1e-6
    """ML-II relative NLML-reduction tolerance: 1e-6 of an NLML of ~nD = 3e4 is 0.03 nats."""
    gp_subsample: int = 300
    """ML-II runs on this many points (keeping their d) when n is larger; docs/algorithms.md#sec-5.7
    (a) suggests 1000. Default (not from the paper), measured with the sparse GP on the hole task:
    on 600 points ML-II was most of the fitting step (0.215 s, 7-8 NLML evaluations of 0.02-0.03
    s), on 300 the step took 0.085 s, with the same held-out distance after 60 iterations (0.825 /
    0.896 m against 0.825 / 0.887 m, seeds 0 / 1) and cart-pole return (500.0). With the exact GP
    600 had kept the paper-scale tell under 1 s (0.8 s against 1.1-1.6 s with 1000)."""
    gp_jitter_levels: tuple[float, ...] = (1e-8, 1e-6, 1e-4)
    """Relative jitters (times s_f^2 = mean diag K_f) tried after none;
    docs/algorithms.md#sec-5.8."""
    gp_min_weight: float = 1e-12
    """Points with d = n p below this are left out (noise >= 1e12 sigma_n^2: no influence, and
    sigma_n^2 / d stays finite); docs/algorithms.md#sec-5.6 offers 1e-6 as an option."""
    gp_method: str = "sparse"
    """The policy GP fitted at the ML-II hyperparameters on all n points: "sparse", the
    inducing-point (DTC) GP on at most ``gp_inducing_points`` greedily chosen training contexts,
    O(n m^2) (docs/algorithms.md#sec-5.13); "exact", one n x n Cholesky, O(n^3) (the form of
    docs/algorithms.md#sec-5.6). Default (not from the paper), measured (docs/algorithms.md#sec-10):
    on the hole task the mean iteration took 0.28-0.33 s against 3.6 s with the exact GP (2 busy
    cores; 0.25 s at a lighter load), with the same held-out distance after 60 iterations within
    the spread of seeds, and cart-pole's final return 500.0 (2 trials) in both."""
    gp_inducing_points: int = 500
    """The most inducing points m of the sparse GP (docs/algorithms.md#sec-5.13); it costs O(n m^2)
    per tell. Default (not from the paper): the cap that ``gp_inducing_tolerance`` reaches only
    when the noise is small (measured on a hole memory: m = 256 at sigma_n = 1, 320 at 0.3, 480
    at 0.1)."""
    gp_inducing_tolerance: float = 1e-3
    """The greedy selection stops (before m reaches ``gp_inducing_points``) once every training
    context's residual prior variance s_f^2 - q_ii is at most this fraction of its noise
    variance sigma_n^2 / d_i (docs/algorithms.md#sec-5.13). Default (not from the paper),
    measured: the largest error of the sparse mean was 2-5 times this value (standardised theta
    units), that of the variance < 2e-4 relative, on hole memories."""
    gp_variance_landmarks: int = 300
    """Nystrom landmarks for the bounded predictive variance (0: exact, one triangular solve);
    300 passed the bound for >95 % of queries in measurements at n = 3000."""
    gp_variance_tolerance: float = 1e-3
    """Queries whose proven variance error bound exceeds this fraction of their variance are
    computed exactly (1e-3 of a variance is 5e-4 of a std, far below sampling noise)."""
    exploration_control: str = "entropy"
    """"entropy": the predictive covariance is scaled by kappa so that the proposals' entropy
    drops by gamma_per_dim * D nats per iteration against the previous policy's (module
    docstring); "none": the unscaled ML-II predictive covariance. Default (not from the paper),
    measured (docs/ablations.md): with "none" the exploration never shrinks (ML-II keeps
    sigma_n ~ 0.6-1.15 in standardised units); on cart-pole the final exploratory return was
    413.6 (previous defaults, 5 trials) and 500.0 with the control (2 trials)."""
    exploration_shape: str = "posterior"
    """The covariance across parameters of the search distribution, kappa sigma_*^2(c*) B with
    B = diag(s) R diag(s) (an intrinsic coregionalisation model: the GP mean is the same for
    every choice, only its predictive covariance across parameters changes):

    - "diagonal": R = I, independent GPs per standardised dimension (the form of
      docs/algorithms.md#sec-5.6);
    - "full": R the weighted correlation matrix of the residuals Y that the GP models (around
      the prior mean), so the exploration keeps the correlations of the weighted solutions,
      including those between contexts that the prior mean does not capture;
    - "posterior": R the weighted correlation matrix of the residuals around the GP's own
      posterior mean at the training contexts, the spread that the context dependence does not
      explain;
    - "local": R(c*) per query, the same correlation with the weights p_i multiplied by the
      Gaussian kernel exp(-||c* - c_i||^2 / (2 h^2)) of ``shape_bandwidth`` h on standardised
      contexts, so that the shape follows the context (``local_correlation``).

    Default (not from the paper), measured on the hole task (docs/ablations.md#sec-10, 2 trials x
    500 iterations, gamma_per_dim 0.02): held-out distance of the policy mean 0.526 m
    ("posterior"), 0.657 m ("diagonal"), 0.365 m ("full"), with exploratory collision rates
    0.18, 0.18 and 0.27; on cart-pole the final exploratory return was 500.0 in both trials
    with "posterior". "local" (docs/ablations.md#sec-11, 4 trials x 500 iterations, the defaults
    otherwise): held-out distance 0.212 m against 0.330 m for the same trials with "posterior",
    exploratory collisions 0.16 against 0.18, the same held-out collision rate (0.11 / 0.10);
    on hole_toolbox no clear gain (2 trials); not the default because it doubles the eager
    iteration (0.45-0.49 s against 0.25 s)."""
    shape_bandwidth: float = 0.25
    """h of ``exploration_shape`` "local", in standardised context units (a uniform context spans
    about 3.5). Default (not from the paper), docs/ablations.md#sec-11: 0.25 against 0.5, held-out
    distance 0.249 / 0.152 m against 0.219 / 0.371 m (2 trials x 500 iterations, hole)."""
    gp_prior_mean: str = "squares"
    """The GP's prior mean: "constant", the weighted mean theta_p (docs/algorithms.md#sec-5.6),
    "linear", a weighted least-squares fit theta ~ b + A^T c~ on which the GP models the residuals
    (and s_j is the weighted std of those residuals, so the exploration shape no longer carries the
    context dependence of theta), or "squares", the same fit on the standardised context and the
    square of each coordinate (the local fit's ``local_features`` = "squares"), so that the prior
    mean bends with the hole's geometry. Default (not from the paper), measured
    (docs/ablations.md): the GP's lengthscales sit at their lower bound (then 1 standardised unit,
    ~0.58 m of hole position) and pull the mean towards its prior, while the optimal parameters
    change strongly with the hole position. "linear" against "constant": held-out distance on the
    hole task 0.626 m at iteration 140 against 0.819 m at 150 (1 trial each), cart-pole 500.0 (2
    trials); on the quadratic task (a sinusoidal optimum) a little slower (held-out return -1.47
    against -0.81 after 15 iterations, 1 seed). "squares" against "linear"
    (docs/ablations.md#sec-15, 5 trials x 500 iterations): held-out distance 0.241 m against
    0.312 m on hole and 0.458 m against 0.523 m on hole_toolbox, held-out return -10.7 against
    -10.4 (hole) and -7.3e4 against -1.17e5 (hole_toolbox), cart-pole 499.9; the default together
    with ``epsilon_final`` 0.05 (the measured pair, see there)."""
    epsilon_final: float = 0.05
    """As ``GlobalWeightingConfig.epsilon_final`` (0: a constant bound): the global dual's KL
    bound falls from ``epsilon`` (0.5) to 0.05 over ``epsilon_decay_iterations`` (500). Default
    (not from the paper), with ``gp_prior_mean`` = "squares", measured (docs/ablations.md#sec-16,
    hole, trials 0-3 x 500 iterations, against the linear prior mean at a constant 0.5): the
    exploratory collision rate 0.029 against 0.179 and the exploratory return -3.1 against -18.2
    (it now rises above its start, -8.2), held-out collisions 0-1 % against 4-14 % and the
    held-out return -0.5 against -10.2, at a held-out distance 21 % longer (0.399 m against
    0.330 m); hole_toolbox (trial 0) 0.023 against 0.172 exploratory collisions, held-out return
    -6.2e4 against -1.2e5 at 0.607 m against 0.487 m; cart-pole 499.8 (5 trials) against
    500.0. On ``hole`` 0.075 (``EagerLearner.task_defaults``, docs/ablations.md#sec-42)."""
    gamma_per_dim: float = 0.001
    """Entropy drop per iteration of the controlled exploration, gamma = gamma_per_dim * D nats
    (0.03 for the 30-D hole task, 15 nats over 500 iterations). Default (not from the paper),
    measured (docs/ablations.md, sections 6, 10 and 39): the realised drop is gamma (0.60 of 0.6
    at 0.02 on the hole task). The exploration's entropy need not fall for the eager learner's
    exploratory collisions to fall (the shape R and the GP variance move it, and the falling
    ``epsilon_final`` widens the margin); a contraction of 0.3 nats per iteration (0.01) shrinks
    the exploration geometrically and stalls the mean at ~0.3 m. 0.001 against 0.01 (hole, 5
    trials x 500 iterations, iteration 500): held-out distance 0.108 m against 0.374 m (closer in
    every trial), held-out collisions 0.006 against 0.008, held-out return -0.62 against -0.99,
    exploratory return -4.5 against -2.9 (collisions 0.045 against 0.027); anything from 0 to
    0.003 ended about as close on 2 trials (0.09-0.15 m), 0.005 and above further.
    ``hole_toolbox`` (5 trials, the studies): 0.246 m against 0.627 m, held-out return -1.67e4
    against -6.43e4.
    Cart-pole (5 trials): final exploratory return 493.4 against 500.0 (the exploration left
    wider), held-out 500 in both."""
    gp_threads: int = 1
    """BLAS threads for ML-II on the subsample and for the sparse GP's fit and predictions;
    default 1: on the 2-core machine one NLML evaluation (n = 1000) took 0.06 s with 1 thread and
    0.25 s with 2 (other work running), the greedy inducing-point selection 0.026 s and 0.38 s."""
    gp_solve_threads: int = 2
    """BLAS threads for the exact GP's full-n factorisation and its prediction in ``ask`` (large
    BLAS-3 calls; n = 3000 Cholesky: 0.26 s on 1 thread, 0.18 s on 2; 600 predictions: 0.042 s
    on 1, 0.022 s on 2). Default 2 = this machine's cores. Every BLAS call of the learner runs
    with a fixed thread count, because the floating-point results depend on it: a run gives the
    same numbers whatever the launcher or ``jobs`` (which limit the threads of worker
    processes)."""

    def __post_init__(self) -> None:
        self._validate_global_weighting()
        for key in ("gp_lengthscale_bounds", "gp_signal_std_bounds", "gp_noise_std_bounds"):
            low, high = (float(x) for x in getattr(self, key))
            if not 0 < low <= high:
                raise ValueError(f"learner.{key} must be [low, high] with 0 < low <= high, "
                                 f"got {getattr(self, key)!r}")
        for key, bounds in (("gp_lengthscale_start", self.gp_lengthscale_bounds),
                            ("gp_signal_std_start", self.gp_signal_std_bounds),
                            ("gp_noise_std_start", self.gp_noise_std_bounds)):
            if not float(bounds[0]) <= float(getattr(self, key)) <= float(bounds[1]):
                raise ValueError(f"learner.{key} must lie in {tuple(bounds)}, "
                                 f"got {getattr(self, key)!r}")
        for key, low in (("gp_maxiter", 1), ("gp_subsample", 10), ("gp_variance_landmarks", 0),
                         ("gp_inducing_points", 1), ("gp_threads", 1), ("gp_solve_threads", 1)):
            value = getattr(self, key)
            if not (isinstance(value, int | np.integer) and value >= low):
                raise ValueError(f"learner.{key} must be an integer >= {low}, got {value!r}")
        if not all(float(x) > 0 for x in self.gp_jitter_levels):
            raise ValueError(f"learner.gp_jitter_levels must be > 0, got {self.gp_jitter_levels}")
        if self.gp_method not in ("sparse", "exact"):
            raise ValueError("learner.gp_method must be 'sparse' or 'exact', got "
                             f"{self.gp_method!r}")
        if self.gp_prior_mean not in ("constant", "linear", "squares"):
            raise ValueError("learner.gp_prior_mean must be 'constant', 'linear' or 'squares', got "
                             f"{self.gp_prior_mean!r}")
        if self.exploration_shape not in EXPLORATION_SHAPES:
            raise ValueError(f"learner.exploration_shape must be one of {EXPLORATION_SHAPES}, "
                             f"got {self.exploration_shape!r}")
        if self.exploration_control not in ("entropy", "none"):
            raise ValueError("learner.exploration_control must be 'entropy' or 'none', got "
                             f"{self.exploration_control!r}")
        check_gamma_per_dim(self.gamma_per_dim)
        for key in ("gp_ftol", "gp_variance_tolerance", "gp_min_weight",
                    "gp_inducing_tolerance"):
            if not float(getattr(self, key)) >= 0:
                raise ValueError(f"learner.{key} must be >= 0, got {getattr(self, key)!r}")
        if not float(self.gp_min_weight) < 1:  # d = n p averages 1: some point stays
            raise ValueError(f"learner.gp_min_weight must be < 1 (the weights d = n p average 1),"
                             f" got {self.gp_min_weight!r}")
        if not float(self.shape_bandwidth) > 0:
            raise ValueError(f"learner.shape_bandwidth must be > 0, got {self.shape_bandwidth!r}")


@dataclass(frozen=True)
class EagerPolicy:
    """The fitted policy: the GP on standardised contexts and the theta standardisation."""

    gp: WeightedGP | SparseGP
    context_mean: Array
    context_std: Array
    theta_mean: Array
    theta_scale: Array
    exploration_scale: float = 1.0
    """kappa, the factor of the predictive covariance (1 without exploration control)."""
    slopes: Array | None = None
    """(k, D) slopes of the weighted linear prior mean on the regression features of the
    standardised contexts (k = d_c for "linear", 2 d_c for "squares"; None: the constant prior
    mean theta_p)."""
    prior_features: str = "linear"
    """The regression features of the prior mean (``npss.fitting.local_fit.regression_features``):
    "linear" or "squares"."""
    shape: Array | None = None
    """(D, D) lower Cholesky factor of the correlation matrix R of ``exploration_shape`` "full"
    or "posterior" (None: R = I, the diagonal shape, or R(c) of ``local_shape``)."""
    local_shape: LocalShape | None = None
    """The data of R(c) for ``exploration_shape`` "local" (None otherwise)."""

    def shape_factors(self, standard_contexts: Array) -> tuple[Array | None, Array]:
        """The lower Cholesky factor of R at standardised contexts (m, d_c): one (D, D) for every
        context ("full", "posterior"), one per context (m, D, D) ("local"), or None for R = I;
        and log det R (m,)."""
        m = standard_contexts.shape[0]
        if self.local_shape is not None:
            return self.local_shape.factors(standard_contexts)
        if self.shape is None:
            return None, np.zeros(m)
        return self.shape, np.full(m, 2.0 * np.log(np.diagonal(self.shape)).sum())

    def prior_mean(self, standard_contexts: Array) -> Array:
        """The GP's prior mean at standardised contexts (m, d_c): (m, D)."""
        if self.slopes is None:
            return np.broadcast_to(self.theta_mean, (standard_contexts.shape[0],
                                                     self.theta_mean.shape[0]))
        return self.theta_mean + regression_features(
            standard_contexts, self.prior_features) @ self.slopes


def weighted_linear_fit(features: Array, thetas: Array, p: Array,
                        ridge: float = 1e-6) -> tuple[Array, Array]:
    """Weighted least squares theta ~ b + A^T x on regression features x (n, k) of the
    standardised contexts (``regression_features``) with weights p (sum 1) and a tiny ridge on
    the slopes: (intercept b (D,), slopes A (k, D))."""
    design = np.concatenate([np.ones((features.shape[0], 1)), features], axis=1)
    gram = design.T @ (p[:, None] * design)
    gram[1:, 1:] += ridge * np.eye(features.shape[1])
    beta = np.linalg.solve(gram, design.T @ (p[:, None] * thetas))
    return beta[0], beta[1:]


def correlation_factors(second: Array, jitters: tuple[float, ...] = SHAPE_JITTERS) -> Array:
    """Lower Cholesky factors L (m, D, D) of the correlation matrices of second moments (m, D, D):
    each rescaled to a unit diagonal, with the first of ``jitters`` (times I) that makes it
    positive definite if it is not already (the identity if none does); the rows of L are
    rescaled so that L L^T keeps a unit diagonal."""
    tiny = np.finfo(np.float64).tiny
    std = np.sqrt(np.maximum(np.diagonal(second, axis1=1, axis2=2), tiny))
    correlation = second / (std[:, :, None] * std[:, None, :])
    correlation = 0.5 * (correlation + np.swapaxes(correlation, 1, 2))
    result = jittered_cholesky(correlation, jitters, 1.0)
    factors = result.factors
    factors[result.failed] = np.eye(second.shape[1])  # not even the largest jitter helped
    return factors / np.sqrt(np.sum(factors**2, axis=2))[:, :, None]


def residual_correlation(standard_residuals: Array, p: Array,
                         jitters: tuple[float, ...] = SHAPE_JITTERS) -> Array:
    """Lower Cholesky factor L (D, D) of R, the weighted correlation matrix of the standardised
    residuals Y (n, D) with weights p (sum 1): R = sum_i p_i y_i y_i^T rescaled to a unit
    diagonal (``correlation_factors``)."""
    second = standard_residuals.T @ (p[:, None] * standard_residuals)
    return correlation_factors(second[None], jitters)[0]


@dataclass(frozen=True)
class LocalShape:
    """R(c) of ``exploration_shape`` "local": the kept training contexts (n, d_c, standardised),
    their weights p (n,), summing to 1, the packed products of their standardised residuals
    around the GP's posterior mean (n, D (D + 1) / 2, ``npss.numerics.packed_products``) and
    the kernel width h."""

    contexts: Array
    weights: Array
    products: Array
    bandwidth: float

    def factors(self, queries: Array) -> tuple[Array, Array]:
        """``local_correlation`` at standardised queries (m, d_c): factors (m, D, D), log det
        R (m,)."""
        return local_correlation(queries, self.contexts, self.weights, self.products,
                                 self.bandwidth)


def local_correlation(queries: Array, contexts: Array, p: Array, products: Array,
                      bandwidth: float) -> tuple[Array, Array]:
    """Per query c*_j (m, d_c): the lower Cholesky factor of R(c*_j), the correlation matrix of
    the residuals y_i (as their packed products (n, P)) with weights
    w_ji proportional to p_i exp(-||c*_j - c_i||^2 / (2 h^2)) (``correlation_factors``), and
    log det R (m,). One GEMM (m, n) x (n, P) forms every query's second moment."""
    dim = int(round((np.sqrt(8 * products.shape[1] + 1) - 1) / 2))
    log_w = np.log(np.maximum(p, TINY_WEIGHT))[None, :] - squared_distances(
        queries, contexts) / (2.0 * bandwidth**2)
    _, w, _ = normalise_log_weights(log_w)
    factors = correlation_factors(unpack_packed(w @ products, dim))
    log_det = 2.0 * np.log(np.diagonal(factors, axis1=1, axis2=2)).sum(axis=1)
    return factors, log_det


def weighted_standardisation(thetas: Array, p: Array) -> tuple[Array, Array, float]:
    """theta_p = sum p theta, s = weighted std per dimension (D,), floored at 1e-9 max(s) (or 1
    if all are 0) so Y stays finite; also returns the number of floored dimensions."""
    mean = p @ thetas
    scale = np.sqrt(p @ (thetas - mean) ** 2)
    top = float(scale.max())
    floor = 1e-9 * top if top > 0 else 1.0
    floored = scale < floor
    return mean, np.where(floored, floor, scale), float(floored.sum())


class EagerLearner(Learner):
    """Alg. 1: NP-REPS weights and a weighted GP fitted in ``tell``; ``ask`` evaluates the GP.

    Diagnostics besides the global weighting's: the GP hyperparameters in use
    (gp_lengthscale_<i>, gp_signal_std, gp_noise_std), gp_nlml (NLML of the ML-II subsample),
    gp_iters / gp_evals / gp_converged (ML-II), gp_jitter (relative jitter of the policy in use),
    gp_fallback (index into FALLBACKS), gp_points (points with d above gp_min_weight),
    gp_scale_floored (theta dimensions with a floored weighted std), gp_inducing_points and
    gp_inducing_residual (the sparse GP's m and its largest relative training residual); from
    ``ask``: the range of the predictive variances, the largest proven bound and how many were
    computed exactly.
    """

    name: ClassVar[str] = "eager"
    Config: ClassVar[type] = EagerConfig
    #: On ``hole`` the global KL bound falls to 0.075 instead of 0.05 (docs/ablations.md#sec-42).
    #: Measured, seeds 0, 1 and 2 x 5 trials x 500 iterations, against 0.05: held-out distance
    #: 0.084 / 0.086 / 0.097 m against 0.109 / 0.133 / 0.116 m (closer in all 15 trials), at the
    #: price of more collisions (exploratory 6.0 / 6.0 / 5.4 % against 4.6 / 4.5 / 3.7 %,
    #: held-out 2.8 / 3.6 / 2.2 % against 0.6 / 1.4 / 2.0 %) and a lower exploratory return
    #: (-6.0 / -6.1 / -5.4 against -4.6 / -4.5 / -3.8, still above the -8.2 start). 0.10 comes
    #: closer still (0.067 / 0.084 / 0.082 m) with more collisions (6.7-7.3 %, held-out 2.4-5.2 %)
    #: and returns of -6.7 to -7.3 (-8.0 to -8.1 over iterations 401-500, at the start). On
    #: ``hole_toolbox`` 0.075 also brings the mean closer (0.099 m against 0.14 m, seeds 0 and 1)
    #: and lowers every return, the paper's measure there, so it keeps 0.05, as cart-pole does.
    task_defaults: ClassVar[dict[str, dict[str, Any]]] = {"hole": {"epsilon_final": 0.075}}
    diagnostic_keys: ClassVar[tuple[str, ...]] = (
        GlobalWeighting.diagnostic_keys
        + ("gp_signal_std", "gp_noise_std", "gp_nlml", "gp_iters", "gp_evals", "gp_converged",
           "gp_jitter", "gp_fallback", "gp_points", "gp_scale_floored", "gp_inducing_points",
           "gp_inducing_residual")
        + ("gp_variance_min", "gp_variance_max", "gp_variance_bound_max", "gp_variance_exact")
        + ("exploration_scale", "entropy_raw_mean", "entropy_previous_mean", "generation_size")
        + ("entropy_mean", "entropy_drop_mean")
    )

    def __init__(self, task: Any, config: EagerConfig | None = None) -> None:
        super().__init__(task, config)
        dc = task.context_dim
        # the lengthscale keys depend on d_c, so the instance extends the class's fixed keys
        self.diagnostic_keys = type(self).diagnostic_keys + tuple(
            f"gp_lengthscale_{i}" for i in range(dc))
        self.weighting = GlobalWeighting(self.config, task.context_low, task.context_high,
                                         task.param_dim)
        cfg = self.config
        self.xi: Array = pack(np.full(dc, float(cfg.gp_lengthscale_start)),
                              float(cfg.gp_signal_std_start), float(cfg.gp_noise_std_start))
        self.bounds = np.log(np.array([tuple(cfg.gp_lengthscale_bounds)] * dc
                                      + [tuple(cfg.gp_signal_std_bounds),
                                         tuple(cfg.gp_noise_std_bounds)], dtype=np.float64))
        self.policy: EagerPolicy | None = None
        self.generations = GenerationTracker()
        self.reference_contexts = task.sample_contexts(
            REFERENCE_CONTEXTS, np.random.default_rng(REFERENCE_SEED))

    def _tell(self, samples: Samples, timer: Timer) -> dict[str, float]:
        with timer("t_weighting"):
            p, diagnostics = self.weighting(samples.contexts, samples.returns)
        with timer("t_fitting"), blas_threads(self._solve_threads):
            diagnostics.update(self._fit(samples, p))
        return diagnostics

    @property
    def _solve_threads(self) -> int:
        """BLAS threads of the policy GP's fit and prediction (``gp_threads`` for the sparse GP,
        ``gp_solve_threads`` for the exact one)."""
        cfg = self.config
        return cfg.gp_threads if cfg.gp_method == "sparse" else cfg.gp_solve_threads

    def _fit_gp(self, xi: Array, inputs: Array, targets: Array, weights: Array,
                jitters: tuple[float, ...]) -> WeightedGP | SparseGP | None:
        """The policy GP of ``gp_method`` at xi on all kept points; None if it cannot be
        factorised at any jitter level."""
        cfg = self.config
        if cfg.gp_method == "sparse":
            return fit_sparse_gp(xi, inputs, targets, weights, jitters, cfg.gp_inducing_points,
                                 cfg.gp_inducing_tolerance)
        return fit_gp(xi, inputs, targets, weights, jitters, cfg.gp_variance_landmarks,
                      cfg.gp_variance_tolerance)

    def _fit(self, samples: Samples, p: Array) -> dict[str, float]:
        """The policy-fitting step (docs/algorithms.md#sec-5.6 to 5.8); returns the GP
        diagnostics."""
        cfg = self.config
        newest = self.generations.update(samples)
        weights = p.shape[0] * p
        keep = weights > cfg.gp_min_weight
        contexts, mean_c, std_c = standardise_contexts(samples.contexts)
        slopes = None
        prior_features = "squares" if cfg.gp_prior_mean == "squares" else "linear"
        if cfg.gp_prior_mean != "constant":
            features = regression_features(contexts, prior_features)
            intercept, slopes = weighted_linear_fit(features, samples.thetas, p)
            residuals = samples.thetas - intercept - features @ slopes
            _, theta_scale, floored = weighted_standardisation(residuals, p)
            theta_mean = intercept
        else:
            theta_mean, theta_scale, floored = weighted_standardisation(samples.thetas, p)
            residuals = samples.thetas - theta_mean
        inputs, w = contexts[keep], weights[keep]
        targets = residuals[keep] / theta_scale
        jitters = (0.0, *(float(x) for x in cfg.gp_jitter_levels))
        sub = subsample_indices(w, cfg.gp_subsample)
        with blas_threads(cfg.gp_threads):
            result = fit_hyperparameters(self.xi, inputs[sub], targets[sub], w[sub],
                                         self.bounds, cfg.gp_maxiter, jitters, cfg.gp_ftol)
        fallback, xi = 0, result.xi
        gp = self._fit_gp(xi, inputs, targets, w, jitters)
        if gp is None:
            fallback, xi = 1, self.xi
            gp = self._fit_gp(xi, inputs, targets, w, jitters)
        if gp is None:
            fallback = 2 if self.policy is not None else 3
        else:
            self.xi = xi.copy()
            shape, local = self._shape(residuals / theta_scale, p, keep, inputs,
                                       targets - gp.training_mean)
            self.policy = EagerPolicy(gp, mean_c, std_c, theta_mean, theta_scale,
                                      slopes=slopes, prior_features=prior_features,
                                      shape=shape, local_shape=local)
        control = self._control(samples, newest, theta_scale) if gp is not None else {}
        in_use = self.policy.gp.jitter if self.policy is not None else 0.0
        sparse = self.policy.gp if self.policy is not None and isinstance(
            self.policy.gp, SparseGP) else None
        ell, s_f, s_n = unpack(self.xi)
        return {
            "gp_signal_std": s_f, "gp_noise_std": s_n, "gp_nlml": result.value,
            "gp_iters": float(result.iterations), "gp_evals": float(result.evaluations),
            "gp_converged": float(result.converged),
            "gp_jitter": in_use,
            "gp_fallback": float(fallback), "gp_points": float(keep.sum()),
            "gp_scale_floored": floored,
            "gp_inducing_points": float(sparse.size) if sparse is not None else 0.0,
            "gp_inducing_residual": sparse.residual_max if sparse is not None else 0.0,
            **{f"gp_lengthscale_{i}": float(v) for i, v in enumerate(ell)},
            **control,
        }

    def _shape(self, standard_residuals: Array, p: Array, keep: np.ndarray, inputs: Array,
               posterior_residuals: Array) -> tuple[Array | None, LocalShape | None]:
        """R for ``exploration_shape``, as (the factor of one R, the data of R(c)): from the
        standardised residuals around the prior mean (n, D) ("full"), from the kept points'
        (``inputs``, their standardised contexts) residuals around the GP's posterior mean, one R
        ("posterior") or one per context ("local"); (None, None) for "diagonal"."""
        shape = self.config.exploration_shape
        if shape == "full":
            return residual_correlation(standard_residuals, p), None
        kept = p[keep] / p[keep].sum()
        if shape == "posterior":
            return residual_correlation(posterior_residuals, kept), None
        if shape == "local":
            return None, LocalShape(inputs, kept, packed_products(posterior_residuals),
                                    float(self.config.shape_bandwidth))
        return None, None

    def _control(self, samples: Samples, newest: int, theta_scale: Array) -> dict[str, float]:
        """Set kappa of the new policy from the ``newest`` rows of the memory (module
        docstring); returns its diagnostics."""
        policy = self.policy
        dim = theta_scale.shape[0]
        constant = 0.5 * dim * np.log(2.0 * np.pi * np.e)
        sign, log_dets = np.linalg.slogdet(samples.covariances[-newest:])
        previous = float(np.mean(constant + 0.5 * log_dets[sign > 0])) if np.any(sign > 0) \
            else float("nan")
        contexts = (self.reference_contexts - policy.context_mean) / policy.context_std
        _, variance, _ = policy.gp.predict(contexts)
        _, log_det_r = policy.shape_factors(contexts)
        raw = float(np.mean(constant + np.sum(np.log(theta_scale)) + 0.5 * log_det_r
                            + 0.5 * dim * np.log(variance)))
        gamma = float(self.config.gamma_per_dim) * dim
        kappa = 1.0
        if self.config.exploration_control == "entropy" and np.isfinite(previous):
            kappa = float(np.exp(2.0 * (previous - gamma - raw) / dim))
        self.policy = replace(policy, exploration_scale=kappa)
        return {"exploration_scale": kappa, "entropy_raw_mean": raw,
                "entropy_previous_mean": previous, "generation_size": float(newest),
                "entropy_drop_mean": previous - (raw + 0.5 * dim * np.log(kappa))}

    def _ask(
        self, contexts: Array, rng: np.random.Generator, timer: Timer
    ) -> tuple[Array, Array, dict[str, float]]:
        policy = self.policy
        if policy is None:  # no GP could be fitted yet: the initial distribution (fallback 3)
            means, covariances, _ = self._ask_prior(contexts)
            return means, covariances, dict.fromkeys(
                ("gp_variance_min", "gp_variance_max", "gp_variance_bound_max",
                 "gp_variance_exact", "entropy_mean"), 0.0)
        queries = (contexts - policy.context_mean) / policy.context_std
        with blas_threads(self._solve_threads):
            mean_y, variance, bound = policy.gp.predict(queries)
        means = policy.prior_mean(queries) + policy.theta_scale * mean_y
        q, d = means.shape
        scales = policy.exploration_scale * variance  # (Q,): kappa sigma_*^2(c*)
        factors, log_det_r = policy.shape_factors(queries)
        if factors is None:
            covariances = np.zeros((q, d, d))
            diag = np.arange(d)
            covariances[:, diag, diag] = scales[:, None] * policy.theta_scale**2
        else:
            root = policy.theta_scale[:, None] * factors  # diag(s) L, (D, D) or per query
            covariances = scales[:, None, None] * (root @ np.swapaxes(root, -1, -2))
        entropy = (0.5 * d * np.log(2.0 * np.pi * np.e * scales) + np.sum(np.log(
            policy.theta_scale)) + 0.5 * log_det_r)
        return means, covariances, {
            "entropy_mean": float(entropy.mean()),
            "gp_variance_min": float(variance.min()), "gp_variance_max": float(variance.max()),
            "gp_variance_bound_max": float(bound.max()),
            "gp_variance_exact": 0.0 if isinstance(policy.gp, SparseGP) else float(
                np.sum(bound == 0)),
        }

    def state_dict(self) -> dict[str, Any]:
        """Warm starts: the global weighting's state and the GP hyperparameters xi."""
        return {**self.weighting.prefixed_state(), "gp_xi": self.xi.tolist(),
                **self.generations.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        self.weighting.load_prefixed_state(state)
        self.xi = np.asarray(state["gp_xi"], dtype=np.float64)
        self.generations.load_state_dict(state)
