"""The paper's Section IV: its cases, figures 5-14, the summary table and the five claims.

``reproduce()`` runs the 12 cases {model-based, state feedback, output feedback} x
{constrained, unconstrained} x {gain 5, gain 50} on the paper arm over [0, 20] s, plus the
three constrained gain-5 cases without the disturbance (the evidence for claim 5), in
parallel processes, and writes figures, ``summary.csv``, ``claims.json``, ``REPORT.md`` and
every run's ``result.npz`` (reused on the next call when its configuration is unchanged).

Modules: :mod:`.cases` (settings, the runs), :mod:`.claims`, :mod:`.figures`, :mod:`.report`.
"""

from .cases import (
    _SHORT,
    BOUND,
    CASES,
    CHOICES,
    DT,
    DURATION,
    GAINS,
    INTEGRATOR,
    KINDS,
    PaperCase,
    _case_key,
    paper_controller,
    paper_plant,
    run_case,
    run_cases,
)
from .claims import Claim, check_claims, ripple
from .figures import FIGURES, make_figures
from .report import (
    Reproduction,
    claims_table_markdown,
    reproduce,
    summary_rows,
    write_report,
    write_summary_csv,
)

__all__ = [
    "CASES",
    "Claim",
    "PaperCase",
    "Reproduction",
    "check_claims",
    "make_figures",
    "paper_controller",
    "paper_plant",
    "reproduce",
    "ripple",
]
