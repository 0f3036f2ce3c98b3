"""A short command's start-up (issue 32: "a command that answers in a second"): what it imports and
how its figures are laid out. Structural facts only; the times are in the README, not in a test."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from nlinkbln import cli, plots
from nlinkbln._numba_cache import BLAS_MODULES, preload_blas

#: What a quiet --no-plots simulate has no use for (matplotlib, tqdm) and what scipy.linalg's package
#: drags in (numpy.f2py) when numba imports SciPy's BLAS tables its own way.
NOT_NEEDED = ("matplotlib", "tqdm", "scipy.linalg", "numpy.f2py", "trimesh", "yourdfpy")


def test_a_quiet_no_plots_simulate_imports_neither_matplotlib_nor_tqdm_nor_scipy_linalg(tmp_path: Path) -> None:
    code = (
        "import sys, json; from nlinkbln.cli import main\n"
        "rc = main(['simulate', '--robot', 'paper-2dof', '--duration', '0.01', '--no-plots', '--out', sys.argv[1]])\n"
        f"print(json.dumps([rc, sorted(m for m in {NOT_NEEDED!r} if m in sys.modules), "
        f"sorted(m for m in {BLAS_MODULES!r} if m in sys.modules)]))"
    )
    env = {**os.environ, "NLINKBLN_CACHE": str(tmp_path / "cache"), "NLINKBLN_NATIVE": "0"}
    runs = [
        subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / f"out{k}")],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
        for k in range(2)  # the first parses the URDF (its report is then kept): the second is the short command
    ]
    rc, loaded, blas = json.loads(runs[1].stdout.splitlines()[-1])
    assert rc == 0, runs[1].stderr
    assert loaded == [], runs[1].stderr
    assert blas == sorted(BLAS_MODULES)  # numba did load SciPy's BLAS tables: the kernels can call them
    assert (tmp_path / "out1" / "result.npz").is_file() and not list((tmp_path / "out1").glob("*.png"))


def test_numba_calls_blas_and_lapack_through_the_preloaded_tables() -> None:
    """In a fresh interpreter: np.dot and np.linalg.solve compiled by numba give numpy's answers
    with SciPy's tables loaded by the package, scipy.linalg's package not run; imported later, it
    works and shares the same modules."""
    code = (
        "import sys, numpy as np, numba, nlinkbln\n"
        "assert 'scipy.linalg' not in sys.modules and all(m in sys.modules for m in nlinkbln._numba_cache.BLAS_MODULES)\n"
        "f = numba.njit(lambda a, b: np.dot(a, b)); g = numba.njit(lambda a, b: np.linalg.solve(a, b))\n"
        "rng = np.random.default_rng(1); A = rng.normal(size=(5, 5)) + 5 * np.eye(5); b = rng.normal(size=5)\n"
        "assert np.allclose(f(A, b), A @ b, rtol=1e-14, atol=1e-14)\n"
        "assert np.allclose(A @ g(A, b), b, rtol=1e-12, atol=1e-12)\n"
        "assert 'scipy.linalg' not in sys.modules and 'numpy.f2py' not in sys.modules\n"
        "import scipy.linalg\n"
        "from scipy.linalg import cython_blas\n"
        "assert cython_blas is sys.modules['scipy.linalg.cython_blas']\n"
        "assert np.allclose(A @ scipy.linalg.solve(A, b), b)\n"
        "print('ok', nlinkbln._numba_cache.preload_blas())\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["ok", "[]"]  # once loaded (or once scipy.linalg is there), nothing more is done


def test_preload_does_nothing_once_the_tables_are_imported() -> None:
    assert all(m in sys.modules for m in BLAS_MODULES)  # this process imported nlinkbln
    assert preload_blas() == []


def _inside(box, canvas, tol: float = 1.0) -> bool:  # noqa: ANN001
    return (
        box.x0 >= canvas.x0 - tol
        and box.y0 >= canvas.y0 - tol
        and box.x1 <= canvas.x1 + tol
        and box.y1 <= canvas.y1 + tol
    )


def test_simulate_draws_its_figures_in_the_fixed_layout_with_every_label_on_the_canvas(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """ur5 (six panels, long joint names): no layout engine (the text is drawn once, at the save),
    each panel's tick labels and axis labels, the title and the legend inside the figure, the legend
    below the lowest panel's x label and the panels not overlapping."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from nlinkbln import _io

    saved: dict[str, object] = {}
    real = _io.save_figure

    def keep(fig, path, **kw):  # noqa: ANN001, ANN003, ANN202
        saved[Path(path).name] = fig
        return real(fig, path, **kw)

    monkeypatch.setattr(_io, "save_figure", keep)
    monkeypatch.setattr(cli, "_plot_jobs", lambda figures: 1)  # drawn here, where they are kept
    assert cli.main(["simulate", "--robot", "ur5", "--duration", "0.02", "--quiet", "--out", str(tmp_path)]) == 0
    assert sorted(saved) == ["error.png", "torque.png", "tracking.png", "weights.png"]
    for name, fig in saved.items():
        assert fig.get_layout_engine() is None, name
        renderer = FigureCanvasAgg(fig).get_renderer()
        canvas = fig.bbox
        panels = fig.axes
        for ax in panels:
            assert _inside(ax.get_tightbbox(renderer), canvas), (name, ax.get_ylabel())
        for upper, lower in zip(panels, panels[1:], strict=False):
            assert upper.get_position().y0 > lower.get_position().y1, name  # a gap between panels
        title = fig._suptitle.get_window_extent(renderer)
        assert _inside(title, canvas) and title.y0 >= panels[0].get_window_extent(renderer).y1 - 1, name
        for legend in fig.legends:
            box = legend.get_window_extent(renderer)
            xlabel = panels[-1].xaxis.label.get_window_extent(renderer)
            assert _inside(box, canvas) and box.y1 <= xlabel.y0 + 1, name


def test_an_unknown_layout_is_one_clear_error() -> None:
    with pytest.raises(ValueError, match="layout 'tight': expected one of constrained, fixed"):
        plots._figure(2, None, layout="tight")


def test_the_figures_drawn_by_two_forked_workers_are_the_ones_drawn_in_turn(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from nlinkbln.result import SimulationResult

    assert (
        cli.main(
            ["simulate", "--robot", "paper-2dof", "--duration", "0.02", "--no-plots", "--quiet", "--out", str(tmp_path)]
        )
        == 0
    )
    result = SimulationResult.load(tmp_path / "result.npz")
    files = {}
    for jobs in (1, 2):
        monkeypatch.setattr(cli, "_plot_jobs", lambda figures, jobs=jobs: jobs)
        out = tmp_path / f"jobs{jobs}"
        out.mkdir()
        cli._save_plots(result, out)
        files[jobs] = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
    assert sorted(files[1]) == ["error.png", "torque.png", "tracking.png", "weights.png"]
    assert files[2] == files[1]  # the same bytes: nothing depends on which process drew it
    assert cli._PLOT_RESULT == []  # the result is not held after the figures
