"""Calling a compiled kernel without numba's per-call dispatch.

numba's dispatcher types every argument on every call to pick the compiled overload;
for the kernels' parameter namedtuples (KernelParams: 69 fields) that alone took about
10 us a call, as long as the rest of the mission step at N = 4. `Direct` picks the
overload on the first call and calls its entry point from then on. The entry point
refuses an argument of another type or dtype (TypeError: then the dispatcher is asked
again), but not an array of other dimensions or layout: only for callers that pass the
same kinds of arrays every time (Mission.step normalises its own).
"""

from __future__ import annotations

__all__ = ["Direct"]


class Direct:
    """`Direct(kernel)(*args)` is `kernel(*args)`, dispatched on the first call only."""

    def __init__(self, kernel) -> None:
        self.kernel = kernel
        self._entry = None

    def __call__(self, *args):
        if self._entry is not None:
            try:
                return self._entry(*args)
            except TypeError:
                self._entry = None
        out = self.kernel(*args)  # compiles (or loads) the overload for these types
        sig = tuple(self.kernel.typeof_pyval(a) for a in args)
        overload = self.kernel.overloads.get(sig)
        self._entry = overload.entry_point if overload is not None else None
        return out
