"""The reproduction: the pipeline on a short horizon, and the claim logic on constructed results."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln import paper as P
from nlinkbln.cli import main


def test_pipeline_short(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["reproduce", "--duration", "0.3", "--out", str(tmp_path), "--jobs", "2", "--quiet"])
    out = capsys.readouterr().out
    assert code == 0
    assert "| 1 |" in out and "| 5 |" in out
    for n in range(5, 15):
        assert (tmp_path / f"fig{n:02d}.png").stat().st_size > 5000
    rows = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert len(rows) == 15 and {r["case"] for r in rows} == {c.id for c in P.CASES}
    assert all(r["status"] == "completed" for r in rows)
    claims = json.loads((tmp_path / "claims.json").read_text())
    assert len(claims) == 5 and all(set(c) >= {"claim", "holds", "evidence"} for c in claims)
    assert all(isinstance(c["holds"], bool) for c in claims)
    report = (tmp_path / "REPORT.md").read_text()
    assert "## The five claims" in report and "fig06.png" in report and "tau inside X_tau" in report
    for c in P.CASES:
        assert nb.SimulationResult.load(tmp_path / "runs" / c.id / "result.npz").config["case"] == c.id
    # a second run reuses every finished run (same configuration)
    before = {c.id: (tmp_path / "runs" / c.id / "result.npz").stat().st_mtime_ns for c in P.CASES}
    assert main(["reproduce", "--duration", "0.3", "--out", str(tmp_path), "--quiet", "--format", "svg"]) == 0
    capsys.readouterr()
    after = {c.id: (tmp_path / "runs" / c.id / "result.npz").stat().st_mtime_ns for c in P.CASES}
    assert before == after and (tmp_path / "fig05.svg").is_file()


def _result(
    e1_peak: float,
    *,
    t_end: float = 20.0,
    ripple: float = 0.0,
    status: str = "completed",
    violated_at: float | None = None,
    b: float = 0.005,
) -> nb.SimulationResult:
    """A constructed result whose error peaks at e1_peak, with a 20 Hz ripple of given amplitude."""
    t = np.linspace(0, t_end, int(round(t_end * 1000)) + 1)
    e = e1_peak * np.exp(-t) + ripple * np.sin(2 * np.pi * 20 * t)
    if violated_at is not None:
        e = np.where(t >= violated_at, 1.5 * b, e)
    e1 = np.column_stack([e, 0.5 * e])
    z = np.zeros_like(e1)
    return nb.SimulationResult(
        t=t,
        q=e1,
        dq=z,
        qd=z,
        dqd=z,
        e1=e1,
        e2=z,
        tau=z,
        dtau=z,
        fdis=z,
        dq_hat=z,
        weight_norms=np.zeros((t.size, 0)),
        bound=np.full(2, b),
        status=status,
        t_end=t_end,
    )


def _all_holding() -> dict[str, nb.SimulationResult]:
    peaks = {"model-based": 0.001, "state-feedback": 0.002, "output-feedback": 0.003}
    res = {}
    for c in P.CASES:
        if c.constrained:
            peak = peaks[c.controller] * (0.5 if c.gain == 50 else 1.0)
            res[c.id] = _result(peak, ripple=1e-4 if c.gain == 5 else 1e-5)
        elif c.gain == 5:
            res[c.id] = _result(0.004, violated_at=0.5)
        else:
            res[c.id] = _result(0.0045)
    return res


def test_claims_hold_on_constructed_results() -> None:
    claims = P.check_claims(_all_holding())
    assert [c.holds for c in claims] == [True] * 5


@pytest.mark.parametrize(
    ("change", "broken"),
    [
        (lambda r: r.update({"sf-c-g5": _result(0.006)}), 0),  # a constrained run leaves the bound
        (lambda r: r.update({"of-c-g50": _result(0.001, status="diverged", t_end=3.0)}), 0),
        (lambda r: r.update({"mb-c-g5": _result(0.0025)}), 1),  # model-based no longer the best
        (lambda r: r.update({"sf-c-g50": _result(0.001, ripple=2e-4)}), 2),  # gain 50 more oscillatory
        (lambda r: r.update({"of-u-g5": _result(0.004)}), 3),  # unconstrained gain 5 stays inside
        (lambda r: r.update({"sf-u-g50": _result(0.0001)}), 3),  # unconstrained beats constrained
        (lambda r: r.update({"sf-c-g5-nodis": _result(0.0045)}), 4),  # the disturbance matters
    ],
)
def test_each_claim_can_fail(change, broken: int) -> None:  # noqa: ANN001
    res = _all_holding()
    change(res)
    holds = [c.holds for c in P.check_claims(res)]
    assert not holds[broken]


def test_missing_runs_do_not_hold() -> None:
    res = _all_holding()
    del res["of-c-g5"]
    assert not P.check_claims(res)[0].holds


def test_ripple_measures_oscillation() -> None:
    smooth, wavy = _result(0.002), _result(0.002, ripple=1e-4)
    assert P.ripple(smooth) < 1e-5 < P.ripple(wavy)
    assert P.ripple(wavy) == pytest.approx(1e-4 * np.sqrt(1.25 / 2), rel=0.05)


def test_bad_reproduce_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproduce", "--duration", "-1", "--out", "/tmp/x"]) == 2
    assert "duration must be a number > 0" in capsys.readouterr().err
    assert main(["reproduce", "--jobs", "0", "--out", "/tmp/x"]) == 2


def test_cache_key_follows_the_code(monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 9.4: a change of the package's source invalidates reused runs."""
    from nlinkbln.paper import cases

    case = cases.CASES[0]
    monkeypatch.setattr(cases, "source_hash", lambda: "aaaa")
    a = cases._case_key(case, 20.0, 1e-4)
    assert cases._case_key(case, 20.0, 1e-4) == a
    monkeypatch.setattr(cases, "source_hash", lambda: "bbbb")
    assert cases._case_key(case, 20.0, 1e-4) != a


