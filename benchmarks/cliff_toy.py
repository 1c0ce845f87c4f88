"""A one-dimensional model of the hole-reaching collision cliff (docs/ablations.md#sec-14).

theta ~ N(m, s^2); the return is -theta^2 for theta >= 0 and -100 for theta < 0, so the optimum,
theta = 0, lies on the edge of the cliff, as the hole floor's centre lies on the collision
boundary. Each iteration draws ``N`` samples, weights them as REPS does (standardised returns,
w proportional to exp(R / eta), eta from KL(w || uniform) = epsilon by root finding), and fits
the weighted mean and std; the std falls by at most ``gamma`` nats per iteration (the entropy
bound, which binds in the learners on hole reaching); epsilon may fall geometrically over the run
to ``epsilon_end`` (the global dual's ``learner.epsilon_final`` schedule, ``scheduled_epsilon``).
Variant ``smooth``: each sample's return is replaced by its expected return under the exploration
around it, N(theta_i, s^2), estimated by kernel regression on the batch (a risk-aware return: it
sees that a sample next to the cliff has colliding neighbours).

Printed per variant and seed: the mean's margin in units of the exploration (m / s) and the
share of colliding samples (theta < 0, mean of 11 iterations) at iterations 50, 150 and 499, and
the first iteration at which m < 0.01.

    python benchmarks/cliff_toy.py            # ~1 min
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq
from scipy.special import logsumexp

from npss.weighting.global_weighting import scheduled_epsilon

N, START_MEAN, START_STD, CLIFF = 600, 2.0, 0.5, -100.0
ITERATIONS, REPORT_AT = 500, (50, 150, 499)


def reps_weights(returns: np.ndarray, epsilon: float) -> np.ndarray:
    """Normalised REPS weights of standardised returns with KL(w || uniform) = epsilon (the
    greediest weights, on the best sample(s), if even eta -> 0 stays below epsilon)."""
    standard = (returns - returns.mean()) / max(returns.std(), np.finfo(float).tiny)

    def log_weights(eta: float) -> np.ndarray:
        scaled = standard / eta
        return scaled - logsumexp(scaled)

    def excess_kl(eta: float) -> float:
        log_w = log_weights(eta)
        return float(np.exp(log_w) @ (log_w + np.log(returns.size))) - epsilon

    low = 1e-4
    eta = low if excess_kl(low) < 0 else brentq(excess_kl, low, 1e6)
    return np.exp(log_weights(eta))


def smoothed(thetas: np.ndarray, returns: np.ndarray, std: float) -> np.ndarray:
    """E[R] under N(theta_i, std^2) for every sample, by Gaussian-kernel regression on the batch."""
    kernel = np.exp(-0.5 * ((thetas[:, None] - thetas[None, :]) / std) ** 2)
    return kernel @ returns / kernel.sum(axis=1)


def run(epsilon: float, gamma: float, smooth: bool, seed: int,
        epsilon_end: float | None = None) -> np.ndarray:
    """(ITERATIONS, 3): the mean, the std and the colliding share of each iteration's samples;
    epsilon falls geometrically from ``epsilon`` to ``epsilon_end`` (None: constant)."""
    end = epsilon if epsilon_end is None else epsilon_end
    rng = np.random.default_rng(seed)
    mean, std = START_MEAN, START_STD
    history = np.empty((ITERATIONS, 3))
    for iteration in range(ITERATIONS):
        thetas = mean + std * rng.normal(size=N)
        returns = np.where(thetas >= 0, -thetas**2, CLIFF)
        history[iteration] = mean, std, np.mean(thetas < 0)
        if smooth:
            returns = smoothed(thetas, returns, std)
        weights = reps_weights(returns, scheduled_epsilon(epsilon, end, ITERATIONS - 1, iteration))
        mean = float(weights @ thetas)
        std = max(float(np.sqrt(weights @ (thetas - mean) ** 2)), std * np.exp(-gamma))
    return history


def main() -> None:
    variants = [(0.5, None, gamma, smooth) for gamma in (0.003, 0.01, 0.04)
                for smooth in (False, True)]
    variants += [(0.2, None, 0.003, False), (2.0, None, 0.003, False),
                 (0.5, 0.05, 0.003, False), (0.5, 0.05, 0.01, False)]
    print("epsilon (-> end) gamma smooth seed | m/s, collided at "
          + ", ".join(map(str, REPORT_AT)) + " | first iteration with m < 0.01")
    for epsilon, end, gamma, smooth in variants:
        for seed in (0, 1):
            history = run(epsilon, gamma, smooth, seed, end)
            cells = []
            for i in REPORT_AT:
                collided = history[max(i - 10, 0):i + 1, 2].mean()
                cells.append(f"{history[i, 0] / history[i, 1]:5.2f} {collided:5.3f}")
            reached = np.flatnonzero(np.abs(history[:, 0]) < 0.01)
            first = str(reached[0]) if reached.size else "-"
            label = f"{epsilon:.1f}" + (f" -> {end:.2f}" if end is not None else "")
            print(f"{label:>15s} {gamma:5.3f} {str(smooth):6s} {seed:4d} | "
                  + " | ".join(cells) + f" | {first}")


if __name__ == "__main__":
    main()
