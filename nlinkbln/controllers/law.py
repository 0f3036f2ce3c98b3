"""A controller as a law: a plain function of named inputs, and the package supplies the stage.

Write the law as a function (numba compiles it; no decorator, no record type)::

    def my_law(x, p, z, tau, dz):
        for i in range(x.n):
            tau[i] = x.R[i] - x.bar[i] - p.kp[i] * x.e1[i] - p.kd[i] * (x.dq[i] - x.dqd[i])

and a frozen dataclass of its parameters that subclasses :class:`Law`, names the function as
``compute`` and says which Pinocchio terms it reads (``terms``); see
``examples/custom_controller.py``. The law's inputs:

* ``x`` (:class:`LawInput`): t, n, the stage's state q, q', the reference q_d, q_d', q_d'', the
  errors e1 (12), e2 (13), alpha (17), alpha' and the barrier term dV1/de1, and the terms R, C;
* ``p``: the parameters, a named tuple of what :meth:`Law.parameters` returns (numbers, vectors,
  matrices: ``p.kp[i, j]``);
* ``z``: the law's own state (length :meth:`Law.state_size`; its named parts are :meth:`Law.state`);

and its outputs, written in place: ``tau`` (n), the command, and ``dz``, the slope of z.

The package does the rest at every stage of every integrator (RK4, Dormand-Prince), in
:func:`simulate`, :func:`evaluate`, :class:`~nlinkbln.runtime.Runtime`, ``check`` and sweeps: the
stage's state and time, the reference and the errors (with the law's ``k1``), the Pinocchio
terms, the deadzone's inverse when the law asks for it (``inverts_deadzone``), the command's
saturation, the deadzone and disturbance of the plant, and ABA.

The package's kernels call the law through a C function pointer (:mod:`nlinkbln._callback`), so
they stay compiled and cached once whatever law runs; the law's own wrapper is compiled once per
process (about a second).
"""

from __future__ import annotations

import math
from collections import namedtuple
from typing import Any, ClassVar

import numpy as np
from numba import njit, types
from numba.experimental import structref

from .._callback import call_address, class_function, compile_callback, pack_parameters
from .._checks import gain_matrix, per_joint
from .._integrate import NONFINITE, OK, RK4_FINISH, stage_c
from .._records import FP, INT, IP, Record, RecordProxy, address, c_array, c_int_array, keep, shift
from ..barriers.base import BARRIER_T
from ..deadzone import deadzone_inverse
from ..exceptions import ConfigurationError
from ..plant import plant_input
from .base import TERMS, Controller
from .common import prepare, prepare_stage

__all__ = ["Law", "LawInput"]

#: What the law's ``x`` holds (a named tuple; arrays are views of the stage's own data).
LawInput = namedtuple(
    "LawInput", ["t", "n", "q", "dq", "qd", "dqd", "ddqd", "e1", "e2", "alpha", "dalpha", "bar", "R", "C"]
)
LawInput.__doc__ = """The inputs of a law at one stage (read them, do not write them).

Attributes:
    t: The stage's time [s].
    n: The number of joints.
    q, dq: The stage's joint positions and velocities (n,).
    qd, dqd, ddqd: The reference q_d, q_d', q_d'' at t (n,).
    e1: q - q_d, eq. (12).   alpha: -k1 e1 + q_d', eq. (17).   e2: q' - alpha, eq. (13).
    dalpha: alpha' = -k1 (q' - q_d') + q_d''.
    bar: The barrier's term dV1/de1 (n,): the law subtracts it to keep |e1| < b.
    R: terms "gravity": G(q); "rnea+coriolis": M(q) alpha' + C(q, q') q' + G(q); "none": zeros.
    C: The Coriolis matrix C(q, q') (n, n) for "rnea+coriolis", else zeros.
"""

