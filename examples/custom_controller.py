"""A new controller in one file: PD + gravity with the barrier term, written outside the package.

Run: python examples/custom_controller.py [--duration 2] [--barrier log|tan]. The law is

    tau = G(q) - Kp e1 - Kd (q' - q_d') - dV1/de1,

PD + gravity (the package's baseline) plus the barrier's term, so the bound holds. The file shows
the whole extension interface of :class:`nlinkbln.Controller`: a record type for the law (its
fields by name; ``k1`` and ``barrier`` are read by the package's ``prepare_stage``), a cached
constructor, the ``prepare`` and ``finish`` kernels (compiled in this module), and a frozen
dataclass declaring ``terms = "gravity"`` and ``kernels``. ``simulate``, ``evaluate`` and ``Runtime`` run it unchanged.
"""

from __future__ import annotations

import argparse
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
class BarrierPDLawType(Record):
    """Numba type of the law's record."""


class BarrierPDLaw(RecordProxy):
    """k1 (for the errors), kp, kd (n, n), the barrier."""


structref.define_boxing(BarrierPDLawType, BarrierPDLaw)
LAW_T = BarrierPDLawType([("k1", FP), ("kp", FP), ("kd", FP), ("barrier", BARRIER_T)])


@njit(cache=True)
def _new_law(k1, kp, kd, barrier):
    r = structref.new(LAW_T)
    r.k1, r.kp, r.kd, r.barrier = address(k1), address(kp), address(kd), barrier
    return r


@njit(cache=True)
def barrier_pd_prepare(s, t, h, sys, law, ddq_prev):
    """The package's stage preparation (state, errors, alpha'), compiled here for this law's record
    (the package's cached ``prepare`` must not hold a type other processes cannot import)."""
    return prepare_stage(s, t, h, sys, law, ddq_prev)


@njit(cache=True)
def barrier_pd_finish(s, t, h, sys, law, G, C):
    """tau = G - Kp e1 - Kd (q' - q_d') - barrier term, clipped to the command range; then the plant."""
    work, plant = sys.work, sys.plant
    n = work.n
    dq = shift(work.ys, n)
    e1, dqd, bar, tau = work.e1, work.dqd, work.bar, work.tau
    kp, kd = law.kp, law.kd
    for i in range(n):
        acc = G[i] - bar[i]
        for j in range(n):
            acc -= kp[i * n + j] * e1[j] + kd[i * n + j] * (dq[j] - dqd[j])
        if plant.saturate == 1:
            acc = min(max(acc, plant.cmd_lo[i]), plant.cmd_hi[i])
        tau[i] = acc
    ts = t + stage_c(work, s) * h
    return plant_input(plant, work, ts, t + 0.5 * h, dq, s)


@dataclass(frozen=True)
class BarrierPD(nb.Controller):
    """PD + gravity + the barrier term (see the module docstring).

    Attributes:
        kp, kd: Gains [N m / rad], [N m s / rad] (a number, one per joint, or a matrix).
        barrier: Any barrier (``nb.LogBarrier``, ``nb.TanBarrier``, ...).
    """

    kp: Any = 400.0
    kd: Any = 40.0
    barrier: Any = field(default_factory=nb.LogBarrier)

    terms: ClassVar[str] = "gravity"
    kernels: ClassVar[tuple[Any, ...]] = (barrier_pd_prepare, barrier_pd_finish)
    label: ClassVar[str] = "barrier-pd"

    @classmethod
    def design_for(cls, experiment: Any) -> BarrierPD:
        """Gains for any robot, so that ``--robot ur5 --controller custom_controller:BarrierPD`` runs
        scaled to ur5: the package's PD design for the robot plus its model-based barrier."""
        pd, mb = experiment.design("pd"), experiment.design("model-based")
        return cls(kp=pd.kp, kd=pd.kd, barrier=mb.barrier)

    def law(self, plant: Any) -> BarrierPDLaw:
        """The kernels' record."""
        from nlinkbln._checks import gain_matrix

        n = plant.n
        arrays = (c_array(np.ones(n)), c_array(gain_matrix("kp", self.kp, n)), c_array(gain_matrix("kd", self.kd, n)))
        bar = self.barrier.record(n)
        return keep(_new_law(*arrays, bar), arrays, bar)


def main(argv: list[str] | None = None) -> dict[str, float]:
    """Run the paper arm with BarrierPD and with the package's PD + gravity; print and return max |e1|/b."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=2.0, help="simulated seconds (default 2)")
    p.add_argument("--barrier", choices=["log", "tan"], default="log", help="the barrier (default log)")
    args = p.parse_args(argv)
    robot = nb.load_robot("paper-2dof")
    plant = nb.Plant(robot, deadzone=nb.NoDeadzone())
    b = 0.005
    barrier = nb.LogBarrier(b) if args.barrier == "log" else nb.TanBarrier.from_log_weight(b, 1.0)
    peaks = {}
    for name, ctrl in (
        (f"barrier-pd ({args.barrier})", BarrierPD(kp=400.0, kd=40.0, barrier=barrier)),
        ("pd + gravity", nb.PDGravity(kp=400.0, kd=40.0, barrier=nb.Quadratic(b))),
    ):
        r = nb.simulate(plant, ctrl, duration=args.duration, integrator="rk4", dt=1e-4)
        peaks[name] = float(np.abs(r.e1).max() / b)
        print(f"{name:<20} {r.status:<12} max |e1|/b = {peaks[name]:.3f}")
    return peaks


if __name__ == "__main__":
    main()
