"""``python -m nlinkbln._native [--quiet]``: build the compiled Pinocchio shim now and say where it is."""

import sys

from ..exceptions import ConfigurationError
from . import build, status

try:
    print(build(quiet="--quiet" in sys.argv[1:]))
except ConfigurationError as exc:
    print(f"error: {exc}", file=sys.stderr)
    sys.exit(1)
print(status())
