"""A stateful controller written outside the package, for the tests: PID + gravity with the barrier,

    tau = G(q) - Kp e1 - Kd (q' - q_d') - Ki z - dV1/de1,    z' = e1,

so that z (one integral per joint, named ``integral``) must be advanced by whatever loop runs it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numba import njit
from numba.experimental import structref

import nlinkbln as nb
from nlinkbln._integrate import stage_c
from nlinkbln._records import FP, Record, RecordProxy, address, c_array, keep, shift
from nlinkbln.barriers.base import BARRIER_T
from nlinkbln.controllers.common import prepare_stage
from nlinkbln.plant import plant_input


@structref.register
class PIDLawType(Record):
    """Numba type of the law's record."""


class PIDLaw(RecordProxy):
    """k1, kp, kd, ki (n, n), the barrier."""


structref.define_boxing(PIDLawType, PIDLaw)
LAW_T = PIDLawType([("k1", FP), ("kp", FP), ("kd", FP), ("ki", FP), ("barrier", BARRIER_T)])


@njit(cache=True)
def _new_law(k1, kp, kd, ki, barrier):
    r = structref.new(LAW_T)
    r.k1, r.kp, r.kd, r.ki, r.barrier = address(k1), address(kp), address(kd), address(ki), barrier
    return r


@njit(cache=True)
def pid_prepare(s, t, h, sys, law, ddq_prev):
    return prepare_stage(s, t, h, sys, law, ddq_prev)


@njit(cache=True)
def pid_finish(s, t, h, sys, law, G, C):
    work, plant = sys.work, sys.plant
    n, ny = work.n, work.ny
    dq, z = shift(work.ys, n), shift(work.ys, 2 * n)
    zd = shift(work.k, s * ny + 2 * n)
    e1, dqd, bar, tau = work.e1, work.dqd, work.bar, work.tau
    kp, kd, ki = law.kp, law.kd, law.ki
    for i in range(n):
        acc = G[i] - bar[i]
        for j in range(n):
            acc -= kp[i * n + j] * e1[j] + kd[i * n + j] * (dq[j] - dqd[j]) + ki[i * n + j] * z[j]
        if plant.saturate == 1:
            acc = min(max(acc, plant.cmd_lo[i]), plant.cmd_hi[i])
        tau[i] = acc
        zd[i] = e1[i]
    return plant_input(plant, work, t + stage_c(work, s) * h, t + 0.5 * h, dq, s)


@dataclass(frozen=True)
class PIDGravity(nb.Controller):
    """PID + gravity + the barrier term, with one integral state per joint."""

    kp: Any = 400.0
    kd: Any = 40.0
    ki: Any = 2000.0
    barrier: Any = field(default_factory=nb.LogBarrier)

    terms: ClassVar[str] = "gravity"
    kernels: ClassVar[tuple[Any, ...]] = (pid_prepare, pid_finish)
    label: ClassVar[str] = "pid"

    def state_size(self, n: int) -> int:  # noqa: D102
        return n

    def state_parts(self, n: int) -> dict[str, slice]:  # noqa: D102
        return {"integral": slice(0, n)}

    def initial_state(self, n: int, q0: np.ndarray, dq0: np.ndarray) -> np.ndarray:  # noqa: D102
        return np.zeros(n)

    @classmethod
    def design_for(cls, experiment: Any) -> PIDGravity:  # noqa: D102
        pd, mb = experiment.design("pd"), experiment.design("model-based")
        ki = (0.5 * np.asarray(pd.kp, dtype=float)).tolist()  # a number or one per joint
        return cls(kp=pd.kp, kd=pd.kd, ki=ki, barrier=mb.barrier)

    def law(self, plant: Any) -> PIDLaw:  # noqa: D102
        from nlinkbln._checks import gain_matrix

        n = plant.n
        arrays = tuple(
            c_array(a) for a in (np.ones(n), *(gain_matrix(k, getattr(self, k), n) for k in ("kp", "kd", "ki")))
        )
        bar = self.barrier.record(n)
        return keep(_new_law(*arrays, bar), arrays, bar)
