"""The ``Loop`` seam: a force-control loop as a value every layer reads.

A loop is a continuous **plant** (actuator command in; measurements and
forces out) and a **controller** (observers and control law: measurements
and the force command ``tau_cmd`` in; actuator command and estimates out),
both linear and given per point as state-space matrices. :func:`closed_loop`
interconnects them; every algorithm (Routh-Hurwitz, poles, gain limits,
simulation, the sampled-data loop) takes any loop through it, the way
python-control's ``LTI`` algorithms take any system.

Plant, at one point ``p`` (scalar fields)::

    x_p' = A_p x_p + B_p u          A_p (n_p, n_p), B_p (n_p,)
    y_p  = C_p x_p                  C_p (len(plant_outputs), n_p)   (strictly proper)

Controller, input ``v = (y_p[measurements]..., tau_cmd)``::

    x_c' = A_c x_c + B_c v          A_c (n_c, n_c), B_c (n_c, m + 1)
    w    = C_c x_c + D_c v          C_c (len(controller_outputs), n_c), D_c (.., m + 1)

``w[0]`` is the actuator command ``u`` (a current [A] in every built-in
loop); the other rows are named estimates (``tau_ext_hat``, ...). The
controller's own use of ``u`` (the observers see the current reference) is
substituted inside its matrices.

A loop is frozen and hashable (it is a static argument of jitted code);
its functions must be pure jnp, written for one point.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections import namedtuple
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rtobjax.errors import InputError

__all__ = ["Field", "Loop", "ClosedLoop", "Structure", "closed_loop", "structure", "BOUNDS"]

#: allowed field bounds and their test
BOUNDS: dict[str, Callable[[Any], Any]] = {
    "positive": lambda v: v > 0,
    "nonnegative": lambda v: v >= 0,
    "real": lambda v: v == v,
}


@dataclass(frozen=True)
class Field:
    """One parameter of a loop.

    ``unit`` is UDUNITS-parseable (``kg m2``, ``rad s-1``, ``1``); ``default``
    is a float or ``None`` when ``follows`` names the field whose value it
    takes point by point (``J_n`` follows ``J``), or a sum of fields
    (``"J_m + J_l"``); ``bound`` is one of :data:`BOUNDS`."""

    name: str
    unit: str
    default: float | None
    bound: str
    meaning: str
    follows: str | None = None

    def __post_init__(self):
        if self.bound not in BOUNDS:
            raise ValueError(f"field {self.name}: bound must be one of {', '.join(BOUNDS)}, got {self.bound!r}")
        if (self.default is None) == (self.follows is None):
            raise ValueError(f"field {self.name}: give exactly one of default and follows")

    @property
    def leaders(self) -> tuple[str, ...]:
        """The fields a following default is the sum of (empty if fixed)."""
        return tuple(x.strip() for x in self.follows.split("+")) if self.follows else ()


class ClosedLoop(NamedTuple):
    """The interconnected loop at one point: ``x' = A x + b tau_cmd``,
    ``signals = C x + d tau_cmd``.

    ``A`` (n, n), ``b`` (n,), ``C`` (k, n), ``d`` (k,), rows of ``C`` named
    by :attr:`Loop.signals` (plant outputs, then controller outputs)."""

    A: jnp.ndarray
    b: jnp.ndarray
    C: jnp.ndarray
    d: jnp.ndarray


#: Units of the signal names the built-in loops use (UDUNITS spelling).
SIGNAL_UNITS = {
    "tau_cmd": "N m",
    "tau_env": "N m",
    "tau_ext_hat": "N m",
    "tau_dis_hat": "N m",
    "theta": "rad",
    "th_m": "rad",
    "th_l": "rad",
    "omega": "rad s-1",
    "omega_hat": "rad s-1",
    "w_m": "rad s-1",
    "w_l": "rad s-1",
    "i": "A",
    "i_ref": "A",
}


@dataclass(frozen=True)
class Loop:
    """A force-control loop (see the module docstring).

    ``fields``: its parameters; ``presets``: name -> field overrides;
    ``plant(p) -> (A_p, B_p, C_p)`` and ``controller(p) -> (A_c, B_c, C_c,
    D_c)`` per point; ``outputs``: the force signals of interest, the first
    being the one the controller regulates (``tau_ext_hat``) and the second
    the force the environment receives (``tau_env``); ``gain``: the field
    that ``max_stable_K_p`` varies (its coefficients must be affine in it);
    ``char_poly``: optional closed-form characteristic polynomial ``p ->
    (n+1,)`` descending (any positive multiple of ``det(sI - A)``);
    ``fast``: optional loop-specific kernels (``{"analyze_point": fn, ...}``)
    that replace the generic ones and must agree with them (tested); with a
    ``char_poly``, ``"numerators": p -> (len(outputs), n+1)`` gives the
    outputs' transfer numerators over ``char_poly(p)`` in closed form
    (instead of a Hessenberg reduction of the state space per output).
    """

    name: str
    description: str
    fields: tuple[Field, ...]
    states: tuple[str, ...]
    plant: Callable
    plant_outputs: tuple[str, ...]
    measurements: tuple[str, ...]
    controller: Callable
    controller_outputs: tuple[str, ...]
    outputs: tuple[str, ...] = ("tau_ext_hat", "tau_env")
    presets: tuple[tuple[str, tuple[tuple[str, float], ...]], ...] = ()
    gain: str = "K_p"
    equations: str = ""
    references: str = ""
    char_poly: Callable | None = None
    fast: tuple[tuple[str, Callable], ...] = ()
    #: ``(signal, UDUNITS unit)`` pairs for signals not in :data:`SIGNAL_UNITS`
    signal_units: tuple[tuple[str, str], ...] = ()
    #: the NamedTuple of the parameters (built from ``fields`` if not given)
    params_type: Any = None
    source: str = field(default="", compare=False)

    def __post_init__(self):
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError(f"loop {self.name}: a field is listed twice")
        for f in self.fields:
            for lead in f.leaders:
                if lead not in names or self.field(lead).follows is not None:
                    raise ValueError(f"loop {self.name}: field {f.name} follows {lead!r}, not a field with a default")
        if self.gain not in names:
            raise ValueError(f"loop {self.name}: gain field {self.gain!r} is not a field")
        for m in self.measurements:
            if m not in self.plant_outputs:
                raise ValueError(f"loop {self.name}: measurement {m!r} is not a plant output")
        for o in self.outputs:
            if o not in self.signals:
                raise ValueError(f"loop {self.name}: output {o!r} is neither a plant nor a controller output")
        for pname, over in self.presets:
            for k, _ in over:
                if k not in names:
                    raise ValueError(f"loop {self.name}: preset {pname} sets unknown field {k}")
        if self.params_type is None:
            object.__setattr__(self, "params_type", namedtuple(f"{_camel(self.name)}Params", names))
        if tuple(self.params_type._fields) != tuple(names):
            raise ValueError(f"loop {self.name}: params_type fields differ from the loop's fields")

    # --- fields -------------------------------------------------------------
    @property
    def field_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def units(self) -> dict[str, str]:
        return {f.name: f.unit for f in self.fields}

    @property
    def signals(self) -> tuple[str, ...]:
        return tuple(self.plant_outputs) + tuple(self.controller_outputs)

    def signal_unit(self, name: str) -> str:
        """UDUNITS unit of a signal (or of ``tau_cmd``): the loop's own
        :attr:`signal_units`, else :data:`SIGNAL_UNITS`; ``""`` if neither
        knows it."""
        return dict(self.signal_units).get(name, SIGNAL_UNITS.get(name, ""))

    @property
    def preset_table(self) -> dict[str, dict[str, float]]:
        return {k: dict(v) for k, v in self.presets}

    def defaults(self) -> dict[str, float]:
        """Fixed defaults (fields that follow another are absent)."""
        return {f.name: float(f.default) for f in self.fields if f.follows is None}

    def params(self, preset: str | None = None, **values):
        """Parameters of this loop: defaults, then ``preset``, then ``values``;
        a following field not given takes its leader's value."""
        unknown = [k for k in values if k not in self.field_names]
        if unknown:
            raise InputError(f"loop {self.name}: unknown field {unknown[0]!r} (fields: {', '.join(self.field_names)})")
        kw: dict[str, Any] = self.defaults()
        if preset is not None:
            table = self.preset_table
            if preset not in table:
                raise InputError(f"loop {self.name}: unknown preset {preset!r} (expected one of {', '.join(table)})")
            kw.update(table[preset])
        kw.update(values)
        for f in self.fields:
            if f.follows is not None and kw.get(f.name) is None:
                lead = [kw[x] for x in f.leaders]
                kw[f.name] = lead[0] if len(lead) == 1 else sum(lead[1:], lead[0])
        return self.params_type(*(kw[n] for n in self.field_names))

    def valid(self, p):
        """Per-point validity of the field values (bool, broadcast shape): finite
        and within each field's bound. Traced-friendly."""
        ok = jnp.array(True)
        for f in self.fields:
            v = getattr(p, f.name)
            ok = ok & jnp.isfinite(v) & BOUNDS[f.bound](v)
        return ok

    def validate(self, p) -> None:
        """Raise :class:`InputError` naming the first bad field of concrete values."""
        try:
            np.broadcast_shapes(*(np.shape(v) for v in p))
        except ValueError as e:
            raise InputError(f"loop {self.name}: parameter shapes do not broadcast: {e}") from None
        for f in self.fields:
            arr = np.asarray(getattr(p, f.name), dtype=float)
            if not np.all(np.isfinite(arr)):
                raise InputError(f"parameter {f.name}: must be finite")
            if not np.all(BOUNDS[f.bound](arr)):
                raise InputError(f"parameter {f.name}: must be {f.bound}")

    def fast_path(self, name: str):
        return dict(self.fast).get(name)

    # --- structure ----------------------------------------------------------
    @property
    def n_states(self) -> int:
        return len(self.states)

    def describe(self) -> str:
        """Name, fields with units and defaults, presets and equations, as text."""
        lines = [f"{self.name}: {self.description}", "fields:"]
        for f in self.fields:
            d = f"follows {f.follows}" if f.follows else f"default {f.default:g}"
            lines.append(f"  {f.name} [{f.unit}] ({f.bound}, {d}): {f.meaning}")
        if self.presets:
            lines.append(
                "presets: " + "; ".join(f"{k} ({', '.join(f'{a}={b:g}' for a, b in v)})" for k, v in self.presets)
            )
        lines.append(f"states: {', '.join(self.states)}; outputs: {', '.join(self.outputs)}; gain: {self.gain}")
        if self.equations:
            lines.append("equations:")
            lines.extend("  " + ln for ln in self.equations.strip().splitlines())
        return "\n".join(lines)

    @property
    def sha256(self) -> str:
        return hashlib.sha256((self.describe() + "\n" + self.source).encode()).hexdigest()


