"""CasADi functions evaluated through a FunctionBuffer on fixed numpy arrays, by port name.

``FunctionBuffer(f)`` allocates one array per input and output of ``f`` (its nonzeros,
column-major) and binds them to a CasADi ``FunctionBuffer``: ``buffer.inp["w"][:] = ...``,
``buffer()``, then read ``buffer.out["dw"]``. ``bind_input`` makes an input read another
array in place (e.g. another function's output), so that chained functions share memory
instead of copying.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

__all__ = ["FunctionBuffer"]


class FunctionBuffer:
    """A CasADi function with preallocated input and output arrays, addressed by port name."""

    def __init__(self, function: ca.Function) -> None:
        self.function = function
        names_in, names_out = function.name_in(), function.name_out()
        self.inp: dict[str, NDArray[np.float64]] = {
            name: np.zeros(function.nnz_in(i)) for i, name in enumerate(names_in)
        }
        self.out: dict[str, NDArray[np.float64]] = {
            name: np.zeros(function.nnz_out(i)) for i, name in enumerate(names_out)
        }
        self._index_in = {name: i for i, name in enumerate(names_in)}
        self._buffer: Any
        self._buffer, self._evaluate = function.buffer()
        for i, name in enumerate(names_in):
            self._buffer.set_arg(i, self.inp[name].data)
        for i, name in enumerate(names_out):
            self._buffer.set_res(i, self.out[name].data)

    def bind_input(self, name: str, array: NDArray[np.float64]) -> None:
        """Read input ``name`` from ``array`` (e.g. another function's output array), which
        must be a contiguous float array of the input's size and outlive this buffer's use."""
        index = self._index_in[name]
        if array.dtype != np.float64 or array.shape != self.inp[name].shape or not array.flags.c_contiguous:
            raise ValueError(f"input `{name}` needs a contiguous float array of shape {self.inp[name].shape}")
        self.inp[name] = array
        self._buffer.set_arg(index, array.data)

    def __call__(self) -> None:
        self._evaluate()
