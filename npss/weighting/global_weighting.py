"""The global weighting step of the eager and hybrid learners (paper Alg. 1 and 3, weighting step)
and of C-REPS.

"Optimize the dual function g for eta and alpha; compute the global sample weights d^k."
docs/algorithms.md#sec-5.2 to 5.5 and 5.10, in its recommended form:

1. returns standardised over the memory (all-equal returns: p = 1/n and a flag,
   docs/algorithms.md#sec-9 item 13);
2. features phi(c): whitened Nystrom features of an RBF kernel on standardised contexts c~ with the
   RKHS penalty lambda_V ||v||^2 / 2 (``features="nystrom"``, NP-REPS), or the C-REPS features
   linear / quadratic in the box-normalised context c^ (``"linear"``, ``"quadratic"``);
3. (l_V, lambda_V) chosen every ``cv_every`` calls by a ``cv_folds``-fold held-out dual over the
   grid on at most ``cv_subsample`` rows, else kept from the last selection;
4. the global dual (the v.phi_hat term included) by L-BFGS-B with a warm-started eta; returns
   p (n,) summing to 1. Mean-1 weights n p, if wanted, are the caller's business.

Implementation choices (defaults, not from the paper): Nystrom landmarks are the evenly strided
memory subset (deterministic; ``tell`` has no rng); held-out folds are interleaved (index mod
folds), so each fold mixes all iterations of the FIFO memory; the landmarks of a CV run come from
the whole (sub)set it scores (contexts only, no returns), so held-out rows are mapped by the same
Nystrom map; the dual is preconditioned by rescaling each feature by sqrt(Var(phi_k) / eta +
lambda_k), an exact change of variables that cut L-BFGS-B iterations 5-10x in measurements; and the
dual runs with ``dual_threads`` BLAS threads because its matrix-vector products are too small for
threading.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
from scipy.special import logsumexp

from npss.kernels import nystrom, strided_landmarks
from npss.numerics import blas_threads
from npss.preprocessing import (
    RETURN_TRANSFORMS,
    box_normalise,
    linear_features,
    quadratic_features,
    standardise_contexts,
    standardise_returns,
)
from npss.samples import Array
from npss.weighting.dual import DualSolution, solve_dual

FEATURES = ("nystrom", "linear", "quadratic")


#: The prefix of the global weighting's keys in a learner's checkpoint state.
STATE_PREFIX = "global_"


@dataclass(frozen=True)
class GlobalWeightingConfig:
    """Hyperparameters of the global dual (docs/algorithms.md#sec-10). Every value is a default (not
    from the paper) unless stated. Subclasses with their own ``__post_init__`` call
    ``self._validate_global_weighting()``."""

    epsilon: float = 0.5
    """KL bound of the global dual; default 0.5 (docs/algorithms.md#sec-5.5; sweep 0.25, 0.5, 1).
    With ``epsilon_final`` > 0 it is the bound of the first weighting step only."""
    epsilon_final: float = 0.0
    """The KL bound after ``epsilon_decay_iterations`` weighting steps: the bound falls
    geometrically from ``epsilon`` to it and then stays (``scheduled_epsilon``); 0 keeps
    ``epsilon`` constant, as in the paper. Default (not from the paper): 0. A falling bound
    makes the weights less greedy as the search narrows, which widens the margin between the
    mean and the collision boundary in units of the exploration (docs/ablations.md#sec-16)."""
    epsilon_decay_iterations: int = 500
    """The weighting steps over which the bound falls from ``epsilon`` to ``epsilon_final``;
    default 500, the length of the paper's hole schedules."""
    features: str = "nystrom"
    """Context features: "nystrom" (NP-REPS kernel baseline), "linear" or "quadratic" (C-REPS)."""
    nystrom_size: int = 500
    """Nystrom landmarks m = min(n, nystrom_size); default 500 (matched the exact dual, l_V >=
    1)."""
    nystrom_jitter: float = 1e-8
    """Jitter added to K_mm (times the kernel variance 1); default from
    docs/algorithms.md#sec-5.4."""
    nystrom_eigen_cut: float = 1e-10
    """Eigenvalues of K_mm below this times the largest are dropped; default from
    docs/algorithms.md#sec-5.4."""
    nystrom_pivot_tol: float = 1e-6
    """Keep only the landmarks a greedy pivoted Cholesky of K_mm picks before every landmark's
    residual variance is <= this (kernel variance 1), then decompose their block
    (``npss.kernels.pivoted_landmarks``); 0 keeps all ``nystrom_size`` landmarks and decomposes
    K_mm (500 x 500). Default 1e-6 (not from the paper; docs/algorithms.md#sec-5.4): on a hole
    memory (n = 3000, l_V = 2) it keeps 129 of the 188 eigen-directions, the global weights move
    by < 2e-6 of the largest (hybrid 4e-7, eager 1.6e-6), and ``tell`` takes 0.019 s against
    0.045 s (hybrid) and 0.044 s against 0.072 s (eager), the eigendecomposition of K_mm and
    the 3000 x 500 features having been 60 % of it. The 5-trial studies moved within the spread
    of the same code's runs (hybrid on hole 0.0144 m against 0.0139 m, cart-pole 489.3 against
    492.6; docs/algorithms.md#sec-5.4)."""
    v_lengthscale: float = 1.0
    """l_V in standardised context units, used until (and if no) CV selects one; default 1.0."""
    v_penalty: float = 1e-3
    """lambda_V, the RKHS penalty, used until (and if no) CV selects one; default 1e-3."""
    v_lengthscale_grid: tuple[float, ...] = (0.5, 1.0, 2.0)
    """Held-out grid of l_V; default from docs/algorithms.md#sec-5.5."""
    v_penalty_grid: tuple[float, ...] = (1e-2, 1e-3, 1e-4)
    """Held-out grid of lambda_V; default from docs/algorithms.md#sec-5.5 (1e-1 and 0 degrade the
    weights)."""
    cv_every: int = 25
    """Run the held-out selection on calls 0, k, 2k, ...; 0 never (fallback values). Default 25
    (not from the paper), measured (docs/algorithms.md#sec-5.5): at 10 the selection took 13 %
    of a hybrid and 23 % of an eager hole iteration (``benchmarks/speed.py``), at 25 about 5 %
    and 9 %. On the hole task (2 trials x 150 iterations) the hybrid picked l_V = 2, lambda_V =
    0.01 at every selection and every non-timing column was identical at 10 and 25; the eager
    learner's held-out distance was 0.646 m at both (collided 0.228 and 0.223); cart-pole hybrid
    (2 trials) ended at 488.1 and 486.7 (rounding-level changes move it by about 5)."""
    cv_folds: int = 5
    """Number of held-out folds; default 5."""
    cv_subsample: int = 1000
    """The held-out selection uses an evenly strided subset of at most this many memory rows (0:
    all); default 1000. At n = 3000 the full selection (3 lengthscales x 5 folds x 3 penalties =
    45 duals) took 4-5 s, a third of a 500-iteration hole trial; the subset keeps every
    iteration of the FIFO memory and cuts it about 3x. The final dual always uses all rows."""
    cv_nystrom_size: int = 200
    """Nystrom landmarks of the held-out selection's feature maps, min(rows, cv_nystrom_size);
    default 200 (the final dual keeps ``nystrom_size``). The cost of a selection dual is
    proportional to the feature rank (500 at l_V <= 1 with 500 landmarks), and fewer features
    also condition the duals better (docs/algorithms.md#sec-5.5)."""
    cv_gtol: float = 1e-4
    """L-BFGS-B projected-gradient tolerance of the held-out selection's duals; default 1e-4. A
    held-out score only has to rank the grid, not match features to 1e-6: on a hole-task memory
    (n = 3000) the scores of the pairs that can win moved by < 2e-4 (the selected pair was
    unchanged) while the selection took half the time (docs/algorithms.md#sec-5.5)."""
    cv_maxiter: int = 50
    """L-BFGS-B iteration cap of the held-out selection's duals; default 50. The duals that hit
    it are the weakly penalised short-lengthscale ones, whose held-out scores are 2-3x worse
    than the best pair's and are never selected (docs/algorithms.md#sec-5.5)."""
    cv_race_margin: float = 0.05
    """Racing: after ``cv_race_folds`` folds, a pair whose running mean held-out dual exceeds the
    best running mean by more than this (in units of the standardised returns) is not scored on
    the remaining folds; 0 switches racing off. Default 0.05: the pairs within reach of the best
    differed by < 0.01 on hole-task memories, the discarded ones by 0.1-1.4
    (docs/algorithms.md#sec-5.5)."""
    cv_race_folds: int = 2
    """Folds every pair is scored on before racing may discard it; default 2."""
    feature_penalty: float = 0.0
    """lambda ||v||^2 / 2 for the linear / quadratic features; default 0 (plain C-REPS dual)."""
    eta_start: float = 1.0
    """eta of the first dual, then warm-started; default 1 (O(1) on standardised returns)."""
    eta_bounds: tuple[float, float] = (1e-6, 1e6)
    """L-BFGS-B bounds on eta; default [1e-6, 1e6] (hitting one signals collapse)."""
    dual_maxiter: int = 200
    """L-BFGS-B iteration cap; default 200 (the preconditioned dual needs 15-100). It binds
    when the KL bound cannot be met, e.g. late in cart-pole when ~90 % of the returns tie at
    500: eta then runs towards 0 and the solver would crawl for thousands of iterations (4.8 s
    per held-out selection at n = 300 with a cap of 1000); the run goes on, flagged in
    dual_converged = 0 and kl_ok = 0."""
    dual_gtol: float = 1e-6
    """L-BFGS-B projected-gradient tolerance, i.e. the feature-matching accuracy; default 1e-6."""
    dual_ftol: float = 1e-12
    """L-BFGS-B relative reduction tolerance; default 1e-12 (the gradient test decides)."""
    kl_tolerance: float = 0.1
    """Post-solve check |KL - epsilon| <= kl_tolerance epsilon; 0.1 is sparisi/mips' tolKL."""
    ess_factor: float = 10.0
    """Post-solve check ESS >= ess_factor * D (when D is known); default 10
    (docs/algorithms.md#sec-3.8)."""
    return_transform: str = "none"
    """Monotone transform of the returns before they are standardised for the dual: "none",
    "rank" or "clip" (``npss.preprocessing.transform_returns``). Default (not from the paper):
    see docs/ablations.md for the measured effect of the hole task's -100 collision cliff."""
    dual_threads: int = 1
    """BLAS threads of the whole weighting step (features, held-out selection, duals); default 1
    (2 threads made each dual step ~5x slower here). Fixed, not inherited, because floating-point
    results depend on the thread count: a run must give the same numbers under any launcher."""

    def __post_init__(self) -> None:
        self._validate_global_weighting()

    def _validate_global_weighting(self) -> None:
        def bad(key: str, rule: str) -> ValueError:
            return ValueError(f"learner.{key} must be {rule}, got {getattr(self, key)!r}")

        if self.features not in FEATURES:
            raise bad("features", f"one of {FEATURES}")
        if self.return_transform not in RETURN_TRANSFORMS:
            raise bad("return_transform", f"one of {RETURN_TRANSFORMS}")
        for key in ("epsilon", "v_lengthscale", "eta_start", "dual_gtol", "cv_gtol",
                    "kl_tolerance"):
            if not float(getattr(self, key)) > 0:
                raise bad(key, "> 0")
        check_epsilon_final(self.epsilon_final)
        for key in ("v_penalty", "feature_penalty", "cv_race_margin", "nystrom_jitter",
                    "nystrom_eigen_cut", "nystrom_pivot_tol", "dual_ftol", "ess_factor"):
            if not float(getattr(self, key)) >= 0:
                raise bad(key, ">= 0")
        for key, low in (("nystrom_size", 1), ("cv_every", 0), ("cv_folds", 2), ("cv_subsample", 0),
                         ("cv_maxiter", 1), ("cv_nystrom_size", 1), ("cv_race_folds", 1),
                         ("dual_maxiter", 1), ("dual_threads", 1),
                         ("epsilon_decay_iterations", 1)):
            value = getattr(self, key)
            if not (isinstance(value, int | np.integer) and value >= low):
                raise bad(key, f"an integer >= {low}")
        for key, rule in (("v_lengthscale_grid", lambda x: x > 0),
                          ("v_penalty_grid", lambda x: x >= 0)):
            grid = tuple(getattr(self, key))
            if len(grid) == 0 or not all(rule(float(x)) for x in grid):
                raise bad(key, "a non-empty list of positive values" if "length" in key
                          else "a non-empty list of values >= 0")
        low, high = (float(x) for x in self.eta_bounds)
        if not 0 < low < high:
            raise bad("eta_bounds", "[low, high] with 0 < low < high")


def check_epsilon_final(value: float) -> None:
    """The check of ``learner.epsilon_final`` that the global and the local bound's schedules
    (``scheduled_epsilon``) share."""
    if not 0.0 <= float(value) < np.inf:
        raise ValueError("learner.epsilon_final must be >= 0 and finite (0: a constant "
                         f"epsilon), got {value!r}")


def scheduled_epsilon(epsilon: float, final: float, iterations: int, step: int) -> float:
    """The KL bound of weighting step ``step`` (0 for the first): ``epsilon`` (final / epsilon)
    ** min(step / iterations, 1), a geometric fall from ``epsilon`` to ``final`` over
    ``iterations`` steps; ``epsilon`` at every step when ``final`` is 0."""
    if final <= 0:
        return float(epsilon)
    return float(epsilon * (final / epsilon) ** min(step / iterations, 1.0))


def heldout_dual(solution: DualSolution, returns: Array, features: Array, epsilon: float) -> float:
    """g_val = eta eps + phi_bar_val.v + eta logmeanexp((R_val - Phi_val v) / eta), no penalty."""
    eta, v = solution.eta, solution.v
    z = (returns - features @ v) / eta
    lme = logsumexp(z) - np.log(z.shape[0])
    return float(eta * epsilon + features.mean(axis=0) @ v + eta * lme)


class GlobalWeighting:
    """The global weighting step: ``p, diagnostics = weighting(contexts, returns)``.

    Deterministic given its inputs and state; the state (warm-start eta, the selected l_V and
    lambda_V, the call counter) is in ``state_dict``. ``param_dim`` (D), if given, enables the
    ESS >= ess_factor * D check; without it ``ess_ok`` is reported as 1.0.
    """

    diagnostic_keys: ClassVar[tuple[str, ...]] = (
        "eta", "kl", "ess", "dual_iters", "dual_converged", "kl_ok", "eta_at_bound", "ess_ok",
        "feature_rank", "v_lengthscale", "v_penalty", "cv_ran", "cv_score", "epsilon",
        "degenerate_returns", "uniform_fallback",
    )

    def __init__(
        self, config: Any, context_low: Array, context_high: Array, param_dim: int | None = None
    ) -> None:
        self.config = config
        self.context_low = np.asarray(context_low, dtype=np.float64)
        self.context_high = np.asarray(context_high, dtype=np.float64)
        if self.context_low.shape != self.context_high.shape or self.context_low.ndim != 1:
            raise ValueError("context_low and context_high must be 1-D of equal length")
        if not np.all(self.context_high > self.context_low):
            raise ValueError("context_high must exceed context_low in every dimension")
        self.param_dim = param_dim
        self.eta = float(config.eta_start)
        self.v_lengthscale = float(config.v_lengthscale)
        self.v_penalty = float(config.v_penalty)
        self.iteration = 0
        self.epsilon = float(config.epsilon)
        """The KL bound of the current weighting step (``scheduled_epsilon``)."""

    # -- features -------------------------------------------------------------------------------
    def features(
        self, contexts: Array, lengthscale: float | None = None, landmarks: int | None = None
    ) -> Array:
        """phi(c) (n, k) of the configured kind; Nystrom at ``lengthscale`` (default: selected)
        with ``landmarks`` strided landmarks (default: ``nystrom_size``)."""
        cfg = self.config
        if cfg.features == "nystrom":
            standard, _, _ = standardise_contexts(contexts)
            size = cfg.nystrom_size if landmarks is None else int(landmarks)
            landmarks = standard[strided_landmarks(standard.shape[0], size)]
            ell = self.v_lengthscale if lengthscale is None else lengthscale
            nmap = nystrom(landmarks, ell, 1.0, cfg.nystrom_jitter, cfg.nystrom_eigen_cut,
                           cfg.nystrom_pivot_tol)
            return nmap.features(standard)
        normalised = box_normalise(contexts, self.context_low, self.context_high)
        if cfg.features == "linear":
            return linear_features(normalised)
        return quadratic_features(normalised)

    # -- the dual -------------------------------------------------------------------------------
    def solve(
        self, returns: Array, features: Array, penalty: float, eta0: float,
        v0: Array | None = None, gtol: float | None = None, maxiter: int | None = None,
    ) -> DualSolution:
        """The preconditioned global dual; the solution's v is in the units of ``features``.
        ``gtol`` and ``maxiter`` default to ``dual_gtol`` and ``dual_maxiter``."""
        cfg = self.config
        scale = np.sqrt(features.var(axis=0) / eta0 + penalty)
        scale = np.where(scale > 0, scale, 1.0)
        with blas_threads(cfg.dual_threads):
            sol = solve_dual(
                returns, features / scale, self.epsilon, penalty=penalty / scale**2, eta0=eta0,
                v0=None if v0 is None else v0 * scale, eta_bounds=tuple(cfg.eta_bounds),
                maxiter=cfg.dual_maxiter if maxiter is None else int(maxiter),
                gtol=cfg.dual_gtol if gtol is None else float(gtol), ftol=cfg.dual_ftol,
                kl_tolerance=cfg.kl_tolerance,
            )
        return replace(sol, v=sol.v / scale)

    def select(self, contexts: Array, returns: Array) -> tuple[float, float, float]:
        """Held-out choice of (l_V, lambda_V) minimising the mean held-out dual
        (docs/algorithms.md#sec-5.5); returns (l_V, lambda_V, score), the fallback values and inf
        if no pair scored.

        Per lengthscale and fold the penalties are a warm-started path from strong to weak. The
        duals are solved to ``cv_gtol`` / ``cv_maxiter``, and after ``cv_race_folds`` folds the
        pairs whose running mean is worse than the best running mean by more than
        ``cv_race_margin`` are dropped (racing); a dropped pair scores inf."""
        cfg = self.config
        n = returns.shape[0]
        if 0 < cfg.cv_subsample < n:
            rows = strided_landmarks(n, cfg.cv_subsample)
            contexts, returns = contexts[rows], returns[rows]
        folds = np.arange(returns.shape[0]) % cfg.cv_folds
        penalties = sorted((float(x) for x in cfg.v_penalty_grid), reverse=True)
        lengthscales = [float(x) for x in cfg.v_lengthscale_grid]
        maps = [self.features(contexts, ell, cfg.cv_nystrom_size) for ell in lengthscales]
        scores = np.zeros((len(lengthscales), len(penalties)))
        alive = np.ones(scores.shape, dtype=bool)
        starts: dict[tuple[int, int], tuple[float, Array]] = {}
        for fold in range(cfg.cv_folds):
            train, held = folds != fold, folds == fold
            for i, phi in enumerate(maps):
                eta, v = self.eta, None
                for j, penalty in enumerate(penalties):  # a warm-started path, strong to weak
                    if not alive[i, j:].any():
                        break
                    eta, v = starts.get((i, j), (eta, v))
                    sol = self.solve(returns[train], phi[train], penalty, eta, v,
                                     gtol=cfg.cv_gtol, maxiter=cfg.cv_maxiter)
                    eta, v = sol.eta, sol.v
                    starts[i, j] = (eta, v)
                    scores[i, j] += heldout_dual(sol, returns[held], phi[held], self.epsilon)
            scores[~np.isfinite(scores)] = np.inf
            if cfg.cv_race_margin > 0 and fold + 1 >= cfg.cv_race_folds:
                mean = scores / (fold + 1)
                alive &= mean <= np.min(np.where(alive, mean, np.inf)) + cfg.cv_race_margin
        final = np.where(alive, scores / cfg.cv_folds, np.inf)
        if not np.isfinite(final).any():
            return float(cfg.v_lengthscale), float(cfg.v_penalty), np.inf
        i, j = np.unravel_index(int(np.argmin(final)), final.shape)
        return lengthscales[i], penalties[j], float(final[i, j])

    # -- the weighting step ---------------------------------------------------------------------
    def __call__(self, contexts: Array, returns: Array) -> tuple[Array, dict[str, float]]:
        """Global weights p (n,) summing to 1 and the diagnostics (``diagnostic_keys``), computed
        with ``dual_threads`` BLAS threads whatever the caller's setting, so that the weights do
        not depend on the launcher or on ``jobs``."""
        with blas_threads(self.config.dual_threads):
            return self._weights(contexts, returns)

    def _weights(self, contexts: Array, returns: Array) -> tuple[Array, dict[str, float]]:
        cfg = self.config
        contexts = np.asarray(contexts, dtype=np.float64)
        returns = np.asarray(returns, dtype=np.float64)
        n = returns.shape[0]
        if contexts.ndim != 2 or contexts.shape != (n, self.context_low.shape[0]) or n < 2:
            raise ValueError(
                f"GlobalWeighting needs contexts (n, {self.context_low.shape[0]}) and returns "
                f"(n,) with n >= 2, got {contexts.shape} and {returns.shape}"
            )
        if not (np.all(np.isfinite(contexts)) and np.all(np.isfinite(returns))):
            raise ValueError("GlobalWeighting: contexts and returns must be finite")
        standard, degenerate = standardise_returns(returns, cfg.return_transform)
        self.epsilon = scheduled_epsilon(cfg.epsilon, cfg.epsilon_final,
                                         cfg.epsilon_decay_iterations, self.iteration)
        nystrom_features = cfg.features == "nystrom"
        run_cv = (nystrom_features and not degenerate and cfg.cv_every > 0
                  and self.iteration % cfg.cv_every == 0 and n >= 2 * cfg.cv_folds)
        diagnostics = dict.fromkeys(self.diagnostic_keys, 0.0)
        if run_cv:
            ell, penalty, score = self.select(contexts, standard)
            if np.isfinite(score):
                self.v_lengthscale, self.v_penalty = ell, penalty
            diagnostics.update(cv_ran=1.0, cv_score=score)
        self.iteration += 1
        penalty = self.v_penalty if nystrom_features else float(cfg.feature_penalty)
        diagnostics.update(
            v_lengthscale=self.v_lengthscale if nystrom_features else 0.0,
            v_penalty=penalty, eta=self.eta, ess=float(n), epsilon=self.epsilon,
            degenerate_returns=float(degenerate), ess_ok=1.0,
        )
        uniform = np.full(n, 1.0 / n)
        if degenerate:
            return uniform, diagnostics
        phi = self.features(contexts)
        sol = self.solve(standard, phi, penalty, self.eta)
        if not (np.all(np.isfinite(sol.weights)) and np.isfinite(sol.eta)):
            diagnostics.update(uniform_fallback=1.0, feature_rank=float(phi.shape[1]))
            return uniform, diagnostics
        self.eta = sol.eta
        min_ess = 0.0 if self.param_dim is None else cfg.ess_factor * self.param_dim
        diagnostics.update(
            eta=sol.eta, kl=sol.kl, ess=sol.ess, dual_iters=float(sol.iterations),
            dual_converged=float(sol.converged), kl_ok=float(sol.kl_ok),
            eta_at_bound=float(sol.eta_at_bound), ess_ok=float(sol.ess >= min_ess),
            feature_rank=float(phi.shape[1]),
        )
        return sol.weights, diagnostics

    # -- checkpointing --------------------------------------------------------------------------
    def state_dict(self) -> dict[str, float]:
        """Warm-start eta, the selected l_V and lambda_V, and the call counter."""
        return {"eta": self.eta, "v_lengthscale": self.v_lengthscale,
                "v_penalty": self.v_penalty, "iteration": float(self.iteration)}

    def prefixed_state(self) -> dict[str, float]:
        """``state_dict`` with keys ``global_<key>``, as a learner's checkpoint holds them next to
        its own keys."""
        return {f"{STATE_PREFIX}{k}": v for k, v in self.state_dict().items()}

    def load_prefixed_state(self, state: dict[str, Any]) -> None:
        """Restore the ``global_<key>`` entries of a learner's checkpoint state."""
        self.load_state_dict({k.removeprefix(STATE_PREFIX): v for k, v in state.items()
                              if k.startswith(STATE_PREFIX)})

    def load_state_dict(self, state: dict[str, float]) -> None:
        """Restore what ``state_dict`` returned."""
        self.eta = float(state["eta"])
        self.v_lengthscale = float(state["v_lengthscale"])
        self.v_penalty = float(state["v_penalty"])
        self.iteration = int(state["iteration"])
