"""Simulate the paper arm and record the motion as a standalone HTML file (meshcat).

python examples/record_motion.py && xdg-open motion.html
"""

from __future__ import annotations

import nlinkbln as nb
from nlinkbln.recording import record


def main(duration: float = 2.0, out: str = "motion.html") -> dict:
    """Run output feedback for ``duration`` seconds and write ``out``."""
    plant = nb.Plant(nb.load_robot("paper-2dof"))
    result = nb.simulate(plant, nb.OutputFeedback(), duration=duration, metadata={"label": "output-feedback"})
    info = record(result, out, fps=30)
    print(f"wrote {out}: {info['frames']} frames, {info['bytes'] / 1e6:.2f} MB in {info['seconds']:.1f} s")
    return info


if __name__ == "__main__":
    main()
