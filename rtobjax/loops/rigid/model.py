"""The closed loop of the paper (Fig. 3) in state-space and polynomial form.

The paper's loop is written with the observers' low-pass filter states
``x_d, x_r`` [N m], ``tau_dis_hat = x_d - J_n g_d omega`` and ``tau_ext_hat
= x_r - J_n g_r omega``::

    theta' = omega
    omega' = (K_t i - B omega - K_env theta) / J
    x_d'   = -g_d x_d + g_d (K_tn i + J_n g_d omega)                 (paper eq. 1)
    x_r'   = -g_r x_r + g_r (K_tn i + J_n g_r omega - B_n omega)      (RTOB)
    i      = (J_n/K_tn) K_p (tau_cmd - tau_ext_hat) + tau_dis_hat / K_tn

(the realisation of :data:`rtobjax.loops.RIGID`'s controller, which needs
them: a proper controller cannot differentiate omega). :func:`state_space`
takes the estimates themselves as states, ``x = (theta, omega, tau_dis_hat,
tau_ext_hat)``, where the closed loop supplies ``omega'``::

    tau_dis_hat' = g_d (K_tn i - J_n omega' - tau_dis_hat)
    tau_ext_hat' = g_r (K_tn i - J_n omega' - B_n omega - tau_ext_hat)

The two are similar (``x_d = tau_dis_hat + J_n g_d omega``, ...) but not
equally conditioned: at large ``g_r J_n K_p`` the filter states carry
``J_n g_r omega`` terms that cancel to the estimate, their matrix has
entries ~1e13 for eigenvalues ~1e5, and its exponential's condition number
reaches ~1e10 (issue 15), while the estimates' realisation keeps it ~1e2.

Input ``tau_cmd`` [N m], output ``tau_ext_hat`` [N m].

With ``kappa = K_t/K_tn``, ``dJ = J - kappa J_n`` and ``dB = B - kappa B_n`` the
characteristic polynomial (``J det(sI - A)``) is ``D0(s) + N(s)`` where

    D0(s) = J s^4 + (B + J g_r + kappa J_n g_d) s^3
            + (B g_r + kappa J_n g_d g_r + K_env) s^2 + K_env g_r s
    N(s)  = K_p J_n g_r (s + g_d) (dJ s^2 + dB s + K_env)

and ``N(s)`` is also the numerator of ``tau_ext_hat / tau_cmd``. In the paper's
case (``J_n = J``, ``K_tn = K_t``, ``B_n = 0``) these are exactly the paper's
eq. (4) coefficients; ``tests/test_model.py`` re-derives both with sympy.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from rtobjax.loops.rigid.params import Params

__all__ = ["CharPoly", "char_poly", "char_poly_kp", "char_poly_scaled", "numerator", "env_numerator", "state_space"]


class CharPoly(NamedTuple):
    """Quartic ``a4 s^4 + a3 s^3 + a2 s^2 + a1 s + a0`` (``J det(sI - A)``).

    Each coefficient has the parameters' broadcast shape. Names follow the
    paper's eq. (4): ``a4 = A``, ``a3 = B'``, ``a2 = C``, ``a1 = D``, ``a0 = E``.
    """

    a4: jnp.ndarray
    a3: jnp.ndarray
    a2: jnp.ndarray
    a1: jnp.ndarray
    a0: jnp.ndarray


def mismatch(p: Params):
    kappa = p.K_t / p.K_tn
    return kappa, p.J - kappa * p.J_n, p.B - kappa * p.B_n


def char_poly_kp(p: Params) -> tuple[CharPoly, CharPoly]:
    """The coefficients split as ``a_k = p_k + K_p q_k`` (they are affine in K_p).

    Returns ``(P, Q)``; ``P`` is the loop without force feedback (``D0``),
    ``Q`` is ``N(s) / K_p``. Used for the exact ``max_stable_K_p``.
    """
    kappa, dJ, dB = mismatch(p)
    zero = jnp.zeros_like(p.J * p.g_r)
    P = CharPoly(
        a4=p.J + zero,
        a3=p.B + p.J * p.g_r + kappa * p.J_n * p.g_d,
        a2=p.B * p.g_r + kappa * p.J_n * p.g_d * p.g_r + p.K_env,
        a1=p.K_env * p.g_r + zero,
        a0=zero,
    )
    w = p.J_n * p.g_r
    Q = CharPoly(
        a4=zero,
        a3=w * dJ,
        a2=w * (dB + p.g_d * dJ),
        a1=w * (p.g_d * dB + p.K_env),
        a0=w * p.g_d * p.K_env,
    )
    return P, Q


def char_poly(p: Params) -> CharPoly:
    """Closed-loop characteristic polynomial; the paper's eq. (4)/(5) denominator."""
    P, Q = char_poly_kp(p)
    return CharPoly(*(pk + p.K_p * qk for pk, qk in zip(P, Q)))


