"""A compiled function bound to one argument signature, called past numba's dispatcher.

A numba dispatcher types every argument of every call before it picks the compiled overload: about
0.1 us an array, but about 2.5 us a tuple of arrays or a ``structref`` (measured on this machine),
which at one call per 1 ms world step is more than the call's own arithmetic. :class:`BoundKernel`
calls the dispatcher once, finds the overload compiled for exactly those argument types, and from
then on calls that overload's entry point, which only unboxes the arguments.

The entry point does not check the arguments' types beyond what unboxing needs (an array's item
size, not its number of dimensions or its layout): the caller must hand every call arguments of the
first call's types. The world's hot loop does (its arrays are its own buffers and fresh float64
arrays of fixed shapes, and it checks the one argument that comes from outside, the twist). Where
the overload cannot be found (numba converted an argument, or its internals differ), every call
goes through the dispatcher, which gives the same results.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["BoundKernel"]


class BoundKernel:
    """``dispatcher`` bound to the argument types of its first call through :attr:`call`.

    Args:
        dispatcher: a numba ``@njit`` function.

    Attributes:
        call: the callable to use: the dispatcher until the first call, then (where found) the
            entry point of the overload that call used.
        bound: whether :attr:`call` is the overload's entry point.
    """

    __slots__ = ("bound", "call", "dispatcher")

    def __init__(self, dispatcher: Any) -> None:
        self.dispatcher = dispatcher
        self.bound = False
        self.call: Callable[..., Any] = self._first

    def _first(self, *args: Any) -> Any:
        """Call through the dispatcher (compiling or loading the overload), then bind its entry point."""
        out = self.dispatcher(*args)
        self.call = self.dispatcher
        try:
            signature = tuple(self.dispatcher.typeof_pyval(a) for a in args)
            entry = self.dispatcher.overloads[signature].entry_point
        except (AttributeError, KeyError, TypeError, ValueError):
            return out
        if callable(entry):
            self.call = entry
            self.bound = True
        return out