#: The wrapper's arguments (a C function: numbers and pointers) and its signature.
_HEAD = "t, n, nz, q, dq, qd, dqd, ddqd, e1, e2, alpha, dalpha, bar, R, C, z, tau, dz, p, hdr"
_SIGNATURE = types.int64(types.float64, types.int64, types.int64, *([FP] * 15), FP, IP)
_BODY = """    x = LawInput(t, n, carray(q, n), carray(dq, n), carray(qd, n), carray(dqd, n), carray(ddqd, n),
                 carray(e1, n), carray(e2, n), carray(alpha, n), carray(dalpha, n), carray(bar, n),
                 carray(R, n), carray(C, (n, n)))
    _fn(x, P, carray(z, nz), carray(tau, n), carray(dz, nz))
    return 0
"""


@structref.register
class LawType(Record):
    """Numba type of a :class:`Law`'s record."""


class LawRecord(RecordProxy):
    """k1 and the barrier (for the errors), the law's address, its packed parameters, buffers."""


structref.define_boxing(LawType, LawRecord)
LAW_T = LawType(
    [
        ("k1", FP), ("barrier", BARRIER_T), ("fn", INT), ("p", FP), ("hdr", IP), ("nz", INT),
        ("invert", INT), ("R", FP), ("C", FP),  # R (n,), C (n, n) row-major: the terms, copied
    ]
)  # fmt: skip


@njit(cache=True)
def _new_law(k1, barrier, fn, p, hdr, nz, invert, R, C):
    r = structref.new(LAW_T)
    r.k1, r.barrier, r.fn, r.p, r.hdr = address(k1), barrier, fn, address(p), address(hdr)
    r.nz, r.invert, r.R, r.C = nz, invert, address(R), address(C)
    return r


@njit(cache=True, inline="always")
def _call(s, t, h, sys, law):
    """The law at stage s (its state, errors and terms in place), then saturation and the plant."""
    work, plant = sys.work, sys.plant
    n, ny = work.n, work.ny
    ts = t + stage_c(work, s) * h
    ys, tau = work.ys, work.tau
    dq = shift(ys, n)
    args = (ts, n, law.nz, ys, dq, work.qd, work.dqd, work.ddqd, work.e1, work.e2, work.alpha, work.dalpha,
            work.bar, law.R, law.C, shift(ys, 2 * n), tau, shift(work.k, s * ny + 2 * n), law.p, law.hdr)  # fmt: skip
    call_address(law.fn, args)
    flag = OK
    for i in range(n):
        v = tau[i]
        if not math.isfinite(v):  # before the clamps, which would hide it
            flag = NONFINITE
        if law.invert == 1:  # v is the wanted D(tau): at most the effort, then D^-1
            if plant.saturate == 1:
                v = min(max(v, -plant.effort[i]), plant.effort[i])
            v = deadzone_inverse(plant.deadzone, i, v)
        elif plant.saturate == 1:
            v = min(max(v, plant.cmd_lo[i]), plant.cmd_hi[i])
        tau[i] = v
    return flag | plant_input(plant, work, ts, t + 0.5 * h, dq, s)


@njit(cache=True)
def law_stage(s, t, h, sys, law, ddq_prev):
    """A law without Pinocchio terms: the stage's state and errors, then the law."""
    flag = prepare_stage(s, t, h, sys, law, ddq_prev)
    return flag | _call(0 if s == RK4_FINISH else s, t, h, sys, law)


@njit(cache=True)
def law_finish(s, t, h, sys, law, R, C):
    """A law with terms, after :func:`~nlinkbln.controllers.common.prepare`: copy R and C, call the law."""
    n = sys.work.n
    rb, cb = law.R, law.C
    for i in range(n):
        rb[i] = R[i]
        for j in range(n):
            cb[i * n + j] = C[i, j]
    return _call(s, t, h, sys, law)


