"""Cost per simulated second of serial chains of 2, 7, 14 and 28 links, every controller.

Run: python examples/chain_cost.py [--duration 3]. Prints the wall seconds per simulated
second (median of 3 runs) with the generic defaults and the adaptive integrator, and the
steps each run took. A figure to read, not asserted anywhere.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import warnings
from pathlib import Path

import nlinkbln as nb
from nlinkbln.chain import serial_chain_urdf

CONTROLLERS = ("model-based", "state-feedback", "output-feedback", "pd")


def main(argv: list[str] | None = None) -> None:
    """Write the chains to a temporary folder, run them and print one table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run (default 3)")
    p.add_argument("--sizes", default="2,7,14,28", help="chain lengths (default 2,7,14,28)")
    p.add_argument("--repeats", type=int, default=3, help="runs per cell (median)")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore", nb.GainWarning)
    with tempfile.TemporaryDirectory() as tmp:
        print(f"{'n':>3}  " + "".join(f"{c:>22}" for c in CONTROLLERS) + "   (wall s per sim s, steps per sim s)")
        for n in (int(s) for s in args.sizes.split(",")):
            path = Path(tmp) / f"chain{n}.urdf"
            path.write_text(serial_chain_urdf(n))
            cells = []
            for c in CONTROLLERS:
                exp = dataclasses.replace(nb.Experiment.for_robot(str(path), controller=c), duration=args.duration)
                runs = [exp.run() for _ in range(args.repeats)]
                wall = statistics.median(r.wall_seconds for r in runs) / args.duration
                steps = runs[0].steps / args.duration
                ok = "" if runs[0].status == "completed" else f" {runs[0].status}"
                cells.append(f"{wall:>9.3f} {steps:>8.0f}/s{ok}")
            print(f"{n:>3}  " + "".join(f"{c:>22}" for c in cells))


if __name__ == "__main__":
    main()
