"""The paper's loop, ``rigid``: a rigid motor with ideal velocity and current,
a DOB and an RTOB (the paper's Fig. 3; ``../shared/notes/closed-loop-model.md``).

Plant (states ``theta, omega``; input the current ``i`` [A])::

    theta' = omega
    omega' = (K_t i - B omega - K_env theta) / J
    outputs: theta, omega, tau_env = K_env theta + B omega

Controller (states ``x_d, x_r``; inputs ``omega, tau_cmd``)::

    tau_dis_hat = x_d - J_n g_d omega        tau_ext_hat = x_r - J_n g_r omega
    i    = (J_n/K_tn) K_p (tau_cmd - tau_ext_hat) + tau_dis_hat / K_tn
    x_d' = -g_d x_d + g_d (K_tn i + J_n g_d omega)               (DOB, eq. 1)
    x_r' = -g_r x_r + g_r (K_tn i + J_n g_r omega - B_n omega)    (RTOB)

Its fast paths (closed-form quartic, :mod:`rtobjax.loops.rigid.stability`)
replace the generic degree-n numerics; ``tests/test_loops.py`` checks that
both agree.
"""

from __future__ import annotations

import jax.numpy as jnp

from rtobjax.loops.base import Field, Loop, preset_mapping
from rtobjax.loops.rigid.model import char_poly, env_numerator, numerator
from rtobjax.loops.rigid.params import FIELD_SPECS, PRESETS, Params

__all__ = ["RIGID", "dob_rtob_controller"]


def _plant(p):
    z = jnp.zeros_like(p.J * p.K_env * p.B * p.K_t)
    one = 1.0 + z
    A = jnp.stack([jnp.stack([z, one]), jnp.stack([-p.K_env / p.J, -p.B / p.J])])
    B = jnp.stack([z, p.K_t / p.J])
    C = jnp.stack([jnp.stack([one, z]), jnp.stack([z, one]), jnp.stack([p.K_env + z, p.B + z])])
    return A, B, C


def dob_rtob_controller(p):
    """The paper's DOB + RTOB + force law as a controller (inputs: the measured
    velocity and ``tau_cmd``; outputs: ``i``, ``tau_ext_hat``, ``tau_dis_hat``);
    reads ``J_n, K_tn, K_p, g_d, g_r, B_n`` of ``p``, so any loop with those
    fields and a velocity measurement can use it."""
    # i = k_d x_d + k_r x_r + k_w omega + k_c tau_cmd (the control law with the
    # estimates substituted); the DOB's x_d terms cancel symbolically
    J_n, K_tn, K_p, g_d, g_r = p.J_n, p.K_tn, p.K_p, p.g_d, p.g_r
    z = jnp.zeros_like(J_n * K_tn * K_p * g_d * g_r * p.B_n)
    k_c = J_n * K_p / K_tn
    k_w = J_n * (J_n * K_p * g_r - g_d) / K_tn
    A = jnp.stack([jnp.stack([z, -g_d * J_n * K_p]), jnp.stack([g_r + z, -g_r * (1.0 + J_n * K_p)])])
    B = jnp.stack(
        [
            jnp.stack([g_d * J_n * J_n * K_p * g_r, g_d * J_n * K_p]),
            jnp.stack([g_r * (J_n * (J_n * K_p * g_r - g_d) + J_n * g_r - p.B_n), g_r * J_n * K_p]),
        ]
    )
    C = jnp.stack(
        [
            jnp.stack([1.0 / K_tn + z, -k_c]),  # i
            jnp.stack([z, 1.0 + z]),  # tau_ext_hat
            jnp.stack([1.0 + z, z]),  # tau_dis_hat
        ]
    )
    D = jnp.stack([jnp.stack([k_w, k_c]), jnp.stack([-J_n * g_r + z, z]), jnp.stack([-J_n * g_d + z, z])])
    return A, B, C, D


def _char_poly(p):
    return jnp.stack(list(char_poly(p)))


def _numerators(p):
    """Rows ``(tau_ext_hat, tau_env)`` of the outputs' transfer numerators over
    :func:`_char_poly` (closed form; ``model.numerator``, ``model.env_numerator``)."""
    z = jnp.zeros_like(p.K_p * p.J_n * p.g_r)
    return jnp.stack([jnp.stack([z, *numerator(p)]), jnp.stack([z, *env_numerator(p)])])


def _analyze_point(p):
    from rtobjax.loops.rigid.stability import analyze_point

    return analyze_point(p)


def _routh_point(p):
    from rtobjax.loops.rigid.stability import routh_point

    return routh_point(p)


RIGID = Loop(
    name="rigid",
    description="the paper's loop: rigid motor, ideal velocity and current loop, DOB + RTOB, no delay",
    fields=tuple(Field(*spec) for spec in FIELD_SPECS),
    states=("theta", "omega", "x_d", "x_r"),
    plant=_plant,
    plant_outputs=("theta", "omega", "tau_env"),
    measurements=("omega",),
    controller=dob_rtob_controller,
    controller_outputs=("i", "tau_ext_hat", "tau_dis_hat"),
    presets=preset_mapping(PRESETS),
    gain="K_p",
    equations=__doc__.split("\n\n", 1)[1].split("Its fast paths")[0],
    references="Sariyildiz & Ohnishi, stability of RTOB-based force control (the paper in shared/paper)",
    char_poly=_char_poly,
    fast=(("analyze_point", _analyze_point), ("routh_point", _routh_point), ("numerators", _numerators)),
    params_type=Params,
)