class Law(Controller):
    """Base of a controller written as a law (see the module docstring for the inputs).

    Subclass it as a frozen dataclass of the law's parameters, with a ``barrier`` field, and set:

    * ``compute``: the law's function ``f(x, p, z, tau, dz)`` (numba compiles it);
    * ``terms``: the Pinocchio terms it reads, one of ``"none"``, ``"gravity"``,
      ``"rnea+coriolis"`` (default ``"none"``);
    * ``inverts_deadzone``: True to command D^-1(tau) instead of tau (a law that knows the deadzone,
      like eq. (25)); default False;
    * ``label``: its name in reports (default: the class name).

    and override, as the law needs: :meth:`parameters` (what ``p`` holds), :meth:`state` (the
    named parts of z), :meth:`initial_state`, :meth:`virtual_gain` (k1 of eq. (17); default the
    field ``k1`` if the class has one, else 1) and :meth:`design_for` (gains for any robot).
    """

    compute: ClassVar[Any] = None
    terms: ClassVar[str] = "none"
    inverts_deadzone: ClassVar[bool] = False
    label: ClassVar[str] = "law"

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "label" not in cls.__dict__:
            cls.label = cls.__name__
        cls.kernels = (law_stage,) if cls.terms == "none" else (prepare, law_finish)

    # the law's declarations -------------------------------------------------------------
    def parameters(self, n: int) -> dict[str, Any]:
        """The law's ``p``: name -> number, vector or matrix, for n joints (validated here, with
        :meth:`vector` and :meth:`matrix`). Default: none."""
        return {}

    def state(self, n: int) -> dict[str, tuple[int, ...]]:
        """The named parts of z and their shapes, in order (z is their concatenation, each part
        row-major). ``Runtime.state`` and the results name them so. Default: no state."""
        return {}

    def virtual_gain(self, n: int) -> np.ndarray:
        """k1 (n,) of alpha = -k1 e1 + q_d' (17): the field ``k1`` when the class has one, else 1."""
        return per_joint("k1", getattr(self, "k1", 1.0), n, positive=True)

    @staticmethod
    def vector(name: str, value: Any, n: int, *, positive: bool = False) -> np.ndarray:
        """``value`` (a number or n numbers) as an (n,) array, or a one-line ConfigurationError naming ``name``."""
        return per_joint(name, value, n, positive=positive)

    @staticmethod
    def matrix(name: str, value: Any, n: int) -> np.ndarray:
        """``value`` (a number, n numbers for a diagonal, or a symmetric positive definite n x n
        matrix) as an (n, n) array, or a one-line ConfigurationError naming ``name``."""
        return gain_matrix(name, value, n)

    def law(self, plant: Any) -> LawRecord:
        """The record of the package's stage kernels for this law (packs and checks the parameters,
        compiles the law's wrapper the first time in this process)."""
        owner = type(self).__name__
        n = plant.n
        if self.terms not in TERMS:
            raise ConfigurationError(f"{owner}.terms must be one of {', '.join(TERMS)}, got {self.terms!r}")
        fn = class_function(type(self))
        if not callable(fn):
            raise ConfigurationError(f"{owner}.compute must be the law's function f(x, p, z, tau, dz), got {fn!r}")
        if not hasattr(self, "barrier"):
            raise ConfigurationError(f"{owner} needs a field barrier (nb.LogBarrier(), nb.Quadratic(), ...)")
        params = pack_parameters(owner, self.parameters(n))
        wrapped = compile_callback(fn, owner, params, _SIGNATURE, _HEAD, _BODY, {"LawInput": LawInput})
        k1 = c_array(self.virtual_gain(n))
        R, C = np.zeros(n), np.zeros(n * n)
        bar = self.barrier.record(n)
        hdr = c_int_array(params.header)
        rec = _new_law(k1, bar, wrapped.address, params.flat, hdr, self.state_size(n),
                       1 if self.inverts_deadzone else 0, R, C)  # fmt: skip
        return keep(rec, k1, bar, params.flat, hdr, R, C, wrapped)
