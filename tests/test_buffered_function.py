"""eelume.codegen.BufferedFunction: calls on preallocated arrays, and on arrays given by the
caller (``args=``: e.g. views of another function's output buffers, read in place)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from eelume.codegen import BufferedFunction
from eelume.errors import CodegenError


def _function() -> ca.Function:
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2)
    return ca.Function("f", [x, y], [ca.vertcat(x * y[0] + y[1], ca.sum1(x))])


def test_given_args_are_read_in_place():
    producer = np.arange(10.0)  # y is read from producer[4:6], x from its own array
    x = np.array([1.0, 2.0, 3.0])
    f = BufferedFunction(_function(), args=[x, producer[4:6]])
    f()
    assert np.array_equal(f.res[0], [4.0 * 1 + 5, 4.0 * 2 + 5, 4.0 * 3 + 5, 6.0])
    x[:] = [0.0, -1.0, 1.0]  # changed in place, no copy into the function
    producer[4:6] = [2.0, 0.5]
    f()
    assert np.array_equal(f.res[0], [0.5, -1.5, 2.5, 0.0])


@pytest.mark.parametrize(
    "args",
    [
        [np.zeros(3)],  # one input missing
        [np.zeros(3), np.zeros(3)],  # wrong size
        [np.zeros(3, dtype=np.float32), np.zeros(2)],  # wrong type
        [np.zeros(6)[::2], np.zeros(2)],  # not contiguous
    ],
)
def test_bad_args_are_refused(args):
    with pytest.raises(CodegenError, match="contiguous float64"):
        BufferedFunction(_function(), args=args)
