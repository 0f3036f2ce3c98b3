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
