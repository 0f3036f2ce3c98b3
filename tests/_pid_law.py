"""A stateful controller written outside the package on its public API, for the tests: PID +
gravity with the barrier,

    tau = G(q) - Kp e1 - Kd (q' - q_d') - Ki z - dV1/de1,    z' = e1,

so that z (one integral per joint, named ``integral``) must be advanced by whatever loop runs it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

import nlinkbln as nb


def pid_law(x, p, z, tau, dz):  # type: ignore[no-untyped-def]
    n = x.n
    for i in range(n):
        acc = x.R[i] - x.bar[i]
        for j in range(n):
            acc -= p.kp[i, j] * x.e1[j] + p.kd[i, j] * (x.dq[j] - x.dqd[j]) + p.ki[i, j] * z[j]
        tau[i] = acc
        dz[i] = x.e1[i]


@dataclass(frozen=True)
class PIDGravity(nb.Law):
    """PID + gravity + the barrier term, with one integral state per joint."""

    kp: Any = 400.0
    kd: Any = 40.0
    ki: Any = 2000.0
    barrier: Any = field(default_factory=nb.LogBarrier)

    compute = pid_law
    terms: ClassVar[str] = "gravity"
    label: ClassVar[str] = "pid"

    def parameters(self, n: int) -> dict[str, np.ndarray]:  # noqa: D102
        return {k: self.matrix(k, getattr(self, k), n) for k in ("kp", "kd", "ki")}

    def state(self, n: int) -> dict[str, tuple[int, ...]]:  # noqa: D102
        return {"integral": (n,)}

    @classmethod
    def design_for(cls, experiment: Any) -> PIDGravity:  # noqa: D102
        pd, mb = experiment.design("pd"), experiment.design("model-based")
        ki = (0.5 * np.asarray(pd.kp, dtype=float)).tolist()  # a number or one per joint
        return cls(kp=pd.kp, kd=pd.kd, ki=ki, barrier=mb.barrier)
