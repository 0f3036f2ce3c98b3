"""The public API: exported names exist and every public function and method is documented."""

from __future__ import annotations

import inspect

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
    assert nb.__version__ == "0.1.0"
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
    assert set(sub.choices) == {"simulate", "reproduce", "record", "check", "sweep", "robots", "info", "bench"}
    for name, sp in sub.choices.items():
        for action in sp._actions:
            if action.dest not in ("help", "debug"):
                assert action.help, f"{name} {action.option_strings or action.dest}"