def _camel(name: str) -> str:
    return "".join(part.capitalize() for part in name.replace("-", "_").split("_")) or "Loop"


def _stack(rows):
    return jnp.stack([jnp.stack(list(r)) for r in rows])


def closed_loop(loop: Loop, p) -> ClosedLoop:
    """Interconnect ``loop``'s plant and controller at one point (scalar
    fields) -> :class:`ClosedLoop` over the states ``(x_p, x_c)`` (the order
    of :attr:`Loop.states`). Pure jnp; vmap it for a batch.

    With ``u = C_c[0] x_c + D_c[0] v`` and ``v = (C_m x_p, tau_cmd)``::

        A = [[A_p + B_p D_c[0,:m] C_m,  B_p C_c[0]],
             [B_c[:, :m] C_m,           A_c       ]]
        b = [B_p D_c[0, m];  B_c[:, m]]
    """
    Ap, Bp, Cp = (jnp.asarray(x) for x in loop.plant(p))
    Ac, Bc, Cc, Dc = (jnp.asarray(x) for x in loop.controller(p))
    idx = [loop.plant_outputs.index(m) for m in loop.measurements]
    Cm = Cp[jnp.asarray(idx)]
    m = len(idx)
    n_p, n_c = Ap.shape[0], Ac.shape[0]
    Dm, Dr = Dc[:, :m], Dc[:, m]
    # products as broadcast sums, not matrix products: under vmap those become
    # batched dots, which XLA's CPU backend runs far slower than elementwise code
    # (and the sums over the m measurements unrolled: a sum over an axis of
    # m elements per point is a slow reduction there too)
    DmCm = functools.reduce(jnp.add, [Dm[:, k, None] * Cm[k][None, :] for k in range(m)])
    BcCm = functools.reduce(jnp.add, [Bc[:, k, None] * Cm[k][None, :] for k in range(m)])
    A = jnp.block([[Ap + Bp[:, None] * DmCm[0][None, :], Bp[:, None] * Cc[0][None, :]], [BcCm, Ac]])
    b = jnp.concatenate([Bp * Dr[0], Bc[:, m]])
    C = jnp.concatenate(
        [jnp.concatenate([Cp, jnp.zeros((Cp.shape[0], n_c), Cp.dtype)], axis=1), jnp.concatenate([DmCm, Cc], axis=1)]
    )
    d = jnp.concatenate([jnp.zeros((Cp.shape[0],), Cp.dtype), Dr])
    del n_p
    return ClosedLoop(A, b, C, d)


