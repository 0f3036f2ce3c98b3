"""The public API: exported names exist and every public function and method is documented."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

import nlinkbln as nb
from nlinkbln import cli, paper, plots, recording


def _public_callables():  # noqa: ANN202
    for mod in (nb, paper, plots, recording):
        for name in getattr(mod, "__all__", []):
            obj = getattr(mod, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                yield f"{mod.__name__}.{name}", obj
                if inspect.isclass(obj):
                    fields = set(getattr(obj, "__dataclass_fields__", {}))
                    for mname, m in vars(obj).items():
                        if mname.startswith("_") or mname in fields:  # a field's default is not a method
                            continue
                        if inspect.isfunction(m) or isinstance(m, (classmethod, property)):
                            yield f"{mod.__name__}.{name}.{mname}", m


def test_all_names_exist_and_version() -> None:
    import tomllib
    from importlib import metadata
    from pathlib import Path

    project = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    assert nb.__version__ == project["version"] == metadata.version("nlinkbln")
    for name in nb.__all__:
        assert hasattr(nb, name), name


def test_every_public_callable_has_a_docstring() -> None:
    missing = []
    for qualname, obj in _public_callables():
        target = obj.__func__ if isinstance(obj, classmethod) else (obj.fget if isinstance(obj, property) else obj)
        if not (inspect.getdoc(target) or "").strip():
            missing.append(qualname)
    assert missing == []


def test_every_cli_command_has_help() -> None:
    parser = cli._parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == {
        "simulate",
        "reproduce",
        "record",
        "check",
        "sweep",
        "robots",
        "info",
        "bench",
        "native",
    }
    for name, sp in sub.choices.items():
        for action in sp._actions:
            if action.dest not in ("help", "debug"):
                assert action.help, f"{name} {action.option_strings or action.dest}"


def test_an_unknown_kind_fails_at_construction() -> None:
    """Issue 19.12: a barrier, deadzone or reference kind without a kernel branch fell through to
    another kind's maths; now the class cannot be built."""
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class Odd(nb.LogBarrier):
        kind = 7

    class OddDeadzone(nb.LinearDeadzone):
        kind = 9

    class OddReference(nb.Sinusoid):
        kind = 4

    for make, what in ((lambda: Odd(0.01), "barrier"), (lambda: OddDeadzone(), "deadzone"),
                       (lambda: OddReference(), "reference")):  # fmt: skip
        with pytest.raises(nb.ConfigurationError, match=f"{what} kind .* has no branch in the kernels"):
            make()


def test_a_strided_array_has_no_address() -> None:
    """Issue 19.13: address() of a strided view read the base's memory (a[1] of a[::2] gave a[1])."""
    from numba import njit
    from numba.core.errors import TypingError

    from nlinkbln._records import address

    @njit
    def second(a):
        return address(a)[1]

    assert second(np.arange(4.0)) == 1.0
    with pytest.raises(TypingError, match="needs a C-contiguous array"):
        second(np.arange(8.0)[::2])


def test_messages_name_the_right_thing(paper_robot: nb.RobotModel) -> None:
    """Issue 19.14."""
    with pytest.raises(nb.ConfigurationError, match="^kd must be > 0"):
        nb.simulate(nb.Plant(paper_robot), nb.PDGravity(kd=-1.0), duration=0.01)
    assert "tan" in type(nb.StateFeedback()).constrained.__doc__
    import sys

    sim = sys.modules["nlinkbln.simulate"]  # the module (nb.simulate is the function)
    assert "Dormand-Prince 5(4) by\ndefault" in sim.__doc__ and "fixed-step RK4 (" in sim.__doc__
