"""Discrete dynamic movement primitive (DMP) of the hole-reaching controller
(docs/tasks.md#sec-2.4).

The DMP of mp_pytorch 0.1.3 as configured by fancy-gym's ``fancy_DMP/HoleReacher-v0``, per joint:

    phase      x_i = exp(-alpha_phase * t_i / tau),   t_i = i * dt
    basis      psi_k(x) = exp(-h_k (x - c_k)^2 / 2),  normalised: psibar_k = psi_k / sum_m psi_m
    forcing    f_i = x_i * sum_k psibar_k(x_i) W_k            (no (g - y_0) amplitude scaling)
    Euler      a_i = alpha_z (beta_z (g - y_i) - z_i) + f_i,  beta_z = alpha_z / 4
               z_{i+1} = z_i + ds a_i,  y_{i+1} = y_i + ds z_{i+1},  ds = dt / tau
    velocity   v_i = z_i / tau

The centres c_k are the phases of the times linspace(0, tau, N); the widths are
h_k = bandwidth_factor / (c_{k+1} - c_k)^2 with h_{N-1} = h_{N-2}.

The recursion is linear in (W, g, y_0, z_0) with coefficients that do not depend on the joint or
the episode. :func:`response_matrices` therefore integrates it once for unit inputs; the velocities
of any batch are then one matrix product (docs/tasks.md#sec-2.10). This module imports only numpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def phases(times: Array, tau: float, alpha_phase: float) -> Array:
    """Exponentially decaying phase x(t) = exp(-alpha_phase t / tau), same shape as times."""
    return np.exp(-alpha_phase * np.asarray(times, dtype=np.float64) / tau)


def basis_centres(num_basis: int, alpha_phase: float) -> Array:
    """Centres (N,) in phase: the phases of the N equally spaced times in [0, tau]."""
    return np.exp(-alpha_phase * np.linspace(0.0, 1.0, num_basis))


def basis_widths(centres: Array, bandwidth_factor: float) -> Array:
    """Widths (N,) h_k = bandwidth_factor / (c_{k+1} - c_k)^2, the last one repeated."""
    h = bandwidth_factor / np.diff(centres) ** 2
    return np.append(h, h[-1])


def forcing_features(x: Array, centres: Array, widths: Array) -> Array:
    """Features (T, N) x_i * psibar_k(x_i) of the forcing term for phases x (T,)."""
    psi = np.exp(-0.5 * widths * (x[:, None] - centres) ** 2)
    return x[:, None] * psi / psi.sum(axis=1, keepdims=True)


def integrate(
    weights: Array,
    goals: Array,
    y0: Array,
    z0: Array,
    features: Array,
    alpha_z: float,
    ds: float,
) -> tuple[Array, Array]:
    """Symplectic Euler of the DMP; returns positions y_1..y_T and scaled velocities z_1..z_T.

    Parameters
    ----------
    weights : (..., N) effective forcing weights W (already scaled).
    goals : (...) effective goals g.
    y0, z0 : (...) initial position and initial z = tau * velocity.
    features : (T, N) forcing features, row i used at step i (see :func:`forcing_features`).
    alpha_z : spring constant; beta_z = alpha_z / 4 (critical damping).
    ds : phase-time step dt / tau.

    Returns
    -------
    ys, zs : (..., T) each.
    """
    forcing = np.asarray(weights, dtype=np.float64) @ features.T
    beta_z = alpha_z / 4.0
    y = np.array(y0, dtype=np.float64)
    z = np.array(z0, dtype=np.float64)
    ys = np.empty(forcing.shape)
    zs = np.empty(forcing.shape)
    # The recursion is sequential in time; callers batch over everything else.
    for i in range(forcing.shape[-1]):
        a = alpha_z * (beta_z * (goals - y) - z) + forcing[..., i]
        z = z + ds * a
        y = y + ds * z
        ys[..., i] = y
        zs[..., i] = z
    return ys, zs


def response_matrices(features: Array, alpha_z: float, ds: float) -> tuple[Array, Array]:
    """Linear maps of the inputs to z_1..z_T: ``zs = inputs @ A.T + [y0, z0] @ B.T``.

    inputs = [W_1..W_N, g] (..., N+1). Returns A (T, N+1) and B (T, 2), obtained by integrating
    the recursion once for each unit input (exact superposition up to rounding).
    """
    n = features.shape[1]
    eye = np.eye(n + 3)
    _, zs = integrate(eye[:, :n], eye[:, n], eye[:, n + 1], eye[:, n + 2], features, alpha_z, ds)
    return zs[: n + 1].T.copy(), zs[n + 1 :].T.copy()