def state_space(loop: Loop, p):
    """``(A, b, C, d)`` of the loop at one point with the rows of ``C`` the
    loop's :attr:`~Loop.outputs` (``tau_ext_hat``, ``tau_env``, ...)."""
    cl = closed_loop(loop, p)
    rows = jnp.asarray([loop.signals.index(o) for o in loop.outputs])
    return cl.A, cl.b, cl.C[rows], cl.d[rows]


class Structure(NamedTuple):
    """Static 0/1 patterns (numpy bool) of a loop's structurally non-zero
    closed-loop entries: ``A0`` (n, n) the state matrix at gain 0, ``dA``
    (n, n) its change with the gain (rank one for every loop whose
    ``max_stable_K_p`` exists), ``b`` (n,), ``C`` (len(outputs), n) and
    ``d`` (len(outputs),) with the rows of :func:`state_space`."""

    A0: np.ndarray
    dA: np.ndarray
    b: np.ndarray
    C: np.ndarray
    d: np.ndarray
    #: True when the state space is built from analytic operations only (see
    #: :func:`structure`): the patterns then hold at every point with
    #: probability one, and no per-point check is needed
    analytic: bool = False

    @property
    def A(self) -> np.ndarray:
        """The pattern of the state matrix at any gain."""
        return self.A0 | self.dA


