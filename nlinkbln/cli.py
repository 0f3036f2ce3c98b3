"""The ``nlinkbln`` command line: simulate, reproduce, record, robots, info, bench.

Exit codes: 0 completed; 2 bad input (one line on stderr; ``--debug`` shows the traceback);
3 a run ended early (constraint_violated, diverged, step_too_small, step_failed or max_steps_reached), with
the status and the reason on one line (sweep: some point failed with an error); 130 interrupted (Ctrl-C; what
was computed is saved), 143 and 129 the same after SIGTERM and SIGHUP (128 + the signal).

An experiment file, sweep file or flag that names ``module:Class`` runs that module's code; each such
module is announced on stderr, and ``--no-import`` (or ``NLINKBLN_NO_IMPORT=1``) refuses them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ._checks import output_dir
from .barriers import BARRIERS
from .exceptions import ConfigurationError, NlinkblnError
from .result import EARLY_END

EXIT_ERROR = 2
EXIT_EARLY = 3
EXIT_INTERRUPTED = 130
_EXIT_CODES = """exit codes:
  0    completed
  2    bad input (one line on stderr)
  3    the run ended early: constraint_violated, diverged, step_too_small, step_failed or max_steps_reached
       (sweep: some point failed with an error; see points.csv's error column)
  130  interrupted (Ctrl-C); the result computed so far is saved (status interrupted)
  143  the same after SIGTERM, 129 after SIGHUP (128 + the signal)

code: a controller, reference, deadzone or barrier named module:Class (by a flag, an experiment
file or a sweep axis) imports that module and runs its code. Each one is named on stderr with its
file; --no-import or NLINKBLN_NO_IMPORT=1 refuses them. A module is looked up among the installed
packages first and in the working folder last."""

_EXAMPLES = {
    "simulate": """examples:
  nlinkbln simulate --robot paper-2dof --controller output-feedback --out run/
  nlinkbln simulate --robot ur5 --controller state-feedback --duration 5 --out ur5/
  nlinkbln simulate --robot panda --lock panda_finger_joint1 --lock panda_finger_joint2 --out panda/
  nlinkbln simulate --robot my_arm.urdf --print-config > exp.toml   # edit, then:
  nlinkbln simulate --config exp.toml --out run/ --record""",
    "reproduce": """examples:
  nlinkbln reproduce                       # all cases, 20 s each, into results/
  nlinkbln reproduce --duration 2 --out quick/ --format pdf
  nlinkbln reproduce --strict              # exit 1 if a claim does not hold""",
    "record": """examples:
  nlinkbln record run/result.npz --out run/motion.html
  nlinkbln record results/runs/of-c-g5/result.npz --out of.html --fps 25 --speed 0.5""",
    "robots": "example:\n  nlinkbln robots",
    "info": "examples:\n  nlinkbln info paper-2dof\n  nlinkbln info panda --lock panda_finger_joint1 --lock panda_finger_joint2",
    "bench": "examples:\n  nlinkbln bench\n  nlinkbln bench --json --repeats 7",
    "native": "examples:\n  nlinkbln native            # build it (if needed) and say where\n  nlinkbln native --status",
    "sweep": """examples:
  nlinkbln sweep --robot paper-2dof --controller state-feedback --duration 1 \\
      --grid controller.k1=2,5 --grid controller.barrier.b=0.005,0.01 --out sweep/
  nlinkbln sweep my_sweep.toml --out sweep/     # keys: robot, controller, config, duration, seeds, [grid]
re-running skips the points already done (same configuration and code)""",
    "check": "examples:\n  nlinkbln check ur5 panda\n  nlinkbln check --all\n  nlinkbln check my_arm.urdf --duration 5"
    "\n\nexit code 0 when every run passes, 3 when some do not",
}


#: What --controller takes (the registry's names, read when the parser is built).
_KINDS_HELP = "model-based, state-feedback, output-feedback, pd, or module:Class for a controller of yours"


