"""CasADi functions evaluated in place on numpy arrays (``Function.buffer``).

A plain call of a CasADi function from Python converts every argument to a ``DM`` and every
result back, some tens of microseconds a call; the controller, the safety filter, the current
estimator and the plant each call theirs every control step. Here each input and output is one
flat float64 array of its nonzeros (column-major), allocated once, and a call converts nothing.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class InPlaceCall:
    """``io[name]`` holds each input's and output's nonzeros; fill the inputs, call, read the
    outputs. A dense input or output of shape (r, c) is ``io[name].reshape(c, r)`` in C order
    (its transpose)."""

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        self._buffer, self._trigger = function.buffer()  # the buffer must outlive every call
        self.io: dict[str, np.ndarray] = {}
        for i, name in enumerate(function.name_in()):
            self.io[name] = np.zeros(function.nnz_in(i))
            self._buffer.set_arg(i, memoryview(self.io[name]))
        for i, name in enumerate(function.name_out()):
            self.io[name] = np.zeros(function.nnz_out(i))
            self._buffer.set_res(i, memoryview(self.io[name]))

    def __call__(self) -> None:
        self._trigger()

    def stats(self) -> dict:
        return self._buffer.stats()
