"""Reproduce the paper's Section IV through the Python API.

python examples/reproduce_paper.py            # 2 s per run (seconds); --duration 20 for the paper
"""

from __future__ import annotations

import argparse

from nlinkbln import paper


def main(duration: float = 2.0, out: str = "results-example", jobs: int | None = None) -> paper.Reproduction:
    """Run all cases for ``duration`` seconds each, write figures and report into ``out``."""
    rep = paper.reproduce(out, duration=duration, jobs=jobs, show_progress=False)
    print(paper.claims_table_markdown(rep.claims))
    print(f"{len(rep.results)} runs, {rep.wall_seconds:.1f} s wall; see {out}/REPORT.md")
    return rep


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--duration", type=float, default=2.0)
    p.add_argument("--out", default="results-example")
    a = p.parse_args()
    main(a.duration, a.out)
