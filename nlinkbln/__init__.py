"""nlinkbln: adaptive neural-network control of n-link manipulators with input deadzone and
a barrier-Lyapunov constraint on the tracking error.

Implements W. He, A. O. David, Z. Yin, C. Sun, "Neural Network Control of a Robotic
Manipulator With Input Deadzone and Output Constraint", IEEE Trans. SMC: Systems, 46(6), 2016.
"""


def _exit_on_interrupt_while_importing() -> None:
    """On the command line, Ctrl-C during the imports (numba, Pinocchio: about a second) exits 130
    with one line instead of a traceback; ``nlinkbln.cli.main`` restores KeyboardInterrupt once the
    imports are done."""
    import os
    import signal
    import sys

    if os.path.basename(sys.argv[0] if sys.argv else "") != "nlinkbln":
        return
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return

    def leave(signum: int, frame: object) -> None:
        sys.stderr.write("nlinkbln: interrupted\n")
        os._exit(130)

    signal.signal(signal.SIGINT, leave)
    globals()["_import_interrupt"] = leave


_import_interrupt = None  # the handler above, while it is installed
_exit_on_interrupt_while_importing()

from ._numba_cache import (  # noqa: E402
    choose_cache_dir,
    hold_sigint_while_compiling,
    install_cache_locator,
    preload_blas,
)

choose_cache_dir()  # before numba is imported: it reads NUMBA_CACHE_DIR once
preload_blas()  # SciPy's BLAS tables without scipy.linalg's package (a quarter of a second)
install_cache_locator()  # before any kernel is defined: a cached kernel is stale when any module changes
hold_sigint_while_compiling()  # Ctrl-C mid-compilation is delivered when the kernel is whole

from ._cost import RunCostWarning  # noqa: E402
from ._version import __version__
from .barriers import Barrier, LogBarrier, PrescribedBarrier, Quadratic, TanBarrier, register_barrier  # noqa: E402
from .controllers import (
    Controller,
    GainWarning,
    Law,
    LawInput,
    ModelBased,
    OutputFeedback,
    Part,
    PDGravity,
    StateFeedback,
    register_controller,
)
from .deadzone import Deadzone, LinearDeadzone, NoDeadzone, NonlinearDeadzone, register_deadzone
from .disturbance import Disturbance
from .exceptions import (
    BoundExceeded,
    ConfigurationError,
    MeasurementError,
    NlinkblnError,
    ResultFileError,
    RobotModelError,
)
from .experiment import Experiment
from .observer import HighGainObserver
from .plant import Plant
from .rbf import RBFNetwork
from .result import SimulationResult
from .robot import RobotModel, load_robot
from .runtime import Runtime
from .simulate import evaluate, simulate, validate_run
from .taskspace import TaskCircle, TaskFigure8, TaskLine, TaskPath, TaskPoses
from .trajectory import FunctionReference, Quintic, Reference, Sinusoid, register_reference

__all__ = [
    "Barrier",
    "BoundExceeded",
    "ConfigurationError",
    "Controller",
    "Deadzone",
    "Disturbance",
    "Experiment",
    "FunctionReference",
    "GainWarning",
    "HighGainObserver",
    "Law",
    "LawInput",
    "LinearDeadzone",
    "LogBarrier",
    "MeasurementError",
    "ModelBased",
    "NlinkblnError",
    "NoDeadzone",
    "NonlinearDeadzone",
    "OutputFeedback",
    "PDGravity",
    "PrescribedBarrier",
    "Part",
    "Plant",
    "Quadratic",
    "Quintic",
    "RBFNetwork",
    "Reference",
    "RunCostWarning",
    "ResultFileError",
    "RobotModelError",
    "RobotModel",
    "Runtime",
    "SimulationResult",
    "Sinusoid",
    "StateFeedback",
    "TanBarrier",
    "TaskCircle",
    "TaskFigure8",
    "TaskLine",
    "TaskPath",
    "TaskPoses",
    "__version__",
    "evaluate",
    "load_robot",
    "register_barrier",
    "register_controller",
    "register_deadzone",
    "register_reference",
    "simulate",
    "validate_run",
]
