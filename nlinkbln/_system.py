"""One run's kernel data: the plant, the reference and the workspace in one record, plus the law.

:func:`build_system` validates everything and returns a :class:`System`, whose ``record`` and
``law`` are the two records every stage kernel takes: ``kernel(s, t, h, sys, law, ...)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from numba.experimental import structref

from ._integrate import INTEG_RK4, WORK_T, Workspace
from ._records import Record, RecordProxy, keep
from .plant import PLANT_T
from .trajectory import REFERENCE_T

__all__ = ["System", "build_system"]


@structref.register
class SystemType(Record):
    """Numba type of :class:`SystemRecord`."""


class SystemRecord(RecordProxy):
    """plant, reference and work: what a stage reads besides the controller's law."""


structref.define_boxing(SystemType, SystemRecord)
SYSTEM_T = SystemType([("plant", PLANT_T), ("ref", REFERENCE_T), ("work", WORK_T)])


@njit(cache=True)
def _new_system(plant, ref, work):
    r = structref.new(SYSTEM_T)
    r.plant, r.ref, r.work = plant, ref, work
    return r


class System:
    """The records of one run and the numpy arrays behind them.

    Attributes:
        work: The :class:`~nlinkbln._integrate.Workspace` (state, slopes, outputs).
        external: The reference record's (3, n) buffer a Python reference writes into.
        record: The system record (plant, reference, workspace).
        law: The controller's record.
        n, nz: Joints and controller states.
    """

    def __init__(self, plant: Any, controller: Any, reference: Any, *, duration: float, integrator: int) -> None:
        robot = plant.robot
        n = robot.n
        self.n, self.nz = n, controller.state_size(n)
        self.work = Workspace(n, robot.model.nq, self.nz, integrator)
        self.work.set_exact(controller.exact_block(n))
        self.external = np.zeros((3, n))
        ref = reference.record(n, self.external)
        self.law = controller.law(plant)
        prec = plant.record(duration)
        self.record = keep(_new_system(prec, ref, self.work.record), prec, ref, self.work.record)


def build_system(
    plant: Any, controller: Any, reference: Any, *, duration: float, integrator: int = INTEG_RK4
) -> System:
    """Validate and pack plant, controller and reference for the kernels."""
    return System(plant, controller, reference, duration=duration, integrator=integrator)
