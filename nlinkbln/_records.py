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
from numba.extending import intrinsic

__all__ = [
    "F1", "F2", "F3", "FLOAT", "FP", "I1", "I2", "INT", "IP", "Record", "RecordProxy",
    "address", "c_array", "c_int_array", "keep", "shift",
]  # fmt: skip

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


# ---- pointer fields ----------------------------------------------------------------------
# A record's arrays are stored as raw data pointers (FP, IP), not as numba arrays: reading an
# array field costs numba two calls to its reference-counting runtime (NRT_incref/decref) per
# variable, which made a stage of the paper arm's RBF law 0.7 us (60 %) slower than flat arrays;
# a pointer field costs one load. The numpy arrays stay alive because the Python handle keeps
# them (:func:`keep`); kernels index pointers as flat C-order arrays (``K2[i * n + j]``).

FP = types.CPointer(types.float64)
IP = types.CPointer(types.int64)


@intrinsic
def address(typingctx: Any, arr: Any) -> Any:
    """The data pointer of a C-contiguous array (a CPointer of its dtype), for a record's field.

    A strided or non-contiguous array (layout other than C) is refused when the caller is
    compiled: its entries are not at pointer + k, so indexing the pointer would read other memory.
    """
    if not isinstance(arr, types.Array):
        return None
    if arr.layout != "C":
        from numba.core.errors import TypingError

        raise TypingError(
            f"address() needs a C-contiguous array, got one of layout {arr.layout!r} (strided or a view across "
            "rows); pass np.ascontiguousarray(a) (c_array)"
        )
    sig = types.CPointer(arr.dtype)(arr)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return context.make_array(sig.args[0])(context, builder, args[0]).data

    return sig, codegen


@intrinsic
def shift(typingctx: Any, ptr: Any, k: Any) -> Any:
    """ptr + k (elements): the pointer to entry k."""
    if not isinstance(ptr, types.CPointer) or not isinstance(k, types.Integer):
        return None
    sig = ptr(ptr, k)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return builder.gep(args[0], [args[1]])

    return sig, codegen


def keep(proxy: RecordProxy, *owners: Any) -> RecordProxy:
    """Attach what a record's pointer fields point into (arrays, nested records) to its handle.

    A record must not outlive its handle: every kernel call passes the handle, so the arrays live.
    """
    proxy._keep = owners  # type: ignore[attr-defined]
    return proxy
