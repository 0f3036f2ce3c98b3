"""Figs. 5-14 of the paper, drawn from the runs (in parallel processes)."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from .._io import pool_results, save_figure
from ..exceptions import ConfigurationError
from ..result import SimulationResult
from .cases import KINDS, PaperCase

# ---------------------------------------------------------------------- figures
FIGURES: dict[int, tuple[str, str, tuple[PaperCase, ...]]] = {
    5: (
        "tracking",
        "Fig. 5: tracking, constrained, k1 = k2 = 5, K2 = diag(5, 5)",
        tuple(PaperCase(k, True, 5.0) for k in KINDS),
    ),
    6: ("error", "Fig. 6: error, constrained, gain 5", tuple(PaperCase(k, True, 5.0) for k in KINDS)),
    7: ("torque", "Fig. 7: torque inputs, constrained, gain 5", tuple(PaperCase(k, True, 5.0) for k in KINDS)),
    8: (
        "weights",
        "Fig. 8: norms of the RBF network weights, constrained, gain 5",
        tuple(PaperCase(k, True, 5.0) for k in KINDS[1:]),
    ),
    9: (
        "tracking",
        "Fig. 9: tracking, constrained, k1 = k2 = 50, K2 = diag(50, 50)",
        tuple(PaperCase(k, True, 50.0) for k in KINDS),
    ),
    10: ("error", "Fig. 10: error, constrained, gain 50", tuple(PaperCase(k, True, 50.0) for k in KINDS)),
    11: ("tracking", "Fig. 11: tracking, unconstrained, gain 5", tuple(PaperCase(k, False, 5.0) for k in KINDS[1:])),
    12: ("error", "Fig. 12: error, unconstrained, gain 5", tuple(PaperCase(k, False, 5.0) for k in KINDS[1:])),
    13: ("tracking", "Fig. 13: tracking, unconstrained, gain 50", tuple(PaperCase(k, False, 50.0) for k in KINDS[1:])),
    14: ("error", "Fig. 14: error, unconstrained, gain 50", tuple(PaperCase(k, False, 50.0) for k in KINDS[1:])),
}


def _draw_figure(results: Mapping[str, SimulationResult], num: int, out: Path, fmt: str, dpi: int) -> Path | None:
    from .. import plots

    kind, title, cases = FIGURES[num]
    draw = {
        "tracking": plots.plot_tracking,
        "error": plots.plot_error,
        "torque": plots.plot_torque,
        "weights": plots.plot_weight_norms,
    }[kind]
    present = [c for c in cases if c.id in results]
    if not present:
        return None
    fig = draw([results[c.id] for c in present], [c.label for c in present], title=title)
    path = out / f"fig{num:02d}.{fmt}"
    save_figure(fig, Path(path), dpi=dpi)
    return path


_FIG_RESULTS: Mapping[str, SimulationResult] = {}


def _figure_worker(args: tuple[int, str, str, int]) -> str | None:
    num, out, fmt, dpi = args
    path = _draw_figure(_FIG_RESULTS, num, Path(out), fmt, dpi)
    return None if path is None else str(path)


_LOADED: dict[str, SimulationResult] = {}


def _figure_from_disk(num: int, out: str, fmt: str, dpi: int) -> str | None:
    """Figure ``num`` from the runs saved under ``out/runs`` (a pool worker's task: each run is
    read once per worker, whichever figure needs it first)."""
    runs = Path(out) / "runs"
    for case in FIGURES[num][2]:
        path = runs / case.id / "result.npz"
        if case.id not in _LOADED and path.is_file():
            _LOADED[case.id] = SimulationResult.load(path)
    path = _draw_figure(_LOADED, num, Path(out), fmt, dpi)
    return None if path is None else str(path)


class FigureTasks:
    """The figures as tasks for :func:`nlinkbln.paper.cases.run_cases`'s pool: each figure
    starts as soon as the runs it draws have ended (``ready``), drawn from their saved results in
    a worker; ``paths`` are the files written, in the figures' order."""

    def __init__(self, out: Path, case_ids: Iterable[str], *, fmt: str = "png", dpi: int = 200) -> None:
        if fmt not in ("png", "pdf", "svg"):
            raise ConfigurationError(f"figure format must be png, pdf or svg, got {fmt!r}")
        Path(out).mkdir(parents=True, exist_ok=True)
        ids = set(case_ids)
        self.out, self.fmt, self.dpi = str(out), fmt, dpi
        # a figure waits for its cases among those run (one with none of them is not drawn)
        self._waiting = {n: {c.id for c in FIGURES[n][2]} & ids for n in FIGURES}
        self._waiting = {n: need for n, need in self._waiting.items() if need}
        self._written: list[str] = []

    def ready(self, done: frozenset[str]) -> list[tuple[Callable[..., Any], tuple[Any, ...]]]:
        """The tasks of the figures whose runs are all in ``done`` (each figure once)."""
        now = [n for n, need in self._waiting.items() if need <= done]
        for n in now:
            del self._waiting[n]
        return [(_figure_from_disk, (n, self.out, self.fmt, self.dpi)) for n in now]

    def collect(self, path: str | None) -> None:
        """A figure task's return value: the path it wrote (None: nothing to draw)."""
        if path is not None:
            self._written.append(path)

    @property
    def paths(self) -> list[Path]:
        """The figures written so far, in the order of :data:`FIGURES`."""
        return [Path(p) for p in sorted(self._written)]


def make_figures(
    results: Mapping[str, SimulationResult], out: Path, *, fmt: str = "png", dpi: int = 200, jobs: int = 1
) -> list[Path]:
    """Write ``fig05.<fmt>`` ... ``fig14.<fmt>`` into ``out`` (in ``jobs`` forked processes)."""
    global _FIG_RESULTS

    if fmt not in ("png", "pdf", "svg"):
        raise ConfigurationError(f"figure format must be png, pdf or svg, got {fmt!r}")
    out.mkdir(parents=True, exist_ok=True)
    nums = list(FIGURES)
    if jobs > 1 and "fork" in mp.get_all_start_methods():
        _FIG_RESULTS = results  # the forked workers inherit it: nothing is pickled
        try:
            tasks = [(n, str(out), fmt, dpi) for n in nums]
            done = list(pool_results(mp.get_context("fork"), min(jobs, len(nums)), _figure_worker, tasks))
        finally:
            _FIG_RESULTS = {}
        return [Path(p) for p in done if p is not None]
    paths = [_draw_figure(results, n, out, fmt, dpi) for n in nums]
    return [p for p in paths if p is not None]
