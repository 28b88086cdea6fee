"""A loop at one point as python-control systems (the optional extra
``rtobjax[control]``), to use python-control's own tools on it: Bode,
Nyquist, root locus, ``stability_margins``, ``feedback``."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from rtobjax.errors import InputError
from rtobjax.loops import Loop, get_loop
from rtobjax.loops.base import closed_loop
from rtobjax.reports.point import broken_loop

__all__ = ["ControlSystems", "to_control"]

MISSING = "python-control is not installed: pip install 'rtobjax[control]'"


class ControlSystems(NamedTuple):
    """``T``: the closed loop, input ``tau_cmd`` [N m], one output per signal
    of the loop (:attr:`~rtobjax.loops.Loop.signals`: plant outputs, then
    controller outputs; ``T[output, "tau_cmd"]`` one channel), states named
    as the loop's. ``L``: the force loop broken at the loop's gain, with the
    same states; input ``gain_out`` (what the gain block emits) and output
    ``gain_return`` (minus what returns to it), so that the unity negative
    feedback of ``L`` is the closed loop (``control.feedback(L)`` has the
    state matrix of ``T``) and ``1 + L`` is the return difference whose
    margins the ``frequency`` group reports."""

    T: Any
    L: Any


def to_control(loop: Loop | str, params) -> ControlSystems:
    """:class:`ControlSystems` of ``loop`` at one point ``params`` (its
    parameter NamedTuple with scalar fields, e.g. ``loop.params("soft",
    K_p=400)``). ``L(s) = -K v^T (sI - A_0)^-1 u`` with ``A(K) = A_0 + K u
    v^T`` (``K`` the gain field; ``dA/dK`` has rank one in every loop whose
    ``max_stable_K_p`` is defined, and a loop where it does not is refused)."""
    try:
        import control
    except ImportError:
        raise ImportError(MISSING) from None
    loop = get_loop(loop)
    loop.validate(params)
    if any(np.ndim(v) for v in params):
        raise InputError("to_control: one point only (every field a scalar)")
    cl = closed_loop(loop, params)
    A, b, C, d = (np.asarray(x, dtype=float) for x in cl)
    states = list(loop.states)
    T = control.ss(
        A, b[:, None], C, d[:, None], inputs=["tau_cmd"], outputs=list(loop.signals), states=states, name=loop.name
    )
    try:
        A0, u, v = broken_loop(loop, params)
    except ValueError as e:
        raise InputError(f"{e}, so the loop cannot be broken at it") from None
    L = control.ss(
        A0,
        u[:, None],
        -float(getattr(params, loop.gain)) * v[None, :],
        np.zeros((1, 1)),
        inputs=["gain_out"],
        outputs=["gain_return"],
        states=states,
        name=f"{loop.name}_L",
    )
    return ControlSystems(T, L)