def _random_point(loop: Loop, rng):
    # every field drawn on its own within its bound: around its default (1
    # where that is 0), a following field around its leaders' drawn sum, the
    # sign kept for a "real" field with a negative default
    vals = {}
    for f in loop.fields:
        if f.follows is None:
            sign = -1.0 if (f.bound == "real" and f.default < 0) else 1.0
            vals[f.name] = sign * (abs(f.default) or 1.0) * 10 ** rng.uniform(-0.5, 0.5)
    for f in loop.fields:
        if f.follows is not None:
            vals[f.name] = (abs(sum(vals[x] for x in f.leaders)) or 1.0) * 10 ** rng.uniform(-0.5, 0.5)
    return vals


@functools.lru_cache(maxsize=64)
def structure(loop: Loop) -> Structure:
    """The loop's :class:`Structure`, from its state space at three random
    points (fields drawn independently around their defaults; the gain at 0
    and at two values). An entry zero at all of them is taken as zero
    identically: the entries are analytic in the fields (products, sums and
    quotients of them), and an analytic function that vanishes at a random
    point is zero with probability one. That premise is checked on the jaxpr
    of the state space (``analytic``: only arithmetic, transcendental and
    static indexing operations); where it fails, callers check the pattern
    per point (:func:`rtobjax.analysis.generic.pattern_holds`) and flag a
    point where it does not hold. Cached per loop."""
    rng = np.random.default_rng(20261225)
    pts = [_random_point(loop, rng) for _ in range(3)]
    rows = [{**v, loop.gain: 0.0} for v in pts] + pts  # the gain at 0, then drawn
    p = loop.params(**{f: np.array([r[f] for r in rows]) for f in loop.field_names})
    # one compiled call for the six points (op by op, the eager evaluation
    # took 1-2 s per loop at trace time); evaluated now even inside a trace
    with jax.ensure_compile_time_eval():
        A, b, C, d = (np.asarray(x) for x in jax.jit(jax.vmap(lambda q: state_space(loop, q)))(p))
    k = np.array([v[loop.gain] for v in pts])[:, None, None]
    A0, dA = (A[:3] != 0).any(0), ((A[3:] - A[:3]) / k != 0).any(0)
    b, C, d = ((x != 0).any(0) for x in (b, C, d))
    jaxpr = jax.make_jaxpr(lambda q: state_space(loop, q))(loop.params())
    return Structure(A0, dA, b, C, d, analytic=_analytic(jaxpr.jaxpr))


