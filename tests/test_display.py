"""Rich display: results, experiments, check tables and recordings in a notebook (issue 31)."""

from __future__ import annotations

import base64
import dataclasses
import html
import io
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln import _display
from nlinkbln.check import CheckRow, CheckTable, check, format_table
from nlinkbln.notebook import show
from nlinkbln.recording import record

HOSTILE = '<script>alert("x")</script><img src=x onerror=alert(1)>&amp;"\''
#: The elements the display writes; a hostile name must not add one.
OURS = {"style", "div", "b", "span", "table", "thead", "tbody", "tr", "th", "td", "img", "iframe", "a"}


class _Tags(HTMLParser):
    """Every start tag and its attributes; the text of each cell."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.cells: list[str] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))
        if tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.cells.append("".join(self._cell))
            self._cell = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def _parse(markup: str) -> _Tags:
    p = _Tags()
    p.feed(markup)
    p.close()
    return p


@pytest.fixture(scope="module")
def run() -> nb.SimulationResult:
    return nb.simulate(nb.Plant(nb.load_robot("paper-2dof")), nb.StateFeedback(), duration=0.5,
                       metadata={"label": "state-feedback"})  # fmt: skip


def test_a_result_prints_one_line_and_names_its_worst_joint(run: nb.SimulationResult) -> None:
    text = repr(run)
    ratio = np.abs(run.e1).max(axis=0) / run.bound
    worst = run.joint_names[int(np.argmax(ratio))]
    assert "\n" not in text and len(text) < 200, text  # was the dataclass repr: every array, 10 KB
    assert text.startswith("<SimulationResult completed: state-feedback on paper-2dof, 2 joints, 501 samples")
    assert f"max |e1|/b = {ratio.max():.3g} (joint {worst!r})" in text
    crafted = dataclasses.replace(run, bound=np.ones(5))  # arrays that disagree: still one line, no traceback
    assert repr(crafted) == text.partition("; max")[0] + ">"


def test_a_result_draws_its_metrics_and_an_error_plot(run: nb.SimulationResult) -> None:
    from PIL import Image

    page = _parse(run._repr_html_())
    cells = page.cells
    rows = [cells[i : i + 4] for i in range(4, len(cells), 4)]
    assert cells[:4] == ["joint", "max |e1|/b", "max |tau|/limit", "saturated"]
    assert [r[0] for r in rows] == run.joint_names
    lim, tau = run.effort_limits(), np.abs(run.tau).max(axis=0)
    for i, r in enumerate(rows):
        assert float(r[1]) == pytest.approx(np.abs(run.e1[:, i]).max() / run.bound[i], rel=1e-2)
        share, over_lim = r[2].split(" (")
        assert float(share) == pytest.approx(tau[i] / lim[i], rel=1e-2)
        assert over_lim == f"{tau[i]:.4g} / {lim[i]:.4g})"
        assert r[3] == f"{100 * run.saturated_fraction()[i]:.1f} %"
    (img,) = [a for t, a in page.tags if t == "img"]
    png = Image.open(io.BytesIO(base64.b64decode(img["src"].removeprefix("data:image/png;base64,"))))
    assert png.format == "PNG" and png.size == (480, 144)  # 6 x 1.8 in at 80 dpi


def test_an_early_end_says_why_and_a_result_without_samples_draws_no_plot(run: nb.SimulationResult) -> None:
    cut = dataclasses.replace(run, status="constraint_violated", message="|e1| reached b on joint 'q1' at t = 0.1 s")
    markup = cut._repr_html_()
    assert "constraint_violated" in markup and html.escape(cut.message) in markup
    empty = dataclasses.replace(run, **{k: getattr(run, k)[:0] for k in ("t", "q", "dq", "qd", "dqd", "e1", "e2",
                                        "tau", "dtau", "fdis", "dq_hat", "weight_norms")})  # fmt: skip
    page = _parse(empty._repr_html_())
    assert not [t for t, _ in page.tags if t == "img"] and "n/a" in page.cells
    assert "0 samples" in repr(empty) and "max |e1|" not in repr(empty)


def _no_hostile_markup(markup: str) -> None:
    """A hostile string reaches the page only as text: no element or attribute of its own."""
    page = _parse(markup)
    assert {t for t, _ in page.tags} <= OURS, {t for t, _ in page.tags} - OURS
    assert not [a for _, attrs in page.tags for a in attrs if a.startswith("on")]
    assert HOSTILE not in markup and html.escape(HOSTILE, quote=True) in markup


def test_hostile_names_reach_a_result_page_only_as_text(run: nb.SimulationResult) -> None:
    bad = dataclasses.replace(run, joint_names=[HOSTILE, "q2"], message=HOSTILE, status="diverged",
                              config={**run.config, "label": HOSTILE})  # fmt: skip
    markup = bad._repr_html_()
    _no_hostile_markup(markup)
    assert HOSTILE in _parse(markup).cells  # shown as the text it is


def test_an_experiment_prints_one_line_and_draws_what_describe_says() -> None:
    exp = nb.Experiment.for_robot("paper-2dof", controller="output-feedback")
    text = repr(exp)
    assert text == "<Experiment 'paper-2dof': output-feedback, 20 s, rk4; describe() and to_toml() say the rest>"
    cells = _parse(exp._repr_html_()).cells
    table = dict(zip(cells[2::2], cells[3::2], strict=True))
    assert table["robot"] == "paper-2dof" and table["duration"] == "20 s, rk4 integrator"
    rows = exp.describe_rows()
    assert [(k, table[k]) for k, _ in rows] == rows
    # describe() is the same rows in one line, so the table says exactly what it says
    assert exp.describe() == (
        f"output-feedback: b = {table['bound b']}; {table['gains']}; {table['adaptation']}; "
        f"observer {table['observer']}; {table['deadzone']}; disturbance {table['disturbance']}; "
        f"reference {table['reference']}"
    )
    assert "observer eps = 0.0005" in exp.describe()


def test_hostile_names_reach_an_experiment_page_only_as_text() -> None:
    exp = dataclasses.replace(nb.Experiment(), robot=HOSTILE, chain=HOSTILE)
    _no_hostile_markup(exp._repr_html_())


def _row(robot: str, controller: str, passed: bool, message: str = "") -> CheckRow:
    return CheckRow(robot, controller, 2, "completed" if passed else "diverged", 0.1 if passed else 3.0, 0.5, 0.0,
                    1.25, message)  # fmt: skip


def test_a_check_table_prints_the_cli_table_and_draws_one_row_per_run() -> None:
    rows = CheckTable([_row("paper-2dof", "pd", True), _row(HOSTILE, HOSTILE, False, HOSTILE)])
    assert str(rows) == repr(rows) == format_table(rows) and not rows.passed
    markup = rows._repr_html_()
    _no_hostile_markup(markup)
    cells = _parse(markup).cells
    assert cells[:4] == ["robot", "controller", "n", "status"] and len(cells) == 3 * 9
    assert cells[9:18] == ["paper-2dof", "pd", "2", "completed", "0.1", "0.5", "0", "1.2", "yes"]
    assert cells[18:21] == [HOSTILE, HOSTILE, "2"] and cells[-1] == "NO"
    assert "1 of 2 pass" in markup


def test_check_returns_a_check_table(monkeypatch: pytest.MonkeyPatch) -> None:
    rows = check(["<no such robot>"], controllers=("pd",), duration=0.1, jobs=1)
    assert isinstance(rows, CheckTable) and isinstance(rows, list) and len(rows) == 1
    assert rows[0].status == "error" and "&lt;no such robot&gt;" in rows._repr_html_()
    monkeypatch.setitem(sys.modules, "pandas", None)  # pandas is not a dependency
    with pytest.raises(ImportError, match="to_pandas needs pandas, which is not installed; pip install pandas"):
        rows.to_pandas()


def test_a_check_table_as_a_dataframe() -> None:
    pytest.importorskip("pandas")
    df = CheckTable([_row("a", "pd", True), _row("b", "pd", False)]).to_pandas()
    assert list(df["robot"]) == ["a", "b"] and list(df["passed"]) == [True, False]


@pytest.fixture(scope="module")
def recorded(run: nb.SimulationResult, tmp_path_factory: pytest.TempPathFactory) -> _display.Recording:
    return record(run, tmp_path_factory.mktemp("rec") / "motion.html", fps=10)


def _srcdoc(markup: str) -> str:
    (frame,) = [a for t, a in _parse(markup).tags if t == "iframe"]
    assert frame["sandbox"] == "allow-scripts"  # its scripts run, in an origin of their own
    return str(frame["srcdoc"])


def test_a_recording_shows_itself_inline_whole(recorded: _display.Recording) -> None:
    page = recorded.path.read_text(encoding="utf-8")
    assert recorded["bytes"] == len(page.encode()) and recorded["frames"] == 6
    markup = recorded._repr_html_()
    assert _srcdoc(markup) == page  # the whole file, escaped once and given back exactly
    assert markup.count("<") == 2  # the iframe opens and closes; nothing of the page is raw markup
    assert repr(recorded).startswith(f"Recording({str(recorded.path)!r}, {{'frames': 6")


def test_a_recording_above_the_limit_offers_its_file(recorded: _display.Recording) -> None:
    big = _display.Recording(recorded.path, dict(recorded), max_inline_bytes=recorded["bytes"] - 1)
    markup = big._repr_html_()
    assert "<iframe" not in markup
    mb = recorded["bytes"] / 1e6
    assert f"the recording is {mb:.1f} MB, above the inline limit of {(recorded['bytes'] - 1) / 1e6:.1f} MB" in markup
    (link,) = [a for t, a in _parse(markup).tags if t == "a"]
    assert link["href"] == recorded.path.as_uri()


def test_show_displays_the_recording_and_leaves_no_file(
    run: nb.SimulationResult, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    shown: list[str] = []
    show(run, display=lambda obj: shown.append(obj._repr_html_()), fps=10)
    (markup,) = shown
    page = _srcdoc(markup)
    assert page.startswith("<!DOCTYPE html>") and "nlinkbln: state-feedback on paper-2dof" in page
    assert list(tmp_path.iterdir()) == []  # nothing beside the notebook
    shown.clear()
    show(run, display=lambda obj: shown.append(obj._repr_html_()), fps=10, max_inline_bytes=1000)
    (kept,) = list(tmp_path.iterdir())
    assert kept.name == "nlinkbln-recording-1.html" and "<iframe" not in shown[0]
    assert re.search(r'href="nlinkbln-recording-1.html"', shown[0])
    assert kept.read_text(encoding="utf-8").startswith("<!DOCTYPE html>")


def test_show_outside_a_notebook_writes_the_file_and_says_where(
    run: nb.SimulationResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.html"
    show(run, out=out, fps=10)
    assert out.is_file() and capsys.readouterr().out.startswith(f"recording written to {out} (")
    with pytest.raises(nb.ConfigurationError, match="max_inline_bytes must be a whole number of bytes >= 0, got -1"):
        show(run, max_inline_bytes=-1)


def test_result_show_is_the_notebook_show(
    run: nb.SimulationResult, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``result.show()`` draws what ``nlinkbln.notebook.show(result)`` draws (the same page in the
    iframe, no file left); above its limit it says so and offers the kept file; a video's options
    or a non-HTML ``out`` are one ConfigurationError."""
    monkeypatch.chdir(tmp_path)
    shown: list[str] = []
    run.show(display=lambda obj: shown.append(obj._repr_html_()), fps=10)
    show(run, display=lambda obj: shown.append(obj._repr_html_()), fps=10)
    method, function = (_srcdoc(m) for m in shown)
    title = re.compile(r"<title>(.*?)</title>")
    assert title.search(method).group(1) == title.search(function).group(1) == "nlinkbln: state-feedback on paper-2dof"  # type: ignore[union-attr]
    assert len(method) == len(function)  # the same page (but for the meshcat objects' random ids)
    assert method.startswith("<!DOCTYPE html>") and list(tmp_path.iterdir()) == []
    shown.clear()
    run.show(display=lambda obj: shown.append(obj._repr_html_()), fps=10, max_inline_bytes=1000)
    (kept,) = list(tmp_path.iterdir())
    assert "<iframe" not in shown[0] and "above the inline limit of 0.0 MB" in shown[0]
    assert re.search(rf'href="{kept.name}"', shown[0])
    for bad in ({"size": (320, 180)}, {"progress": True}, {"out": tmp_path / "m.mp4"}):
        with pytest.raises(nb.ConfigurationError, match="show draws the HTML recording"):
            run.show(**bad)  # type: ignore[arg-type]


def test_record_takes_the_options_of_the_recorder() -> None:
    """``nlinkbln.recording.record`` (a result or its path) and the recorder it hands the result
    to (``_recorder.record_result``, which ``result.show()`` uses) take the same options with the
    same defaults; ``recording_html`` and ``page_of`` too."""
    import inspect

    from nlinkbln import _recorder, recording

    def options(f: object, drop: set[str]) -> list[tuple[str, object]]:
        return [(p.name, p.default) for p in inspect.signature(f).parameters.values() if p.name not in drop]  # type: ignore[arg-type]

    assert options(recording.record, {"result"}) == options(_recorder.record_result, {"res", "where"})
    assert options(recording.recording_html, {"result"}) == options(_recorder.page_of, {"res", "where"})


def test_the_recorder_reads_no_result_module() -> None:
    """The import cycle result -> recording -> result is gone by design: the recorder
    (``result.show()``'s) imports no module that imports ``nlinkbln.result``, anywhere in it."""
    from test_house import import_graph

    g = import_graph()
    seen, todo = set(), ["nlinkbln._recorder"]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo.extend(g[m])
    assert "nlinkbln.result" not in seen and "nlinkbln._recorder" in g["nlinkbln.result"]
