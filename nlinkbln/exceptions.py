"""The one exception root of nlinkbln and its few specific subclasses."""


class NlinkblnError(Exception):
    """Root of every error nlinkbln raises on purpose.

    Messages name the bad value, what was expected and how to fix it.
    """


class RobotModelError(NlinkblnError):
    """A robot could not be loaded: missing or malformed URDF, unknown name, bad joint."""


class ConfigurationError(NlinkblnError, ValueError):
    """A parameter has the wrong value, type or length."""


class ResultFileError(NlinkblnError):
    """A result file is missing, unreadable or not an nlinkbln result."""


class BoundExceeded(NlinkblnError):
    """The tracking error left the barrier's domain |e1_i| < b_i: an event of the closed loop
    (a real arm, another simulator), not a bad setting.

    Attributes:
        joint: The joint's name (the one furthest past its bound).
        t: The time of the step [s].
        ratio: Its |e1| / b (>= 1).
    """

    def __init__(self, joint: str, t: float, ratio: float) -> None:
        self.joint, self.t, self.ratio = joint, float(t), float(ratio)
        super().__init__(
            f"|e1| left the bound on joint {joint!r} at t = {t:.6g} s (|e1| = {ratio:.4g} b); the barrier is "
            "undefined there (Runtime(..., on_bound='clamp') returns the law at the bound instead of raising)"
        )


class MeasurementError(ConfigurationError):
    """A measurement handed to a loop is unusable: not finite, wrong shape, time going backwards."""
