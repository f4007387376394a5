"""Tests of estimators._views.view: the unchecked reshape equals ndarray.reshape and shares memory."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from estimators._views import view


@numba.njit(cache=True)
def _views_of(buf, n, p):
    a = view(buf[2 : 2 + n * p], (n, p))
    b = view(buf[: 2 * 3 * 4], (2, 3, 4))
    c = view(buf[: n * p], (1, n * p))[0]
    a[0, 0] = -1.0  # writes through to buf
    return a.copy(), b.copy(), c.copy(), a.strides[0], b.strides[0], b.strides[1]  # copies own their memory


def test_view_is_the_reshape_and_shares_memory() -> None:
    buf = np.arange(40.0)
    ref = buf.copy()
    a, b, c, sa, sb0, sb1 = _views_of(buf, 5, 3)
    ref[2] = -1.0
    np.testing.assert_array_equal(buf, ref)
    np.testing.assert_array_equal(a, ref[2:17].reshape(5, 3))
    np.testing.assert_array_equal(b, ref[:24].reshape(2, 3, 4))
    np.testing.assert_array_equal(c, ref[:15])
    assert (sa, sb0, sb1) == (24, 96, 32)


def test_view_refuses_a_non_contiguous_array() -> None:
    @numba.njit
    def strided(buf):
        return view(buf[::2], (2, 2))

    with pytest.raises(numba.core.errors.TypingError):
        strided(np.arange(8.0))
