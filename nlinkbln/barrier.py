"""Kept for imports of ``nlinkbln.barrier``: the barriers live in :mod:`nlinkbln.barriers`."""

from .barriers import BARRIERS, Barrier, LogBarrier, Quadratic

__all__ = ["BARRIERS", "Barrier", "LogBarrier", "Quadratic"]
