"""The simulated plant, eq. (1): M q'' + C q' + G + f_dis(t) = D(tau), plus URDF damping.

The kernel :func:`plant_input` forms the generalized force that Pinocchio's ABA receives,
sat(D(tau)) - f_dis(t) - d q', from a :class:`PlantRecord`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from numba.experimental import structref

from ._checks import check_seed, per_joint
from ._integrate import N_OUT, NONFINITE
from ._records import FP, INT, IP, Record, RecordProxy, address, c_array, c_int_array, keep
from .deadzone import DEADZONE_T, Deadzone, NonlinearDeadzone, deadzone_output
from .disturbance import DISTURBANCE_T, Disturbance, disturbance
from .exceptions import ConfigurationError
from .robot import RobotModel

__all__ = ["Plant"]


@structref.register
class PlantType(Record):
    """Numba type of :class:`PlantRecord`."""


class PlantRecord(RecordProxy):
    """The joint map, damping, actuator limits, deadzone and disturbance of a plant."""


structref.define_boxing(PlantType, PlantRecord)
PLANT_T = PlantType(
    [
        ("n", INT),
        ("idx_q", IP),  # each joint's first entry in Pinocchio's q
        ("continuous", IP),  # 1: a continuous joint, (cos, sin) in Pinocchio's q
        ("damping", FP),  # d (n,)
        ("saturate", INT),  # 1: clip the received torque at the effort limits
        ("effort", FP),  # the received-torque limits (n,)
        ("cmd_lo", FP),  # D^-1(-effort): the command range
        ("cmd_hi", FP),  # D^-1(effort)
        ("deadzone", DEADZONE_T),
        ("disturbance", DISTURBANCE_T),
    ]
)


@njit(cache=True)
def _new_plant(idx_q, continuous, damping, saturate, effort, cmd_lo, cmd_hi, deadzone, dist):
    r = structref.new(PLANT_T)
    r.n, r.idx_q, r.continuous, r.damping = damping.size, address(idx_q), address(continuous), address(damping)
    r.saturate, r.effort, r.cmd_lo, r.cmd_hi = saturate, address(effort), address(cmd_lo), address(cmd_hi)
    r.deadzone, r.disturbance = deadzone, dist
    return r


@njit(cache=True, inline="always")
def plant_input(plant, work, t, tn, dq, s):
    """u = sat(D(tau)) - f_dis(t) - d q' into work.u (tau from work.tau, dq a pointer); returns a flag.

    sat clips the torque the joint receives at its effort limit (``saturate``). The received
    torque and f_dis go to work.dtau and work.fdis. At stage 0 the outputs are copied to
    work.rec, the values a record keeps. ``tn``: the time the held noise sample is read at.
    """
    tau, dtau, fdis, u = work.tau, work.dtau, work.fdis, work.u
    dz, dis, damp = plant.deadzone, plant.disturbance, plant.damping
    sat, eff = plant.saturate, plant.effort
    flag = 0
    n = plant.n
    for i in range(n):
        d = deadzone_output(dz, i, tau[i])
        if sat == 1:
            lim = eff[i]
            d = min(max(d, -lim), lim)
        f = disturbance(dis, t, tn, i)
        dtau[i] = d
        fdis[i] = f
        v = d - f - damp[i] * dq[i]
        u[i] = v
        if not math.isfinite(v):
            flag = NONFINITE
    if s == 0:
        out, rec = work.out, work.rec
        for j in range(N_OUT * n):
            rec[j] = out[j]
    return flag


@njit(cache=True)
def _force(plant, work, t, dq):
    return plant_input(plant, work, t, t, address(dq), 1)


@dataclass(eq=False)
class Plant:
    """A robot driven through a deadzone and pushed by a disturbance.

    .. math:: M(q)\\ddot q + C(q,\\dot q)\\dot q + G(q) + f_{dis}(t) = D(\\tau) - d \\odot \\dot q

    Pinocchio's ABA ignores the URDF's ``<dynamics damping>``; the plant applies it as the
    viscous term ``-d * dq`` (``damping=True``, the default), or not (``False``), or uses a
    given per-joint array. URDF Coulomb friction is not applied (it is discontinuous at
    dq = 0 and the paper's model has none). The paper arm has no damping, so eq. (1) is
    simulated exactly.

    Actuators: with ``saturation`` (the default) each joint receives at most its URDF effort
    limit, sat(D(tau)) = clip(D(tau), -effort, effort); a joint whose effort is 0 or missing
    has no limit (:attr:`unlimited_joints`). The controllers are told the limits too: they
    never command more than the joint can receive (see :meth:`command_limits`).

    Attributes:
        robot: The :class:`RobotModel`.
        deadzone: The input nonlinearity D (default: the paper's).
        disturbance: f_dis (default: the paper's).
        damping: True (the URDF's), False (none) or one value per joint [N m s/rad].
        saturation: Clip the received torque at the effort limits (default True).
        model_error: The plant's link masses and rotational inertias are the URDF's times
            (1 + model_error u_k), u_k uniform in [-1, 1] per link, seeded by ``model_error_seed``;
            the model-based controller keeps the nominal model (0: none, the default).
        model_error_seed: Seed of the per-link factors.
    """

    robot: RobotModel
    deadzone: Deadzone = field(default_factory=NonlinearDeadzone)
    disturbance: Disturbance = field(default_factory=Disturbance.paper)
    damping: Any = True
    saturation: bool = True
    model_error: float = 0.0
    model_error_seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.deadzone, Deadzone):
            raise ConfigurationError(
                f"deadzone must be a Deadzone (NonlinearDeadzone, LinearDeadzone, NoDeadzone), got {self.deadzone!r}"
            )
        if not isinstance(self.disturbance, Disturbance):
            raise ConfigurationError(f"disturbance must be a Disturbance, got {self.disturbance!r}")
        n = self.robot.n
        if self.damping is True:
            self.damping_vector = self.robot.damping.copy()
        elif self.damping is False or self.damping is None:
            self.damping_vector = np.zeros(n)
        else:
            self.damping_vector = per_joint("damping", self.damping, n, nonneg=True)
        if not isinstance(self.saturation, bool):
            raise ConfigurationError(f"saturation must be true or false, got {self.saturation!r}")
        # validate per-joint lengths now, not in the loop
        self.deadzone.params(n)
        self.disturbance.params(n)
        if not (isinstance(self.model_error, (int, float)) and 0.0 <= float(self.model_error) < 1.0):
            raise ConfigurationError(f"model_error must be in [0, 1), got {self.model_error!r}")
        check_seed("model_error_seed", self.model_error_seed)
        self.true_robot = (
            self.robot
            if self.model_error == 0
            else self.robot.with_scaled_inertias(
                1.0
                + float(self.model_error)
                * np.random.default_rng(int(self.model_error_seed)).uniform(-1, 1, self.robot.model.njoints - 1)
            )
        )
        eff = np.asarray(self.robot.effort_limits, dtype=float)
        self.effort_vector = np.where(np.isfinite(eff) & (eff > 0), eff, np.inf)

    @property
    def unlimited_joints(self) -> list[str]:
        """Joints whose URDF effort is 0 or missing: no limit is applied to them."""
        return [name for name, e in zip(self.robot.joint_names, self.effort_vector, strict=True) if not np.isfinite(e)]

    def received_limits(self) -> np.ndarray:
        """The largest |torque| each joint receives (n,): the effort limit with saturation, else inf."""
        return self.effort_vector.copy() if self.saturation else np.full(self.n, np.inf)

    def command_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(tau_lo, tau_hi) (n,): the command range whose D(tau) the joints can receive.

        tau_hi = D^-1(effort) and tau_lo = D^-1(-effort) (the smallest-magnitude preimages),
        +-inf without a limit or without saturation.
        """
        lim = self.received_limits()
        finite = np.isfinite(lim)
        hi = np.full(self.n, np.inf)
        lo = np.full(self.n, -np.inf)
        if np.any(finite):
            safe = np.where(finite, lim, 1.0)
            hi = np.where(finite, self.deadzone.inverse(safe), np.inf)
            lo = np.where(finite, self.deadzone.inverse(-safe), -np.inf)
        return lo, hi

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.robot.n

    def record(self, duration: float) -> PlantRecord:
        """The kernels' record, with the disturbance's noise samples covering [0, duration]."""
        n = self.n
        lo, hi = self.command_limits()
        saturate = 1 if self.saturation and np.any(np.isfinite(self.effort_vector)) else 0
        ints = (c_int_array(self.robot._idx_q), c_int_array([1 if c else 0 for c in self.robot._continuous]))
        arrays = (c_array(self.damping_vector), c_array(self.received_limits()), c_array(lo), c_array(hi))
        dz, dis = self.deadzone.record(n), self.disturbance.record(n, duration)
        rec = _new_plant(ints[0], ints[1], arrays[0], saturate, arrays[1], arrays[2], arrays[3], dz, dis)
        return keep(rec, ints, arrays, dz, dis)

    def generalized_force(self, t: float, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """sat(D(tau)) - f_dis(t) - d * dq, the force ABA receives (sat: the effort limits; the
        simulator's kernel, noise read at t)."""
        from ._integrate import Workspace

        n = self.n
        t = float(t)
        cache = getattr(self, "_force_cache", None)
        if cache is None or t > cache[0]:  # the record's noise table covers [0, horizon]
            horizon = max(1.0, 2.0 * t, cache[0] if cache else 0.0)
            cache = (horizon, self.record(horizon), Workspace(n, self.robot.model.nq, 0))
            self._force_cache = cache
        _, rec, work = cache
        work.out[0] = per_joint("tau", tau, n)
        _force(rec, work.record, t, c_array(per_joint("dq", dq, n)))
        return work.u.copy()

    def accel(self, t: float, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q'' of eq. (1) for the commanded torque tau (before the deadzone)."""
        return self.true_robot.forward_dynamics(q, dq, self.generalized_force(t, dq, tau))

    def config(self) -> dict[str, Any]:
        """Everything needed to rebuild the plant (robot spec included)."""
        from ._serial import to_plain

        damping = self.damping if isinstance(self.damping, bool) else np.asarray(self.damping).tolist()
        return {
            **self.robot.spec(),
            "deadzone": to_plain(self.deadzone),
            "disturbance": to_plain(self.disturbance),
            "damping": damping,
            "saturation": self.saturation,
            "model_error": self.model_error,
            "model_error_seed": self.model_error_seed,
            "effort_limits": [float(e) if np.isfinite(e) else None for e in self.effort_vector],
        }
