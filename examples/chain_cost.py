"""Cost per simulated second of serial chains of 2, 7, 14 and 28 links, every controller.

Run: python examples/chain_cost.py [--duration 3] [--sizes 7,14,28] [--controllers state-feedback,output-feedback].
Prints, per chain and controller (generic defaults, the adaptive integrator): the wall and CPU seconds per
simulated second (median of ``--repeats`` runs), the accepted and rejected steps per simulated
second, and max |e1| / b; then the ratios issue 32 asks for (steps 28/14, cost 28/7, output over
state feedback) when those cells were run. A figure to read, not asserted anywhere; it uses the
public API only, so the same file measures an older checkout too (``/work/base/.venv/bin/python
examples/chain_cost.py``).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import nlinkbln as nb
from nlinkbln.chain import serial_chain_urdf

CONTROLLERS = ("model-based", "state-feedback", "output-feedback", "pd")


def _cell(path: Path, controller: str, duration: float, repeats: int) -> dict:
    """One chain and controller: median wall per simulated second, steps, rejections, max |e1| / b."""
    exp = dataclasses.replace(nb.Experiment.for_robot(str(path), controller=controller), duration=duration)
    runs, cpu = [], []
    for _ in range(repeats):
        t0 = time.process_time()
        runs.append(exp.run())
        cpu.append(time.process_time() - t0 - getattr(runs[-1], "compile_seconds", 0.0))
    r = runs[0]
    ratio = float(np.max(np.asarray(r.max_abs_e1()) / np.asarray(r.bound)))
    return {
        "wall": statistics.median(x.wall_seconds for x in runs) / duration,
        "cpu": statistics.median(cpu) / duration,
        "steps": r.steps / duration,
        "rejected": getattr(r, "rejected_steps", 0) / duration,
        "e1": ratio,
        "status": r.status,
    }


def _ratios(cells: dict) -> list[str]:
    """Issue 32's ratios from the cells run: steps 28/14, cost 28/7, output feedback over state feedback."""
    lines = []
    sf, of = "state-feedback", "output-feedback"
    for c in (sf, of):
        if (28, c) in cells and (14, c) in cells:
            lines.append(f"{c}: steps 28/14 = {cells[28, c]['steps'] / cells[14, c]['steps']:.2f} (target <= 3)")
        if (28, c) in cells and (7, c) in cells:
            lines.append(
                f"{c}: cost 28/7 = {cells[28, c]['wall'] / cells[7, c]['wall']:.1f} wall, "
                f"{cells[28, c]['cpu'] / cells[7, c]['cpu']:.1f} cpu (target <= 20)"
            )
    for n in sorted({k[0] for k in cells}):
        if (n, sf) in cells and (n, of) in cells:
            lines.append(
                f"n = {n}: cost OF/SF = {cells[n, of]['wall'] / cells[n, sf]['wall']:.2f} wall, "
                f"{cells[n, of]['cpu'] / cells[n, sf]['cpu']:.2f} cpu (target <= 2)"
            )
    return lines


def main(argv: list[str] | None = None) -> None:
    """Write the chains to a temporary folder, run them and print one table and the ratios."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run (default 3)")
    p.add_argument("--sizes", default="2,7,14,28", help="chain lengths (default 2,7,14,28)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma list (default all four)")
    p.add_argument("--repeats", type=int, default=3, help="runs per cell (median)")
    args = p.parse_args(argv)
    warnings.simplefilter("ignore", nb.GainWarning)
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    cells: dict = {}
    print(
        f"{'n':>3}  {'controller':<16} {'wall s/sim s':>12} {'cpu s/sim s':>11} {'steps/s':>9} {'rejected/s':>10} {'max|e1|/b':>9}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(s) for s in args.sizes.split(",")):
            path = Path(tmp) / f"chain{n}.urdf"
            path.write_text(serial_chain_urdf(n))
            for c in controllers:
                cell = cells[n, c] = _cell(path, c, args.duration, args.repeats)
                ok = "" if cell["status"] == "completed" else f"  {cell['status']}"
                print(
                    f"{n:>3}  {c:<16} {cell['wall']:>12.3f} {cell['cpu']:>11.3f} {cell['steps']:>9.0f} {cell['rejected']:>10.0f} "
                    f"{cell['e1']:>9.3f}{ok}",
                    flush=True,
                )
    for line in _ratios(cells):
        print(line)


if __name__ == "__main__":
    main()