def char_poly_scaled(p: Params) -> CharPoly:
    """``K_tn`` times :func:`char_poly`, written without a division.

    ``kappa K_tn = K_t``, so every coefficient is a sum of products of the
    parameters; its roots (and with ``K_tn > 0`` its Routh-Hurwitz verdict)
    are those of :func:`char_poly`. It feeds the verdict-only fast path
    (:func:`rtobjax.routh_stable`), where a division per point would cost a
    large share of the time.
    With nominal equal to actual (``J_n = J``, ``K_tn = K_t``, ``B_n = B``)
    the mismatch terms ``J K_tn - K_t J_n`` are exactly 0 as in
    :func:`char_poly`."""
    Kt, Ktn = p.K_t, p.K_tn
    dJ = p.J * Ktn - Kt * p.J_n  # K_tn dJ
    dB = p.B * Ktn - Kt * p.B_n  # K_tn dB
    w = p.J_n * p.g_r * p.K_p
    return CharPoly(
        a4=p.J * Ktn + jnp.zeros_like(w),
        a3=(p.B + p.J * p.g_r) * Ktn + Kt * p.J_n * p.g_d + w * dJ,
        a2=(p.B * p.g_r + p.K_env) * Ktn + Kt * p.J_n * p.g_d * p.g_r + w * (dB + p.g_d * dJ),
        a1=p.K_env * p.g_r * Ktn + w * (p.g_d * dB + p.K_env * Ktn),
        a0=w * p.g_d * p.K_env * Ktn,
    )


def numerator(p: Params) -> tuple[jnp.ndarray, ...]:
    """Numerator ``(n3, n2, n1, n0)`` of ``tau_ext_hat / tau_cmd`` (same scaling
    as :func:`char_poly`). In the paper's case ``n3 = 0`` and ``(n2, n1, n0)``
    are eq. (4)'s ``(a, b, c)``."""
    _, Q = char_poly_kp(p)
    return tuple(p.K_p * q for q in Q[1:])


def env_numerator(p: Params) -> tuple[jnp.ndarray, ...]:
    """Numerator ``(e3, e2, e1, e0)`` of ``tau_env / tau_cmd`` (same scaling as
    :func:`char_poly`): ``kappa K_p J_n (B s + K_env)(s + g_d)(s + g_r)``.

    ``theta / tau_cmd = kappa K_p J_n (s + g_d)(s + g_r) / char_poly`` (the
    adjugate of the state matrix, ``tests/test_model.py`` re-derives it with
    sympy) and ``tau_env = K_env theta + B omega``. Every coefficient is a sum
    of positive products: no cancellation, whatever the realisation's
    conditioning."""
    kappa = p.K_t / p.K_tn
    w = kappa * p.K_p * p.J_n
    s1, s0 = p.g_d + p.g_r, p.g_d * p.g_r
    return (w * p.B, w * (p.B * s1 + p.K_env), w * (p.B * s0 + p.K_env * s1), w * p.K_env * s0)


def state_space(p: Params):
    """``(A, b, c, d)`` of the loop at one point (scalar fields), in the states
    ``(theta, omega, tau_dis_hat, tau_ext_hat)`` (module docstring).

    ``A``: (4, 4), ``b``: (4,), ``c``: (4,), ``d``: scalar, with
    ``x' = A x + b tau_cmd`` and ``tau_ext_hat = c . x = x[3]``. Use
    ``jax.vmap`` for a batch.
    """
    # With v = K_tn i = J_n K_p (tau_cmd - tau_ext_hat) + tau_dis_hat, the
    # observers' input is K_tn i - J_n omega' = (dJ / J) v + (J_n / J) (B omega
    # + K_env theta): the difference K_tn i - J_n omega' is formed
    # symbolically, through dJ = J - kappa J_n, which is exactly 0 when the
    # nominal model is exact. Each entry is tests/test_model.py's sympy
    # transform of the filter-state Jacobian.
    J, J_n, g_d, g_r, K_p = p.J, p.J_n, p.g_d, p.g_r, p.K_p
    z = jnp.zeros_like(J * J_n * p.K_t * p.K_tn * p.B * p.B_n * p.K_env * g_d * g_r * K_p)
    kap, dJ, _ = mismatch(p)
    r = dJ / J
    n = J_n / J
    k = J_n * K_p
    A = jnp.stack(
        [
            jnp.stack([z, 1.0 + z, z, z]),
            jnp.stack([-p.K_env / J, -p.B / J, kap / J, -kap * k / J]),
            jnp.stack([g_d * n * p.K_env, g_d * n * p.B, -g_d * kap * n, -g_d * r * k]),
            jnp.stack([g_r * n * p.K_env, g_r * (J_n * p.B - J * p.B_n) / J, g_r * r, -g_r * (1.0 + r * k)]),
        ]
    )
    b = jnp.stack([z, kap * k / J, g_d * r * k, g_r * r * k])
    c = jnp.stack([z, z, z, 1.0 + z])
    return A, b, c, z