def test_figures_start_when_their_runs_have_ended(tmp_path: Path) -> None:
    """Each figure is handed to the pool once, as soon as every run it draws is done, and a figure
    none of whose runs is in the reproduction is not drawn."""
    from nlinkbln.paper.figures import FIGURES, FigureTasks

    ids = [c.id for c in P.CASES if c.constrained]  # the unconstrained figures 11-14 have no run here
    tasks = FigureTasks(tmp_path / "figs", ids)
    done: set[str] = set()
    started: dict[int, frozenset[str]] = {}
    for cid in ids:
        done.add(cid)
        for _, (num, out, fmt, dpi) in tasks.ready(frozenset(done)):
            assert num not in started and (out, fmt, dpi) == (str(tmp_path / "figs"), "png", 200)
            started[num] = frozenset(done)
    assert set(started) == {n for n, (_, _, cases) in FIGURES.items() if any(c.constrained for c in cases)}
    for num, at in started.items():
        need = {c.id for c in FIGURES[num][2]}
        assert need <= at  # never before its runs
        assert not need <= at - {max(need & at, key=ids.index)}  # and no later than its last run
    assert tasks.ready(frozenset(done)) == []
    tasks.collect(str(tmp_path / "figs" / "fig06.png"))
    tasks.collect(None)
    tasks.collect(str(tmp_path / "figs" / "fig05.png"))
    assert [p.name for p in tasks.paths] == ["fig05.png", "fig06.png"]


def _follow_up(tag: str) -> tuple[str, int]:
    import os

    return tag, os.getppid()


class _After:
    def __init__(self) -> None:
        self.seen: list[frozenset[str]] = []
        self.values: list[tuple[str, int]] = []

    def ready(self, done: frozenset[str]) -> list:  # noqa: ANN001
        self.seen.append(done)
        return [(_follow_up, ("both",))] if len(done) == 2 else []

    def collect(self, value: tuple[str, int]) -> None:
        self.values.append(value)


def test_run_cases_runs_follow_up_work_in_its_pool(tmp_path: Path) -> None:
    """run_cases hands the follow-up tasks ``after`` gives as the runs end to its own workers
    (children of this process) and returns their values through ``after.collect``."""
    import os

    cases = [c for c in P.CASES if c.id in ("mb-c-g5", "sf-c-g5")]
    after = _After()
    results = P.run_cases(cases, tmp_path, jobs=2, duration=0.01, show_progress=False, after=after)
    assert set(results) == {"mb-c-g5", "sf-c-g5"} and all(r.status == "completed" for r in results.values())
    assert [len(d) for d in after.seen] == [1, 2] and after.seen[1] == frozenset(results)
    assert after.values == [("both", os.getpid())]
