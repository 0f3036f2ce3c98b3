"""Typed records the compiled kernels read by name (numba structrefs).

Every concept that has compiled maths (a deadzone, the disturbance, a reference, a barrier,
an RBF network, the observer, the plant, a controller's law, the integrator's workspace) owns
one record type, defined in the concept's own module: a subclass of :class:`Record` registered
with numba, its field list (the paper's names), and a cached constructor. A kernel receives the
records and reads ``law.k1``, ``law.barrier.b``, ``net.centres``: there are no slot tables.

A record's arrays are the very numpy arrays passed to its constructor (numba keeps a reference,
it does not copy), so Python code that holds them sees what the kernels write.

Field types are spelled with the aliases below; the constructors are written out, one per record
(numba's own ``define_proxy`` compiles its constructor again in every process, these are cached).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import types
from numba.experimental import structref

__all__ = ["F1", "F2", "F3", "FLOAT", "I1", "I2", "INT", "Record", "RecordProxy", "c_array", "c_int_array"]

F1 = types.float64[::1]
F2 = types.float64[:, ::1]
F3 = types.float64[:, :, ::1]
I1 = types.int64[::1]
I2 = types.int64[:, ::1]
INT = types.int64
FLOAT = types.float64


class Record(types.StructRef):
    """Base of the record types: literal field types are widened (an int field stays an int64)."""

    def preprocess_fields(self, fields: Any) -> tuple:
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class RecordProxy(structref.StructRefProxy):
    """The Python handle of a record: opaque, passed to kernels as is."""


def c_array(values: Any) -> np.ndarray:
    """``values`` as a C-contiguous float64 array (a copy only when needed)."""
    return np.ascontiguousarray(np.asarray(values, dtype=np.float64))


def c_int_array(values: Any) -> np.ndarray:
    """``values`` as a C-contiguous int64 array (a copy only when needed)."""
    return np.ascontiguousarray(np.asarray(values, dtype=np.int64))
