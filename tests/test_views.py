"""Tests of estimators._views: ``view``/``span`` equal reshape/slicing, ``unowned`` is the array; all share memory."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from estimators._views import span, unowned, view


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


@numba.njit(cache=True)
def _unowned_of(mat, vec):
    m, v = unowned(mat), unowned(vec)
    m[1, 2] = -1.0  # writes through
    s = span(v, 1, 3)
    s[0] = -2.0
    return m.copy(), m.strides[0], m.strides[1], v.copy(), s.copy()


def test_unowned_is_the_array_and_shares_memory() -> None:
    mat, vec = np.arange(12.0).reshape(3, 4), np.arange(5.0)
    ref_mat, ref_vec = mat.copy(), vec.copy()
    m, s0, s1, v, s = _unowned_of(mat, vec)
    ref_mat[1, 2], ref_vec[1] = -1.0, -2.0
    np.testing.assert_array_equal(mat, ref_mat)
    np.testing.assert_array_equal(vec, ref_vec)
    np.testing.assert_array_equal(m, ref_mat)
    np.testing.assert_array_equal(v, ref_vec)
    np.testing.assert_array_equal(s, ref_vec[1:3])
    assert (s0, s1) == (32, 8)


def test_unowned_refuses_a_non_contiguous_array() -> None:
    @numba.njit
    def strided(buf):
        return unowned(buf[::2])

    with pytest.raises(numba.core.errors.TypingError):
        strided(np.arange(8.0))
