"""The URDF's joint ranges as the constraint (``--bound joint-limits``): a joint riding its limit.

python examples/joint_limits.py [--out examples/joint_limits.png] [--controllers state-feedback]

The arm is the paper's, with joint 1's range cut to [-0.30, 0.35] rad (written to a temporary
folder). Its reference peaks 1 mrad inside the upper limit at t = 6.66 s, when the disturbance,
ten times the generic one, pushes joint 1 up; the plant's inertias are off by 30 % (model error).
Each controller runs twice: with the joint-limit barrier, and with the default bound |e1| < b. The
script prints max q1 against the limit and draws the state-feedback pair.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np

import nlinkbln as nb
from nlinkbln import plots

LOWER, UPPER = -0.30, 0.35
REFERENCE = nb.Sinusoid(amplitude=(0.249, 0.1), frequency=0.5, phase=(-1.76, math.pi / 2), offset=(0.1, 0.0))


def limited_arm(folder: Path) -> Path:
    """The paper's URDF with joint 1's range [-0.30, 0.35] rad, written into ``folder``."""
    urdf = Path(nb.load_robot("paper-2dof").urdf_path).read_text()
    urdf = urdf.replace('lower="-3.14159" upper="3.14159"', f'lower="{LOWER}" upper="{UPPER}"', 1)
    path = folder / "limited_2dof.urdf"
    path.write_text(urdf)
    return path


def experiment(urdf: Path, controller: str) -> nb.Experiment:
    """The generic design for the arm, with the issue's reference, disturbance and model error."""
    exp = nb.Experiment.for_robot(str(urdf), controller=controller)
    amp = tuple(10 * np.asarray(exp.disturbance.amplitude, dtype=float))
    return dataclasses.replace(exp, reference=REFERENCE, q0=None, dq0=None, duration=8.0, model_error=0.3,
                               disturbance=dataclasses.replace(exp.disturbance, amplitude=amp))  # fmt: skip


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Run both bounds for each controller; print and return max q1 - upper [rad] per run."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("joint_limits.png"), help="the figure (default joint_limits.png)")
    p.add_argument("--controllers", nargs="+", default=["model-based", "state-feedback", "output-feedback"])
    args = p.parse_args(argv)
    table: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        urdf = limited_arm(Path(tmp))
        for c in args.controllers:
            exp = experiment(urdf, c)
            lim, default = exp.with_joint_limits().run(), exp.run()
            table[c] = {
                "joint-limits": float(lim.q[:, 0].max() - UPPER),
                "default": float(default.q[:, 0].max() - UPPER),
            }
            print(f"{c:<16} max q1 - upper: joint-limits {1e3 * table[c]['joint-limits']:+.3f} mrad ({lim.status}), "
                  f"default bound {1e3 * table[c]['default']:+.3f} mrad ({default.status})")  # fmt: skip
            if c == "state-feedback" or len(args.controllers) == 1:
                fig = plots.plot_joint_limit([lim, default], ["--bound joint-limits", "default bound |e1| < b"],
                                             title=f"{c}: joint 1 at its upper limit")  # fmt: skip
                fig.savefig(args.out, dpi=150)
                print(f"wrote {args.out}")
    return table


if __name__ == "__main__":
    main()
