"""Which integrator takes a damped light joint's step off the damping: a one-joint study (issue 33.4).

The generic design gives a joint whose URDF damping d outweighs its inertia M at the bandwidth omega
the effective inertia m = d / omega (nlinkbln.design), so its barrier spring is m omega^2 = d omega.
One such joint under the law's linear part, with a slow adapted torque d w (a network's output):

    q' = v,   M v' = -d omega e1 - K2 e2 + d w - d v,   w' = -G (w - 0.01 sin 3t)

(e1 = q - q_d(t), e2 = v - alpha, alpha = -omega e1 + q_d', K2 = 2 omega M, q_d = 0.1 sin 0.5t).
Its modes are -omega (slow) and about -d/M (2e6 1/s on an Allegro fingertip). Run:
``python examples/stiff_velocity_study.py [--rate 2e6] [--duration 0.1]``. Prints accepted steps,
stage evaluations and the error at the end against Radau at rtol 1e-12, for

* ``imex-damping``: Kennedy and Carpenter's ARK4(3)6L[2]SA (Appl. Numer. Math. 44, 2003) with only
  the damping -d/M v implicit (what a Lawson or ETD step on exp(-h M^-1 D) also treats exactly). The
  law's own spring d omega e1 and the torque d w are then a stiff explicit forcing that balances the
  damping (v = -omega e1 + w + O(M/d)): order reduction, the step falls back to ~1e-5 s.
* ``imex-velocity``: the same pair with the whole velocity equation implicit (its ESDIRK on v, its
  ERK on q and w), solved by a simplified Newton iteration with d f_v / d v by one finite difference
  per step: the stiff relation is met at every stage and the step follows the slow mode.

A figure to read, not asserted anywhere (numpy and scipy only; the package is not imported).
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.integrate import solve_ivp

# ARK4(3)6L[2]SA: the explicit and the implicit tableau (rows 1-5; row 0 is zero), b, the embedded b, c
AE = np.zeros((6, 6))
AI = np.zeros((6, 6))
AE[1, 0] = 1 / 2
AE[2, :2] = [13861 / 62500, 6889 / 62500]
AE[3, :3] = [-116923316275 / 2393684061468, -2731218467317 / 15368042101831, 9408046702089 / 11113171139209]
AE[4, :4] = [
    -451086348788 / 2902428689909, -2682348792572 / 7519795681897, 12662868775082 / 11960479115383,
    3355817975965 / 11060851509271,
]  # fmt: skip
AE[5, :5] = [
    647845179188 / 3216320057751, 73281519250 / 8382639484533, 552539513391 / 3454668386233,
    3354512671639 / 8306763924573, 4040 / 17871,
]  # fmt: skip
AI[1, :2] = [1 / 4, 1 / 4]
AI[2, :3] = [8611 / 62500, -1743 / 31250, 1 / 4]
AI[3, :4] = [5012029 / 34652500, -654441 / 2922500, 174375 / 388108, 1 / 4]
AI[4, :5] = [15267082809 / 155376265600, -71443401 / 120774400, 730878875 / 902184768, 2285395 / 8070912, 1 / 4]
AI[5, :6] = [82889 / 524892, 0, 15625 / 83664, 69875 / 102672, -2260 / 8211, 1 / 4]
B = AI[5].copy()
B_HAT = np.array([4586570599 / 29645900160, 0, 178811875 / 945068544, 814220225 / 1159782912,
                  -3700637 / 11593932, 61727 / 225920])  # fmt: skip
C = np.array([0, 1 / 2, 83 / 250, 31 / 50, 17 / 20, 1])
GAMMA = 1 / 4


class Joint:
    """The one-joint closed loop (see the module docstring); counts its evaluations."""

    def __init__(self, rate: float, omega: float = 60.0) -> None:
        self.beta, self.omega, self.M, self.G = rate, omega, 1.0, 0.3
        self.calls = 0

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        self.calls += 1
        q, v, w = y
        d, om, M = self.beta * self.M, self.omega, self.M
        e1 = q - 0.1 * np.sin(0.5 * t)
        e2 = v - (-om * e1 + 0.05 * np.cos(0.5 * t))
        tau = -d * om * e1 - 2 * om * M * e2 + d * w
        return np.array([v, (tau - d * v) / M, -self.G * (w - 0.01 * np.sin(3 * t))])


def ark(f: Joint, y0: np.ndarray, duration: float, velocity: bool, rtol: float = 1e-6, atol: float = 1e-8):
    """ARK4(3)6L[2]SA with the damping (``velocity`` False) or the whole v equation implicit: (steps, y)."""
    y, t, h, steps = y0.copy(), 0.0, 1e-4, 0
    while t < duration * (1 - 1e-12):
        h = min(h, duration - t)
        K = np.zeros((6, 3))
        K[0] = f(t, y)
        if velocity:  # d f_v / d v at the step's start, one difference
            dv = 1e-7 * max(1.0, abs(y[1]))
            yp = y.copy()
            yp[1] += dv
            jac = (f(t, yp)[1] - K[0, 1]) / dv
        for s in range(1, 6):
            Y = y + h * (AE[s, :s] @ K[:s])  # q and w: explicit
            rv = y[1] + h * (AI[s, :s] @ K[:s, 1])
            if velocity:  # v = rv + h gamma f_v(t_s, q_s, v, w_s), simplified Newton
                for _ in range(8):
                    F = f(t + C[s] * h, Y)
                    step = -(Y[1] - rv - h * GAMMA * F[1]) / (1 - h * GAMMA * jac)
                    Y[1] += step
                    if abs(step) <= 1e-3 * (atol + rtol * abs(Y[1])):
                        break
            else:  # only the damping -d/M v implicit
                Y[1] = _damped_stage(f, s, h, y, K)
            K[s] = f(t + C[s] * h, Y)
        y_new = y + h * (B @ K)
        err = np.max(np.abs(h * ((B - B_HAT) @ K)) / (atol + rtol * np.maximum(np.abs(y), np.abs(y_new))))
        if err <= 1.0:
            y, t, steps = y_new, t + h, steps + 1
        h *= min(5.0, max(0.2, 0.9 * err**-0.25))
    return steps, y


def _damped_stage(f: Joint, s: int, h: float, y: np.ndarray, K: np.ndarray) -> float:
    """Stage s's v with only L = -beta on v implicit: Y_v = y_v + h sum_m (aE N_m + aI L Y_m) + h gamma L Y_v,
    N_m = K_m - L Y_m, from the earlier stages' v kept on the joint (``f.lv``)."""
    if s == 1:
        f.lv = [-f.beta * y[1]]
    r = y[1] + h * sum(AE[s, m] * (K[m, 1] - f.lv[m]) + AI[s, m] * f.lv[m] for m in range(s))
    v = r / (1 + h * GAMMA * f.beta)
    f.lv.append(-f.beta * v)
    return v


def main(argv: list[str] | None = None) -> None:
    """Print steps, evaluations and the end error of each method for one rate d/M."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rate", type=float, default=2e6, help="d / M [1/s] (default 2e6, an Allegro fingertip)")
    p.add_argument("--duration", type=float, default=0.1, help="simulated seconds (default 0.1)")
    args = p.parse_args(argv)
    y0 = np.array([0.0, 0.05, 0.0])
    ref = solve_ivp(Joint(args.rate), (0, args.duration), y0, method="Radau", rtol=1e-12, atol=1e-14).y[:, -1]
    print(f"rate d/M = {args.rate:.3g} 1/s, {args.duration:g} s; DOPRI5's stability bound alone: "
          f"{args.duration * args.rate / 3.3:.3g} steps")  # fmt: skip
    for name, velocity in (("imex-damping", False), ("imex-velocity", True)):
        f = Joint(args.rate)
        steps, y = ark(f, y0, args.duration, velocity)
        err = np.abs(y - ref)
        print(f"{name:<14} steps {steps:>8}  evaluations {f.calls:>9}  |q err| {err[0]:.2e}  |v err| {err[1]:.2e}")


if __name__ == "__main__":
    main()