def _per_joint_list(text: str) -> Any:
    """'5' -> 5.0, '1,2,3' -> [1.0, 2.0, 3.0] (a single value means every joint)."""
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or comma-separated numbers, got {text!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError(f"expected a number or comma-separated numbers, got {text!r}")
    return vals[0] if len(vals) == 1 else vals


def _bound_arg(text: str) -> Any:
    """``--bound``: numbers (see :func:`_per_joint_list`) or ``joint-limits``."""
    return "joint-limits" if text.strip() == "joint-limits" else _per_joint_list(text)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, like the rest of the CLI."""

    def error(self, message: str) -> Any:  # type: ignore[override]
        self.exit(EXIT_ERROR, f"nlinkbln: error: {message} (see '{self.prog} --help')\n")


def _parser() -> argparse.ArgumentParser:
    from ._version import __version__

    p = _Parser(
        prog="nlinkbln",
        description="Adaptive NN control of n-link manipulators with input deadzone and a barrier-Lyapunov "
        "constraint on the tracking error (He, David, Yin, Sun, IEEE TSMC 2016).",
        epilog=_EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"nlinkbln {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks instead of one-line errors")
    p.add_argument(
        "--no-import", action="store_true",
        help="refuse to import code that a file or flag names as module:Class (= NLINKBLN_NO_IMPORT=1)",
    )  # fmt: skip
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def add(name: str, help_: str) -> argparse.ArgumentParser:
        """A subcommand's parser, with its examples (and for simulate the exit codes) as epilog."""
        sp = sub.add_parser(
            name,
            help=help_,
            description=help_,
            epilog=_EXAMPLES[name] + ("\n\n" + _EXIT_CODES if name in ("simulate", "sweep") else ""),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        sp.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        sp.add_argument(
            "--no-import", action="store_true", default=argparse.SUPPRESS,
            help="refuse to import code that a file or flag names as module:Class (= NLINKBLN_NO_IMPORT=1)",
        )  # fmt: skip
        return sp

    _add_simulate(add)
    _add_reproduce(add)
    _add_record(add)
    _add_check(add)
    _add_sweep(add)
    _add_robots_and_info(add)
    _add_bench(add)
    nat = add("native", "compile the optional Pinocchio shim (once, about 2 minutes) that makes runs faster")
    nat.add_argument("--status", action="store_true", help="only say whether runs use it")
    return p


def _add_simulate(add: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """``nlinkbln simulate``'s options."""
    s = add("simulate", "simulate one controlled run and write result.npz, summary.json and plots")
    s.add_argument("--robot", help="built-in name, example-robot-data name or URDF path (default: paper-2dof)")
    s.add_argument(
        "--controller",
        metavar="KIND",
        help=f"controller (default: state-feedback): {_KINDS_HELP}",
    )
    s.add_argument(
        "--barrier",
        metavar="KIND",
        help=f"barrier V1 on e1: {', '.join(sorted(BARRIERS))}, or module:Class for one of yours (default: log for "
        "the BLF controllers; quadratic = unconstrained)",
    )
    s.add_argument(
        "--unconstrained", action="store_true", help="quadratic V1 instead of the log barrier (= --barrier quadratic)"
    )
    s.add_argument(
        "--bound", type=_bound_arg, metavar="B",
        help="bound b on |e1| (one value or per joint), or joint-limits: keep q inside the URDF's joint ranges "
        "(a time-varying asymmetric barrier; joints without limits keep b)",
    )  # fmt: skip
    s.add_argument(
        "--velocity-limits",
        action="store_true",
        help="keep every |q'| below its URDF velocity (model-based: a barrier on e2; state and output feedback: "
        "on e2' M e2; sized from the reference; a reference too fast for the margin is refused)",
    )
    s.add_argument(
        "--intersect-bound", type=_per_joint_list, metavar="B",
        help="with --bound joint-limits: also keep |e1| within B (a smooth minimum of the range's sides and B)",
    )  # fmt: skip
    s.add_argument(
        "--rho0", type=_per_joint_list, metavar="R0",
        help="with --barrier prescribed: rho(0), the bound at the start (default: max(b, 2 |e1(0)|, rho_inf))",
    )  # fmt: skip
    s.add_argument(
        "--rho-inf", type=_per_joint_list, metavar="RINF",
        help="with --barrier prescribed: rho's limit as t -> inf (default b / 5)",
    )  # fmt: skip
    s.add_argument(
        "--decay", type=_per_joint_list, metavar="L",
        help="with --barrier prescribed: the rate l of rho(t) = (rho0 - rho_inf) exp(-l t) + rho_inf [1/s] "
        "(default k1 / 8)",
    )  # fmt: skip
    s.add_argument("--k1", type=_per_joint_list, metavar="K", help="gains k_i of alpha (PD: kp)")
    s.add_argument("--k2", type=_per_joint_list, metavar="K", help="K2 = diag(K) (PD: kd)")
    s.add_argument(
        "--deadzone", metavar="KIND",
        help="input deadzone: paper, linear (the defaults' breakpoints), none, or module:Class for one of yours",
    )  # fmt: skip
    s.add_argument(
        "--reference", metavar="KIND",
        help="reference trajectory: a registered kind (sinusoid, quintic; the task-space paths circle, line, figure8, "
        "poses; yours), or module:Class for one of yours; the run then starts on it",
    )  # fmt: skip
    _add_task_space(s)
    s.add_argument("--disturbance", choices=["paper", "none"], help="external disturbance")
    s.add_argument(
        "--no-saturation",
        action="store_true",
        help="do not clip the torque each joint receives at its URDF effort limit (on by default)",
    )
    s.add_argument("--duration", type=float, metavar="T", help="simulated time [s]")
    s.add_argument(
        "--integrator",
        choices=["adaptive", "rk4"],
        help="error-controlled Dormand-Prince 5(4) (default for URDFs) or fixed-step RK4 (paper-2dof's default)",
    )
    s.add_argument("--dt", type=float, help="RK4 step, or the adaptive integrator's first step [s] (default 1e-4)")
    s.add_argument("--rtol", type=float, help="relative tolerance of the adaptive integrator (default 1e-6)")
    s.add_argument("--atol", type=float, help="absolute tolerance of the adaptive integrator (default 1e-8)")
    s.add_argument("--q0", type=_per_joint_list, metavar="Q1,Q2,...", help="initial joint positions")
    s.add_argument("--lock", action="append", default=None, metavar="JOINTS", help=_LOCK_HELP)
    s.add_argument(
        "--unlock",
        action="append",
        default=None,
        metavar="JOINTS",
        help="keep joints free that the defaults lock (names, comma lists or glob patterns; repeatable)",
    )
    s.add_argument("--chain", metavar="[BASE_LINK:]TIP_LINK", help=_CHAIN_HELP)
    _add_files(s)
    s.add_argument("--config", type=Path, metavar="FILE", help="experiment TOML; the flags above override it")
    s.add_argument("--print-config", action="store_true", help="print the resolved configuration as TOML and exit")
    s.add_argument("--out", type=Path, metavar="DIR", help="output folder (required unless --print-config)")
    s.add_argument("--record", action="store_true", help="also write DIR/motion.html (meshcat animation)")
    s.add_argument(
        "--visual",
        choices=["auto", "meshes", "skeleton"],
        default="auto",
        help="what --record draws: the URDF's meshes, a skeleton from the model, or meshes when all are found (default)",
    )
    s.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    s.add_argument("--quiet", action="store_true", help="no progress bar or notes")


def _add_task_space(s: argparse.ArgumentParser) -> None:
    """The task-space paths' options (``--reference circle``, ``line``, ``figure8``, ``--path``)."""
    g = s.add_argument_group("task-space paths (--reference circle, line, figure8, or --path)")
    g.add_argument(
        "--frame", metavar="LINK", help="the URDF frame that follows the path (default: the chain's last link)"
    )
    g.add_argument("--radius", type=float, metavar="M", help="circle and figure8: radius [m] (default 0.1)")
    g.add_argument("--length", type=float, metavar="M", help="line: length [m] (default 0.2)")
    g.add_argument("--period", type=float, metavar="S", help="the time of one round [s] (default 4)")
    g.add_argument(
        "--centre", type=_per_joint_list, metavar="X,Y,Z",
        help="the path's centre [m] (default: the path starts where the frame is at the nominal pose)",
    )  # fmt: skip
    g.add_argument("--plane", choices=["xy", "yz", "xz"], help="the path's plane (default xy)")
    g.add_argument(
        "--path", type=Path, metavar="CSV",
        help="a table of poses, rows t,x,y,z[,qx,qy,qz,qw] (a clamped cubic spline between rows): --reference poses",
    )  # fmt: skip


#: the task-space flags: the reference's field each sets
_TASK_FLAGS = ("frame", "radius", "length", "period", "centre", "plane")


def _with_task_space(exp: Any, args: argparse.Namespace) -> Any:
    """``--path`` and the task-space flags on the experiment's reference (each a given setting)."""
    if getattr(args, "path", None) is not None:
        from .taskspace import TaskPoses

        if args.reference not in (None, "poses"):
            raise ConfigurationError(
                f"--path gives a table of poses (--reference poses); it contradicts --reference {args.reference}"
            )
        rows = TaskPoses.from_csv(args.path).rows
        exp = exp.with_reference("poses").with_settings({"reference.rows": rows})
    import dataclasses

    values = {name: getattr(args, name, None) for name in _TASK_FLAGS}
    values = {k: v for k, v in values.items() if v is not None}
    for name in values:
        if not any(f.name == name for f in dataclasses.fields(exp.reference)):
            raise ConfigurationError(
                f"--{name} is a setting of the task-space paths (circle, line, figure8); the reference is "
                f"{type(exp.reference).__name__}: add --reference circle, line or figure8"
            )
    if "centre" in values and not isinstance(values["centre"], list):
        raise ConfigurationError(f"--centre takes three numbers X,Y,Z [m], got {values['centre']!r}")
    return exp.with_settings({f"reference.{k}": v for k, v in values.items()}) if values else exp


def _add_reproduce(add: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """``nlinkbln reproduce``'s options."""
    r = add("reproduce", "run the paper's 12 cases (+3 for claim 5), write figures 5-14, summary, claims, report")
    r.add_argument("--out", type=Path, default=Path("results"), metavar="DIR", help="output folder (default results/)")
    r.add_argument("--jobs", type=int, metavar="N", help="parallel processes (default: all cores)")
    r.add_argument("--duration", type=float, default=20.0, metavar="T", help="seconds per run (default 20)")
    r.add_argument("--format", choices=["png", "pdf", "svg"], default="png", help="figure format")
    r.add_argument("--strict", action="store_true", help="exit 1 when a claim does not hold")
    r.add_argument("--quiet", action="store_true", help="no progress bar")


#: recording.CAMERAS's keys (not imported here: the parser loads no Pinocchio).
RECORD_CAMERAS = ("default", "front", "side", "top", "iso")


def _add_record(add: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """``nlinkbln record``'s options."""
    rc = add("record", "turn a saved result into a self-contained meshcat HTML animation, or a video of it")
    rc.add_argument("result", type=Path, metavar="RESULT.npz", help="a result written by simulate or reproduce")
    rc.add_argument(
        "--out", type=Path, required=True, metavar="FILE",
        help="the file to write: .html (the animation with its timeline panel), or .mp4, .webm, .gif (a video "
        "rendered in headless Chromium; needs ffmpeg: pip install 'nlinkbln[video]')",
    )  # fmt: skip
    rc.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    rc.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1 = real time)")
    rc.add_argument("--no-ghost", action="store_true", help="do not draw the desired pose")
    rc.add_argument(
        "--visual",
        choices=["auto", "meshes", "skeleton"],
        default="auto",
        help="the URDF's meshes, a skeleton from the model, or meshes when all are found (default)",
    )
    rc.add_argument("--package-dir", action="append", default=None, metavar="DIR", help=_PACKAGE_HELP)
    rc.add_argument("--camera", choices=RECORD_CAMERAS, default="default", help="where the camera looks from")
    rc.add_argument("--background", metavar="COLOUR", help="background colour: a name or #rrggbb (default: gradient)")
    rc.add_argument("--frames", action="store_true", help="draw each link's frame as axes (x red, y green, z blue)")
    rc.add_argument("--no-panel", action="store_true", help="no timeline panel (e1, tau, q' against their limits)")
    rc.add_argument(
        "--size-budget", type=float, default=32.0, metavar="MB",
        help="warn before writing an HTML recording larger than this (default 32 MB)",
    )  # fmt: skip
    rc.add_argument("--size", metavar="WxH", help="a video's width x height in pixels (default 960x540)")
    rc.add_argument("--quiet", action="store_true", help="no progress bar")


def _add_check(add: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """``nlinkbln check``'s options."""
    ck = add("check", "run the four controllers on robots with their defaults and print one conformance table")
    ck.add_argument("specs", nargs="*", metavar="SPEC", help="robots (names or URDF paths)")
    ck.add_argument("--all", action="store_true", help="every fixed-base example-robot-data arm and paper-2dof")
    ck.add_argument("--duration", type=float, default=3.0, metavar="T", help="seconds per run (default 3)")
    ck.add_argument(
        "--controller", action="append", metavar="KIND",
        help=f"only these controllers (repeatable; default the four built-in ones): {_KINDS_HELP}",
    )  # fmt: skip
    ck.add_argument("--jobs", type=int, metavar="N", help="parallel processes (default: all cores)")
    ck.add_argument(
        "--joint-limits", action="store_true",
        help="run with the URDF's joint ranges as the constraint (--bound joint-limits; pd is left out): a run "
        "passes when q stays strictly inside every range",
    )  # fmt: skip
    ck.add_argument(
        "--velocity-limits", action="store_true",
        help="run with each law's velocity barrier (pd is left out): a run passes when every |q'| stays below "
        "its URDF velocity limit",
    )  # fmt: skip
    ck.add_argument("--json", action="store_true", help="print the rows as JSON (null where a joint has no limit)")
    ck.add_argument("--lock", action="append", metavar="JOINTS", help=_LOCK_HELP)
    ck.add_argument("--unlock", action="append", metavar="JOINTS", help="keep default-locked joints free (as --lock)")
    ck.add_argument("--chain", metavar="[BASE_LINK:]TIP_LINK", help=_CHAIN_HELP)
    _add_files(ck)
    ck.add_argument(
        "--config", type=Path, metavar="FILE.toml",
        help="an experiment file as the base (its robot when no SPEC is given; each controller's design)",
    )  # fmt: skip


def _add_sweep(add: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """``nlinkbln sweep``'s options."""
    sw = add("sweep", "run an experiment over a grid of settings (and noise seeds) in local processes")
    sw.add_argument("sweep_file", nargs="?", type=Path, metavar="SWEEP.toml", help="a sweep file (see the examples)")
    sw.add_argument("--robot", help="base robot (default: paper-2dof)")
    sw.add_argument("--controller", metavar="KIND", help=f"base controller: {_KINDS_HELP}")
    sw.add_argument("--config", type=Path, metavar="FILE", help="base experiment TOML")
    sw.add_argument("--duration", type=float, metavar="T", help="seconds per point")
    sw.add_argument(
        "--grid", action="append", default=None, metavar="PATH=V1,V2", help="an axis by dotted field path (repeatable)"
    )
    sw.add_argument(
        "--random",
        action="append",
        default=None,
        metavar="PATH=LOW:HIGH[:log]",
        help="a random axis, uniform or log-uniform (repeatable; with --samples)",
    )
    sw.add_argument("--samples", type=int, help="random draws crossed with the grid")
    sw.add_argument("--sample-seed", type=int, default=0, help="seed of the random draws (default 0)")
    sw.add_argument("--seeds", type=int, help="disturbance-noise seeds per point (default 1)")
    sw.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder (points.csv, sweep.json)")
    sw.add_argument("--jobs", type=int, metavar="N", help="parallel processes (default: all cores)")
    sw.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask distributed scheduler")
    sw.add_argument("--dask-local", type=int, metavar="N", help="start a Dask LocalCluster of N worker processes")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")


_CHAIN_HELP = (
    "keep only the joints on the path from BASE_LINK (default the root) to TIP_LINK; lock every other "
    "joint at its default pose (continuous ones at 0)"
)
_LOCK_HELP = "freeze joints: names, comma lists or glob patterns ('l_*,head_*'); repeatable"
_PACKAGE_HELP = (
    "a folder holding the URDF's package:// packages (or a package itself), searched before the URDF's "
    "ancestors and ROS_PACKAGE_PATH; a recording may embed meshes from it; repeatable"
)


def _add_files(parser: argparse.ArgumentParser) -> None:
    """``--package-dir`` and ``--xacro-arg``: where a robot's files are found, and how a xacro one expands."""
    parser.add_argument("--package-dir", action="append", default=None, metavar="DIR", help=_PACKAGE_HELP)
    parser.add_argument(
        "--xacro-arg", action="append", default=None, metavar="NAME:=VALUE",
        help="an argument of a xacro robot file (expanded with the xacro package: pip install 'nlinkbln[xacro]'); "
        "repeatable",
    )  # fmt: skip


def _files(args: argparse.Namespace) -> dict[str, tuple[str, ...]]:
    """The ``--package-dir`` and ``--xacro-arg`` flags as load_robot's keywords."""
    return {
        "package_dirs": tuple(getattr(args, "package_dir", None) or ()),
        "xacro_args": tuple(getattr(args, "xacro_arg", None) or ()),
    }


def _add_robots_and_info(add: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """``nlinkbln robots`` and ``nlinkbln info``'s options."""
    add("robots", "list the built-in and example-robot-data robots")
    i = add("info", "print a robot's joints: types, limits, masses")
    i.add_argument("spec", metavar="SPEC", help="built-in name, example-robot-data name or URDF path")
    i.add_argument("--lock", action="append", default=None, metavar="JOINTS", help=_LOCK_HELP)
    i.add_argument("--unlock", action="append", default=None, metavar="JOINTS", help="keep default-locked joints free")
    i.add_argument("--chain", metavar="[BASE_LINK:]TIP_LINK", help=_CHAIN_HELP)
    _add_files(i)


def _add_bench(add: Callable[[str, str], argparse.ArgumentParser]) -> None:
    """``nlinkbln bench``'s options."""
    b = add("bench", "time the simulator: us per RK4 step, and RK4 vs adaptive at equal accuracy")
    b.add_argument("--json", action="store_true", help="print a JSON list")
    b.add_argument("--repeats", type=int, default=5, help="repeats per case (median reported)")
    b.add_argument("--steps", type=int, default=20000, help="RK4 steps per repeat")
    b.add_argument(
        "--what",
        choices=["steps", "integrators", "sweep", "runtime", "all"],
        default="all",
        help="us per RK4 step, the integrators at equal accuracy, sweep points per minute, Runtime.step cost, or all",
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nlinkbln`` console script."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors
        return int(exc.code or 0)
    if not args.command:
        parser.print_help()
        return 0
    debug = getattr(args, "debug", False)
    _imports_done(meshes=args.command == "record" or bool(getattr(args, "record", False)))
    from . import _imports
    from ._io import interrupted_by, interrupted_exit_code

    no_import = os.environ.get(_imports.NO_IMPORT_ENV)
    if getattr(args, "no_import", False):
        os.environ[_imports.NO_IMPORT_ENV] = "1"  # the sweep's and check's workers inherit it
    _imports.announce = _say
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning  # one line each, without the source line
            return int(_COMMANDS[args.command](args) or 0)
    except NlinkblnError as exc:
        if debug:
            raise
        print(f"nlinkbln: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"nlinkbln: interrupted ({interrupted_by()})", file=sys.stderr)
        return interrupted_exit_code()
    except BrokenPipeError:
        return 0
    except OSError as exc:  # a full disk, a folder that cannot be created: one line, what and where
        if debug:
            raise
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"nlinkbln: error: {_one_line(f'{exc.strerror or exc}{where}')}", file=sys.stderr)
        return EXIT_ERROR
    finally:
        _imports.announce = None
        if no_import is None:
            os.environ.pop(_imports.NO_IMPORT_ENV, None)
        else:
            os.environ[_imports.NO_IMPORT_ENV] = no_import


def _imports_done(*, meshes: bool = True) -> None:
    """Import what a command that draws ``meshes`` loads lazily (yourdfpy, trimesh: its optional
    imports swallow a Ctrl-C) while Ctrl-C still exits at once (nlinkbln/__init__), then let Ctrl-C
    interrupt runs. Other commands skip them (1-3 s): a URDF's report comes from its cache, or its
    parse imports them with Ctrl-C held (nlinkbln._urdf_cache)."""
    import signal

    if meshes:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import trimesh  # noqa: F401
            import yourdfpy  # noqa: F401
    from . import _import_interrupt

    if _import_interrupt is not None and signal.getsignal(signal.SIGINT) is _import_interrupt:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    from ._io import stop_on_signals

    stop_on_signals()


def _show_warning(message: Warning | str, category: type[Warning], *args: Any, **kwargs: Any) -> None:
    print(f"nlinkbln: warning: {_one_line(message)}", file=sys.stderr)


def _say(text: object) -> None:
    """One line on stderr, ``nlinkbln: `` first, with what came from files escaped (issue 34.15)."""
    print(f"nlinkbln: {_one_line(text)}", file=sys.stderr)


def _input_file(path: Path, what: str) -> Path:
    """A file to read: one line when it is missing, a folder or not a regular file (a FIFO, a device)."""
    if not path.exists():
        raise ConfigurationError(f"{what} {str(path)!r} does not exist")
    if path.is_dir():
        raise ConfigurationError(f"{what} {str(path)!r} is a folder; give a file")
    if not path.is_file():
        raise ConfigurationError(f"{what} {str(path)!r} is not a regular file (a FIFO, socket or device); give a file")
    return path


def _read_text(path: Path, what: str) -> str:
    """A text file's contents as UTF-8, or one line saying why not."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigurationError(
            f"{what} {str(path)!r} is not UTF-8 text (byte {exc.start}: {exc.reason}); save it as UTF-8"
        ) from None
    except OSError as exc:
        raise ConfigurationError(f"{what} {str(path)!r} cannot be read: {exc.strerror}") from None


def _one_line(exc: object) -> str:
    """A message on one line, control characters escaped (strings from files reach messages)."""
    from ._io import printable

    return printable(" ".join(str(exc).split()))


# --------------------------------------------------------------------- simulate
def _experiment(args: argparse.Namespace) -> Any:
    """The experiment the flags ask for: the robot's design (or ``--config``'s experiment), with every
    flag a given setting (:attr:`Experiment.given <nlinkbln.experiment.Experiment.given>`), so that
    ``--robot``, ``--lock`` and ``--controller`` on a config re-derive only what the file did not give."""
    from .disturbance import Disturbance
    from .experiment import Experiment

    if args.config is not None:
        _input_file(args.config, "config file")
        exp = Experiment.from_toml(_read_text(args.config, "config file"), where=str(args.config))
        if args.robot is not None and args.robot != exp.robot:
            exp, _ = exp.with_robot(args.robot)
        exp = exp.with_lock_flags(tuple(args.lock or ()), tuple(args.unlock or ()))
        if args.chain is not None:
            exp = exp.with_chain(args.chain)
        files = {k: v for k, v in _files(args).items() if v}
        if files:
            exp = exp.with_settings(files)
        if args.controller is not None:
            exp = exp.with_controller_kind(args.controller)
    else:
        exp = Experiment.for_robot(
            args.robot or "paper-2dof",
            also_locked=tuple(args.lock or ()),
            unlocked=tuple(args.unlock or ()),
            controller=args.controller or "state-feedback",
            chain=args.chain or "",
            **_files(args),
        )
    if args.k1 is not None or args.k2 is not None:
        exp = exp.with_gains(k1=args.k1, k2=args.k2)
    if args.unconstrained and args.barrier not in (None, "quadratic"):
        raise ConfigurationError(f"--unconstrained is --barrier quadratic; it contradicts --barrier {args.barrier}")
    if args.barrier is not None:
        exp = exp.with_barrier(args.barrier)
    if args.bound == "joint-limits":
        if args.unconstrained:
            raise ConfigurationError("--bound joint-limits is a constraint; it contradicts --unconstrained")
        exp = exp.with_joint_limits(args.intersect_bound)
    elif args.intersect_bound is not None:
        raise ConfigurationError("--intersect-bound needs --bound joint-limits")
    elif args.bound is not None or args.unconstrained:
        exp = exp.with_bound(args.bound, constrained=False if args.unconstrained else None)
    exp = _with_prescribed(exp, args)
    if getattr(args, "velocity_limits", False):
        exp = exp.with_velocity_limits()
    if args.deadzone is not None:
        exp = exp.with_deadzone(args.deadzone)
    if getattr(args, "reference", None) is not None:
        exp = exp.with_reference(args.reference)
    exp = _with_task_space(exp, args)
    settings: dict[str, Any] = {}
    if args.disturbance is not None:
        settings["disturbance"] = Disturbance.paper() if args.disturbance == "paper" else Disturbance.none()
    if args.no_saturation:
        settings["saturation"] = False
    for name in ("duration", "integrator", "dt", "rtol", "atol", "q0"):
        if getattr(args, name) is not None:
            settings[name] = getattr(args, name)
    return exp.with_settings(settings) if settings else exp


def _with_prescribed(exp: Any, args: argparse.Namespace) -> Any:
    """``--rho0``, ``--rho-inf``, ``--decay``: the prescribed bound's fields (given), refused without it."""
    from .barriers import PrescribedBarrier

    flags = (("rho0", "--rho0"), ("rho_inf", "--rho-inf"), ("decay", "--decay"))
    values = {name: getattr(args, name, None) for name, _ in flags}
    given = {name: v for name, v in values.items() if v is not None}
    if not given:
        return exp
    if not isinstance(exp.controller.barrier, PrescribedBarrier):
        names = ", ".join(flag for name, flag in flags if name in given)
        raise ConfigurationError(
            f"{names} set the prescribed bound rho(t); they need --barrier prescribed (the barrier is "
            f"{type(exp.controller.barrier).__name__})"
        )
    return exp.with_settings({f"controller.barrier.{name}": v for name, v in given.items()})


def cmd_simulate(args: argparse.Namespace) -> int:
    """``nlinkbln simulate``."""
    exp = _experiment(args)
    robot = exp.load_robot()
    _, built, ref = exp.build(robot)  # validates lengths before anything runs
    if args.print_config:
        sys.stdout.write(exp.to_toml())
        return 0
    if args.out is None:
        raise ConfigurationError("simulate needs --out DIR (or --print-config)")
    if args.record:  # the visuals are checked before the run, not after it
        robot.visual_model(args.visual)
        _say_fallback(robot, args.visual)
    out = output_dir("--out", args.out)
    quiet = args.quiet or not sys.stderr.isatty()
    if not args.quiet:
        _say(f"{exp.controller.name} on {robot.source} ({robot.n} joints), {exp.duration:g} s at dt = {exp.dt:g} s")
        _say(robot.root_note())
        if robot.chain_summary:
            _say(robot.chain_summary)
        if exp.notes:
            _say(f"notes: {exp.notes}")
        _say(exp.describe())
        if getattr(built, "velocity_limits", False):
            given = getattr(exp.controller, "velocity_bound", getattr(exp.controller, "inertia_bound", None))
            sized = given is None
            _say(built.velocity_bound_note(ref, robot.n, sized=sized))
    from ._io import folder_lock

    out.mkdir(parents=True, exist_ok=True)  # before the run: a folder that cannot be made fails now
    with folder_lock(out, f"nlinkbln simulate: {exp.controller.name} on {robot.source}"):
        result, summary = _run_into(exp, robot, out, args, quiet)
    perf = summary.get("prescribed_performance")
    ratio = (
        perf["max_abs_e1_over_rho"]
        if perf
        else [e / b for e, b in zip(summary["max_abs_e1"], summary["bound"], strict=True)]
    )
    worst = max(range(len(ratio)), key=ratio.__getitem__)
    from ._io import interrupted_by

    status = f"{result.status} ({interrupted_by()})" if result.status == "interrupted" else result.status
    what = "max |e1|/rho(t)" if perf else "max |e1|"
    figure = f"{ratio[worst]:.3g}" if perf else f"{summary['max_abs_e1'][worst]:.3g} ({ratio[worst]:.3g} b)"
    _say(
        f"{status} at t = {result.t_end:.3f} s; worst joint {result.joint_names[worst]!r}: {what} = {figure}; wrote {out}/"
    )
    if "task_space_error" in summary:
        ts = summary["task_space_error"]
        _say(
            f"task-space error of frame {ts['frame']!r}: max {1e3 * ts['max_m']:.3g} mm, RMS {1e3 * ts['rms_m']:.3g} mm"
        )
    if result.status == "interrupted":
        from ._io import interrupted_exit_code

        return interrupted_exit_code()
    if result.status in EARLY_END:
        _say(f"{result.status}: {result.message}")
        return EXIT_EARLY
    return 0


def _run_into(exp: Any, robot: Any, out: Path, args: argparse.Namespace, quiet: bool) -> tuple[Any, dict[str, Any]]:
    """Run ``exp`` and write its files into ``out`` (marked IN_PROGRESS until they are whole)."""
    from ._io import begin_run, end_run, write_json

    t0 = time.perf_counter()
    begin_run(out, f"nlinkbln simulate: {exp.controller.name} on {robot.source}")  # until the files are whole
    bar = _bar(exp.duration, quiet)
    last = [0.0]

    def progress(t: float, total: float) -> None:
        bar.update(t - last[0])
        last[0] = t

    try:
        try:
            result = exp.run(progress=progress, robot=robot)
        finally:
            bar.close()
        path = result.save(out / "result.npz")
        summary = result.summary()
        from .taskspace import TaskPath, task_space_error

        if isinstance(exp.reference, TaskPath):
            summary["task_space_error"] = task_space_error(exp.reference, robot, result.t, result.q)
        summary["command_seconds"] = time.perf_counter() - t0  # the run, saving, numba included
        write_json(out / "summary.json", summary)
        if not args.no_plots:
            _save_plots(result, out)
        if args.record:
            from .recording import record

            record(path, out / "motion.html", visual=args.visual, package_dirs=exp.package_dirs)
    finally:
        end_run(out)
    return result, summary


def _say_fallback(robot: Any, visual: str) -> None:
    missing = robot.fallback_links
    if visual == "auto" and missing:
        _say(
            f"meshes missing or unreadable for links {', '.join(missing)}: the recording draws those links as the skeleton"
        )


class _NoBar:
    """The progress bar of a quiet run (tqdm not imported)."""

    def update(self, n: float) -> None:
        """Nothing to draw."""

    def close(self) -> None:
        """Nothing to close."""


def _bar(total: float, disabled: bool) -> Any:
    if disabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="sim s",
        disable=disabled,
        desc="simulating",
        bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s [{elapsed}<{remaining}]",
    )


#: The result simulate's forked plot workers draw (inherited by the fork: nothing is pickled).
_PLOT_RESULT: list[Any] = []


def _plot_names(result: Any) -> list[str]:
    """The figures a run's folder gets: tracking, error, torque, weights (with weights) and limits
    (with a joint-limit barrier); the heaviest first, so that two workers finish together."""
    names = ["tracking", "error", "torque"] + (["weights"] if result.weight_names else [])
    if result.ka is not None and result.joint_limits() is not None:
        names.append("limits")
    return names


def _draw_plot(task: tuple[str, str]) -> str:
    """Draw and save one of :data:`_PLOT_RESULT`'s figures, ``(name, out folder)``; returns the name."""
    from . import plots
    from ._io import save_figure

    name, out = task
    result = _PLOT_RESULT[0]
    label = [result.config.get("label", "run")]
    if name == "limits":
        fig = plots.plot_joint_limit(result)
    else:
        fn = {"tracking": plots.plot_tracking, "error": plots.plot_error, "torque": plots.plot_torque}
        fn["weights"] = plots.plot_weight_norms
        fig = fn[name]([result], label, title=f"{label[0]}: {name}", layout="fixed")  # the text drawn once
    save_figure(fig, Path(out) / f"{name}.png", dpi=150)
    return name


def _plot_jobs(figures: int) -> int:
    """How many processes draw simulate's figures: two when this process may run on two CPUs."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(2, cpus, figures))


def _save_plots(result: Any, out: Path) -> None:
    """simulate's figures, in two forked processes when two CPUs are there (matplotlib imported
    first, so that both inherit it), else one after the other; the same files either way."""
    import multiprocessing as mp

    names = _plot_names(result)
    jobs = _plot_jobs(len(names))
    _PLOT_RESULT[:] = [result]
    try:
        if jobs > 1 and "fork" in mp.get_all_start_methods():
            import matplotlib.figure  # noqa: F401 - imported once, before the fork
            from matplotlib.backends import backend_agg  # noqa: F401

            from . import plots  # noqa: F401
            from ._io import pool_results

            list(pool_results(mp.get_context("fork"), jobs, _draw_plot, [(n, str(out)) for n in names]))
        else:
            for name in names:
                _draw_plot((name, str(out)))
    finally:
        _PLOT_RESULT.clear()


# -------------------------------------------------------------------- reproduce
def cmd_reproduce(args: argparse.Namespace) -> int:
    """``nlinkbln reproduce``."""
    from .paper import claims_table_markdown, reproduce

    quiet = args.quiet or not sys.stderr.isatty()
    rep = reproduce(args.out, jobs=args.jobs, duration=args.duration, fmt=args.format, show_progress=not quiet)
    print(claims_table_markdown(rep.claims))
    print(
        f"\n{len(rep.results)} runs in {rep.wall_seconds:.1f} s wall; wrote {args.out}/ "
        f"(REPORT.md, claims.json, summary.csv, fig05-fig14.{args.format}, runs/)"
    )
    from . import _native

    stages = {r.versions.get("stages", "python") for r in rep.results.values()}
    if stages != {"native"} and _native.mode() != "0":
        print(
            f"(the runs took the {_native.status()}: `nlinkbln native` builds it once, in about 2.5 minutes, "
            "and halves this time with the same numbers)"
        )
    if args.strict and not rep.all_claims_hold:
        print("nlinkbln: --strict: some claims do not hold", file=sys.stderr)
        return 1
    return 0


# ----------------------------------------------------------------------- others
def cmd_record(args: argparse.Namespace) -> int:
    """``nlinkbln record``."""
    from .recording import Look, record

    look = Look(camera=args.camera, background=args.background, frames=args.frames, panel=not args.no_panel)
    if not (math.isfinite(args.size_budget) and args.size_budget > 0):
        raise ConfigurationError(f"--size-budget must be > 0 MB, got {args.size_budget:g}")
    info = record(
        args.result, args.out, fps=args.fps, speed=args.speed, ghost=not args.no_ghost, visual=args.visual, look=look,
        package_dirs=tuple(args.package_dir or ()), size_budget=int(args.size_budget * 1e6),
        progress=not args.quiet and sys.stderr.isatty(), size=args.size,
    )  # fmt: skip
    if info["fallback_links"]:
        _say(
            f"meshes missing or unreadable for links {', '.join(info['fallback_links'])}: drew those links as the skeleton"
        )
    print(
        _one_line(
            f"nlinkbln: wrote {args.out} ({info['frames']} frames, {info['bytes'] / 1e6:.2f} MB, {info['visual']}"
            + (f", {info['encoder']}, {info['seconds']:.1f} s" if "encoder" in info else "")
            + ")"
        )
    )
    return 0


def cmd_robots(args: argparse.Namespace) -> int:
    """``nlinkbln robots``."""
    from .robot import BUILTIN_ROBOTS, example_robot_names

    print("built-in:")
    for name in BUILTIN_ROBOTS:
        print(f"  {name}")
    print("example-robot-data (fixed base; some have planar or mimic joints nlinkbln refuses):")
    from .robot import EXAMPLE_ROBOT_NOTES

    for name in example_robot_names():
        print(f"  {name}" + (f"  ({EXAMPLE_ROBOT_NOTES[name]})" if name in EXAMPLE_ROBOT_NOTES else ""))
    print("or any URDF path: nlinkbln info path/to/robot.urdf")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """``nlinkbln info``."""
    from ._io import printable
    from .robot import load_robot

    robot = load_robot(
        args.spec, also_locked=tuple(args.lock or ()), unlocked=tuple(args.unlock or ()), chain=args.chain,
        **_files(args),
    )  # fmt: skip
    text = (robot.chain_summary + "\n" if robot.chain_summary else "") + robot.describe()
    print("\n".join(printable(line) for line in text.splitlines()))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """``nlinkbln bench``."""
    from . import _native
    from .bench import run_bench

    out: dict[str, Any] = {}
    if args.what in ("steps", "all"):
        out["rk4_steps"] = rows = run_bench(repeats=args.repeats, steps=args.steps)
        if not args.json:
            native = any("us_per_step_native" in r for r in rows)
            head = f"{'robot':<12}{'controller':<18}{'n':>3}{'us/step':>9}{'ABA calls':>10}"
            print(head + (f"{'native':>9}{'ratio':>7}{'C++ ABA':>9}" if native else "") + f"{'realtime x':>12}")
            for r in rows:
                line = f"{r['robot']:<12}{r['controller']:<18}{r['n']:>3}{r['us_per_step_python']:>9.2f}{r['aba_calls']:>10.1f}"
                if "us_per_step_native" in r:
                    line += f"{r['us_per_step_native']:>9.2f}{r['native_over_python']:>7.2f}{r['aba_calls_cpp']:>9.1f}"
                print(line + f"{r['realtime_factor']:>12.1f}")
            print(
                f"(median of {args.repeats} repeats of {args.steps} RK4 steps, dt = 1e-4 s, or the observer's RK4 limit "
                "where it is stiffer; us/step: the Python path; ABA calls: us per step over us per Pinocchio ABA call "
                "of the same robot from Python"
                + (
                    "; native: the compiled shim's path, alternated with the Python one in the same run, its ratio to "
                    "it, and its us per step over one ABA call timed in C++"
                    if native
                    else f"; {_native.status()}"
                )
                + "; realtime x: of the faster path)\n"
            )
    if args.what in ("integrators", "all"):
        from .bench import run_integrator_bench

        out["integrators"] = rows = run_integrator_bench(repeats=min(args.repeats, 3))
        if not args.json:
            print(
                f"{'robot':<12}{'controller':<17}{'n':>2}  {'RK4 dt':>8}{'s/sim s':>9}{'steps/s':>9}"
                f"  {'rtol':>7}{'s/sim s':>9}{'steps/s':>9}{'speedup':>9}"
            )
            for r in rows:
                print(
                    f"{r['robot']:<12}{r['controller']:<17}{r['n']:>2}  {r['rk4_dt']:>8.1e}{r['rk4_s_per_sim_s']:>9.3f}"
                    f"{r['rk4_steps_per_sim_s']:>9}  {r['adaptive_rtol']:>7.0e}{r['adaptive_s_per_sim_s']:>9.3f}"
                    f"{r['adaptive_steps_per_sim_s']:>9}{r['speedup']:>8.2f}x"
                    + ("" if r["met"] else "  (target not met)")
                )
            print(
                "(wall seconds per simulated second, median of 3 runs of 1 s, each integrator at its coarsest setting "
                "whose e1 stays within 1e-3 b of an rtol = 1e-10 reference at every 1 ms record)"
            )
    if args.what in ("runtime", "all"):
        from .bench import run_runtime_bench

        out["runtime"] = rows = run_runtime_bench()
        if not args.json:
            print("\nRuntime.step (1 kHz controller call) against Pinocchio's ABA of the same robot, same run")
            for r in rows:
                print(
                    f"  {r['robot']:<12}{r['controller']:<17}{r['us_per_step']:>7.2f} us/step{r['us_per_aba']:>7.2f} us/ABA"
                    f"  = {r['aba_calls']:.2f} ABA calls"
                )
    if args.what in ("sweep", "all"):
        from .bench import run_sweep_bench

        out["sweep"] = rows = run_sweep_bench()
        if not args.json:
            print("\nsweep: 16 points (paper-2dof, k1 x b, 2 s each), local process pool")
            for r in rows:
                print(
                    f"  {r['workers']} worker(s): {r['seconds']:.1f} s, {r['points_per_minute']:.0f} points/min, "
                    f"speed-up {r['efficiency'] * r['workers']:.2f} (efficiency {r['efficiency']:.2f})"
                )
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


def _say_chains(specs: list[str], args: argparse.Namespace, config: dict | None) -> None:
    """Load each robot with ``--chain`` (a bad chain or pattern: one line, exit 2) and print what it kept."""
    from .robot import load_robot

    for spec in specs:
        if config is not None:
            from .check import configured

            files = _files(args)
            robot = configured(
                config, spec, tuple(args.lock or ()), tuple(args.unlock or ()), args.chain, files["package_dirs"],
                files["xacro_args"],
            ).load_robot()  # fmt: skip
        else:
            robot = load_robot(
                spec, also_locked=tuple(args.lock or ()), unlocked=tuple(args.unlock or ()), chain=args.chain,
                **_files(args),
            )  # fmt: skip
        print(f"nlinkbln: {spec}: {robot.chain_summary}", file=sys.stderr)


def cmd_check(args: argparse.Namespace) -> int:
    """``nlinkbln check``."""
    from .check import ARMS, check, format_table

    config = None
    if args.config is not None:
        from .experiment import Experiment

        _input_file(args.config, "config file")
        config = Experiment.from_toml(_read_text(args.config, "config file"), where=str(args.config)).to_plain()
    specs = list(args.specs) + ([a for a in ARMS if a not in args.specs] if args.all else [])
    if not specs and config is not None:
        specs = [config["robot"]]
    if not specs:
        raise ConfigurationError(
            "check needs robots (nlinkbln check ur5 panda), --all or --config (see 'nlinkbln check --help')"
        )
    if args.jobs is not None and args.jobs < 1:
        raise ConfigurationError(f"--jobs must be >= 1, got {args.jobs} (see 'nlinkbln check --help')")
    from .experiment import BUILTIN_KINDS

    if args.chain:  # the chain is checked, and said, once per robot before anything runs
        _say_chains(specs, args, config)
    controllers = tuple(args.controller) if args.controller else BUILTIN_KINDS
    if (args.joint_limits or args.velocity_limits) and not args.controller:
        controllers = tuple(c for c in controllers if c != "pd")
    bar = None
    if sys.stderr.isatty() and not args.json:
        from tqdm import tqdm

        bar = tqdm(total=len(specs) * len(controllers), unit="run", desc="checking")
    rows = check(
        specs, controllers=controllers, duration=args.duration, jobs=args.jobs,
        progress=(lambda r: bar.update(1)) if bar is not None else None,
        lock=tuple(args.lock or ()), unlock=tuple(args.unlock or ()), config=config, joint_limits=args.joint_limits,
        chain=args.chain or "", velocity_limits=args.velocity_limits, **_files(args),
    )  # fmt: skip
    if bar is not None:
        bar.close()
    if args.json:
        import dataclasses

        print(
            json.dumps(
                [{**dataclasses.asdict(r), "passed": r.passed} for r in rows], indent=2, allow_nan=False, default=str
            )
        )
    else:
        from ._io import printable

        print("\n".join(printable(line) for line in format_table(rows).splitlines()))
    return 0 if all(r.passed for r in rows) else EXIT_EARLY


def _grid_value(text: str) -> Any:
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


#: A sweep file's keys and the types each takes.
_SWEEP_KEYS: dict[str, tuple[tuple[type, ...], str]] = {
    "robot": ((str,), "a robot name or URDF path"),
    "controller": ((str,), "a controller kind"),
    "config": ((str,), "an experiment file's path"),
    "duration": ((int, float), "a number of seconds"),
    "seeds": ((int,), "a whole number"),
    "grid": ((dict,), "a table of field = [values]"),
    "random": ((dict,), "a table of field = [low, high] or [low, high, 'log']"),
    "samples": ((int,), "a whole number"),
    "sample_seed": ((int,), "a whole number"),
}


def _sweep_file(path: Path) -> dict[str, Any]:
    """A sweep file's keys, each of its type (one line naming the key otherwise)."""
    import tomllib

    _input_file(path, "sweep file")
    try:
        spec = tomllib.loads(_read_text(path, "sweep file"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{path}: not valid TOML ({exc})") from None
    for key, value in spec.items():
        if key not in _SWEEP_KEYS:
            raise ConfigurationError(f"{path}: unknown key {key!r}; the keys are {', '.join(_SWEEP_KEYS)}")
        types, expected = _SWEEP_KEYS[key]
        if isinstance(value, bool) or not isinstance(value, types):
            raise ConfigurationError(f"{path}: {key} must be {expected}, got {value!r:.80}")
    return spec


def _sweep_definition(args: argparse.Namespace) -> Any:
    """The :class:`~nlinkbln.sweep.Sweep` the flags and the sweep file describe."""
    from .experiment import Experiment
    from .sweep import Sweep

    spec = _sweep_file(args.sweep_file) if args.sweep_file is not None else {}
    config = args.config or (Path(spec["config"]) if "config" in spec else None)
    if config is not None:
        _input_file(config, "config file")
        exp = Experiment.from_toml(_read_text(config, "config file"), where=str(config))
    else:
        exp = Experiment.for_robot(
            args.robot or spec.get("robot", "paper-2dof"),
            controller=args.controller or spec.get("controller", "state-feedback"),
        )
    base = exp.to_plain()
    duration = args.duration if args.duration is not None else spec.get("duration")
    if duration is not None:
        base["duration"] = float(duration)
    grid: dict[str, list[Any]] = {k: (v if isinstance(v, list) else [v]) for k, v in spec.get("grid", {}).items()}
    for item in args.grid or ():
        path, sep, vals = item.partition("=")
        if not sep or not path or not vals:
            raise ConfigurationError(f"--grid expects PATH=V1,V2,..., got {item!r}")
        grid[path.strip()] = [_grid_value(v.strip()) for v in vals.split(",") if v.strip()]
    random_axes: dict[str, Any] = dict(spec.get("random", {}))
    for item in args.random or ():
        path, sep, rng = item.partition("=")
        parts = rng.split(":")
        try:
            random_axes[path.strip()] = (float(parts[0]), float(parts[1]), parts[2] if len(parts) > 2 else "uniform")
        except (ValueError, IndexError):
            raise ConfigurationError(f"--random expects PATH=LOW:HIGH or PATH=LOW:HIGH:log, got {item!r}") from None
    return Sweep(
        base=base,
        grid=grid,
        random=random_axes,
        samples=args.samples if args.samples is not None else spec.get("samples", 0),
        sample_seed=args.sample_seed if args.sample_seed else spec.get("sample_seed", 0),
        seeds=args.seeds if args.seeds is not None else spec.get("seeds", 1),
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    """``nlinkbln sweep``: exit 3 when some point failed with an error (its row says which)."""
    from .sweep import sweep

    if args.jobs is not None and args.jobs < 1:
        raise ConfigurationError(f"--jobs must be >= 1, got {args.jobs}")
    s = _sweep_definition(args)
    s.check_size()
    if not args.quiet and s.size() > 1000:
        _say(f"validating {s.size()} points before the first runs")
    total = s.size()
    if not args.quiet and "robot" in s.grid:
        s.points()  # fills s.rederived (the sweep validates the points again)
        for robot, fields in s.rederived.items():
            _say(f"robot axis: {robot} re-derives {', '.join(fields)} (the rest is the base's)")
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, unit="point", desc="sweeping")
    failed = [0]

    def progress(row: dict[str, Any]) -> None:
        failed[0] += row["status"] not in ("completed",)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(failed=failed[0])

    t0 = time.perf_counter()
    try:
        rows = sweep(
            s, args.out, jobs=args.jobs, scheduler=args.scheduler, dask_local=args.dask_local, progress=progress
        )
    finally:
        if bar is not None:
            bar.close()
    reused = sum(bool(r.get("reused")) for r in rows)
    errors = sum(r["status"] == "error" for r in rows)
    print(
        f"nlinkbln: {len(rows)} points ({reused} reused, {failed[0]} not completed) in {time.perf_counter() - t0:.1f} s; "
        f"wrote {args.out}/points.csv"
    )
    if errors:
        first = next(r for r in rows if r["status"] == "error")
        _say(f"{errors} of {len(rows)} points failed with an error, the first: {first.get('error', '')[:200]}")
        return EXIT_EARLY
    return 0


def cmd_native(args: argparse.Namespace) -> int:
    """``nlinkbln native``."""
    from . import _native

    if not args.status:
        print(_native.build())
    print(_native.status())
    return 0


_COMMANDS = {
    "simulate": cmd_simulate,
    "sweep": cmd_sweep,
    "check": cmd_check,
    "reproduce": cmd_reproduce,
    "record": cmd_record,
    "robots": cmd_robots,
    "info": cmd_info,
    "bench": cmd_bench,
    "native": cmd_native,
}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