#: primitives whose outputs are analytic in their inputs (where finite), or
#: that only move values; anything else (max, abs, select on a traced
#: predicate, comparisons, loops, ...) can make an entry vanish on an open set
_ANALYTIC = frozenset(
    "add sub mul div neg integer_pow pow exp exp2 log log1p expm1 sqrt rsqrt cbrt square sin cos tan tanh "
    "logistic sinh cosh asinh atan2 dot_general reduce_sum transpose broadcast_in_dim reshape squeeze "
    "expand_dims concatenate stack slice pad rev convert_element_type copy copy_p iota stop_gradient".split()
)
#: allowed when the operands named by position are constants (static indices or predicates)
_CONST_OPERANDS = {"gather": (1,), "dynamic_slice": None, "dynamic_update_slice": None, "select_n": (0,)}


def _analytic(jaxpr, const_in=None) -> bool:
    """Whether every operation of ``jaxpr`` (sub-jaxprs included) is analytic
    in the traced inputs: :data:`_ANALYTIC`, or an indexing/select whose
    indices or predicate derive from constants only."""
    from jax.extend import core

    const = set(jaxpr.constvars)
    if const_in is not None:
        const |= {v for v, c in zip(jaxpr.invars, const_in, strict=True) if c}

    def is_const(v):
        return isinstance(v, core.Literal) or v in const

    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if all(is_const(v) for v in eqn.invars):  # computed from constants only
            const.update(eqn.outvars)
            continue
        subs = [v for v in eqn.params.values() if isinstance(v, (core.Jaxpr, core.ClosedJaxpr))]
        if subs:
            if name not in ("pjit", "jit", "closed_call", "core_call", "custom_jvp_call", "custom_vjp_call", "remat"):
                return False
            for sub in subs:
                inner = sub.jaxpr if isinstance(sub, core.ClosedJaxpr) else sub
                if len(inner.invars) == len(eqn.invars):
                    ok = _analytic(inner, [is_const(v) for v in eqn.invars])
                else:
                    ok = _analytic(inner)
                if not ok:
                    return False
        elif name in _CONST_OPERANDS:
            pos = _CONST_OPERANDS[name]
            operands = eqn.invars[1:] if pos is None else [eqn.invars[i] for i in pos]
            if not all(is_const(v) for v in operands):
                return False
        elif name not in _ANALYTIC:
            return False
    return True


def check_shapes(loop: Loop) -> None:
    """Check the plant and controller matrices' shapes at the default point;
    raise :class:`InputError` naming the loop and the matrix."""
    p = loop.params()
    try:
        Ap, Bp, Cp = (np.asarray(x) for x in loop.plant(p))
        Ac, Bc, Cc, Dc = (np.asarray(x) for x in loop.controller(p))
    except InputError:
        raise
    except Exception as e:  # noqa: BLE001 - a user's loop can fail any way
        raise InputError(f"loop {loop.name}: evaluating its matrices failed: {type(e).__name__}: {e}") from None
    n_p, n_c, m = Ap.shape[0] if Ap.ndim else -1, Ac.shape[0] if Ac.ndim else -1, len(loop.measurements)
    want = {
        "A_p": (Ap.shape, (n_p, n_p)),
        "B_p": (Bp.shape, (n_p,)),
        "C_p": (Cp.shape, (len(loop.plant_outputs), n_p)),
        "A_c": (Ac.shape, (n_c, n_c)),
        "B_c": (Bc.shape, (n_c, m + 1)),
        "C_c": (Cc.shape, (len(loop.controller_outputs), n_c)),
        "D_c": (Dc.shape, (len(loop.controller_outputs), m + 1)),
    }
    for name, (got, exp) in want.items():
        if tuple(got) != tuple(exp):
            raise InputError(f"loop {loop.name}: {name} has shape {tuple(got)}, expected {exp}")
    if n_p + n_c != len(loop.states):
        raise InputError(f"loop {loop.name}: {n_p} + {n_c} states, but {len(loop.states)} state names")
    if not math.isfinite(float(np.sum(np.abs(Ap)) + np.sum(np.abs(Ac)))):
        raise InputError(f"loop {loop.name}: non-finite matrices at the default point")


def coerce_loop(obj, source: str = "loop") -> Loop:
    """``obj`` if it is a :class:`Loop`, else :class:`InputError`."""
    if not isinstance(obj, Loop):
        raise InputError(f"{source}: not an rtobjax Loop (got {type(obj).__name__})")
    return obj


def preset_mapping(presets: Mapping[str, Mapping[str, float]]):
    """``{name: {field: value}}`` as the hashable tuple :class:`Loop` stores."""
    return tuple((k, tuple((a, float(b)) for a, b in v.items())) for k, v in presets.items())
