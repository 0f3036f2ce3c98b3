"""Every example runs with small arguments."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _load(name: str):  # noqa: ANN202
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_reproduce_paper(tmp_path: Path) -> None:
    rep = _load("reproduce_paper").main(duration=0.2, out=str(tmp_path), jobs=2)
    assert len(rep.results) == 15 and (tmp_path / "REPORT.md").is_file()


@pytest.mark.parametrize("controller", ["state-feedback", "model-based"])
def test_any_urdf(tmp_path: Path, prismatic_urdf: Path, controller: str) -> None:
    r = _load("any_urdf").main(str(prismatic_urdf), controller, 0.3, str(tmp_path))
    assert r.status == "completed" and (tmp_path / "error.png").is_file()


def test_record_motion(tmp_path: Path) -> None:
    info = _load("record_motion").main(duration=0.3, out=str(tmp_path / "m.html"))
    assert info["frames"] == 10 and (tmp_path / "m.html").stat().st_size == info["bytes"]


def test_chain_cost(capsys: pytest.CaptureFixture[str]) -> None:
    _load("chain_cost").main(["--duration", "0.1", "--sizes", "2,3", "--repeats", "1"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and lines[1].split()[0] == "2" and lines[2].split()[0] == "3"
    assert "completed" not in lines[1] and "step" not in lines[1]  # a failed run would name its status


def test_mujoco_loop(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("mujoco")
    tables = _load("mujoco_loop").main(["--duration", "0.1", "--robots", "ur5"])
    rows = tables["ur5"]
    assert [r["plant"] for r in rows] == ["simulate()", "pinocchio", "mujoco", "pinocchio", "mujoco"]
    assert all(r["status"] == "completed" and r["e1_over_b"] < 1 for r in rows)
    assert "dynamics agreement" in capsys.readouterr().out
