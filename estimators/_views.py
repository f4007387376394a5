"""An unchecked reshape for the compiled kernels' packed memory.

The estimators keep their state in one flat buffer and take n-d views of its blocks at every
step. numba's ``ndarray.reshape`` checks the size and calls a helper for each view (~30 ns, about
as long as a small matrix update), and every view takes and drops a reference to the buffer
(atomic operations); a wrapped env step takes some 25 views. :func:`view` builds the C-contiguous
view directly and without an owner, like ``numba.carray`` does. The caller guarantees
``prod(shape) == a.size`` (the block layouts are fixed at construction) and that the source
outlives the view: take views only of a kernel's arguments (the Python caller holds them for the
call), never of a local temporary or allocation -- numba frees a local after its last use, and
an owner-less view does not count as one -- and never return one to Python.
:func:`unowned` is the array itself without its owner: a kernel calls it on its arguments once, so
that passing them on to the functions it calls (each a reference taken and dropped, atomically)
costs nothing. ``tests/test_views.py`` checks the results against ``reshape`` and slicing.
"""

from __future__ import annotations

from numba.core import cgutils, types
from numba.core.imputils import impl_ret_untracked
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

__all__ = ["view", "span", "unowned"]


@intrinsic
def view(typingctx, a, shape):  # type: ignore[no-untyped-def]
    """``a.reshape(shape)`` for a C-contiguous ``a`` without the size check (inside njit code only)."""
    if not isinstance(a, types.Array) or a.layout != "C" or not isinstance(shape, types.BaseTuple):
        return None  # not typed: numba reports the call as invalid for these arguments
    if not all(isinstance(s, types.Integer) for s in shape):
        return None
    result = types.Array(a.dtype, len(shape), "C")

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        source = make_array(signature.args[0])(context, builder, args[0])
        dims = [context.cast(builder, d, t, types.intp) for d, t in zip(cgutils.unpack_tuple(builder, args[1]), signature.args[1])]
        stride = source.itemsize
        strides = []
        for d in reversed(dims):  # C order: the last axis is contiguous
            strides.append(stride)
            stride = builder.mul(stride, d)
        out = make_array(signature.return_type)(context, builder)
        # no meminfo: the view owns nothing, so numba's reference counting skips it
        populate_array(out, data=source.data, shape=dims, strides=strides[::-1], itemsize=source.itemsize, meminfo=None)
        return impl_ret_untracked(context, builder, signature.return_type, out._getvalue())

    return result(a, shape), codegen


@intrinsic
def span(typingctx, a, start, stop):  # type: ignore[no-untyped-def]
    """``a[start:stop]`` of a C-contiguous 1-D ``a`` without bounds handling or an owner (see :func:`view`)."""
    if not isinstance(a, types.Array) or a.layout != "C" or a.ndim != 1:
        return None
    if not (isinstance(start, types.Integer) and isinstance(stop, types.Integer)):
        return None
    result = types.Array(a.dtype, 1, "C")

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        source = make_array(signature.args[0])(context, builder, args[0])
        first = context.cast(builder, args[1], signature.args[1], types.intp)
        last = context.cast(builder, args[2], signature.args[2], types.intp)
        data = builder.gep(source.data, [first])
        out = make_array(signature.return_type)(context, builder)
        populate_array(out, data=data, shape=[builder.sub(last, first)], strides=[source.itemsize], itemsize=source.itemsize, meminfo=None)
        return impl_ret_untracked(context, builder, signature.return_type, out._getvalue())

    return result(a, start, stop), codegen


@intrinsic
def unowned(typingctx, a):  # type: ignore[no-untyped-def]
    """``a`` (C-contiguous, any ndim) without an owner (see :func:`view`): for a kernel's own arguments."""
    if not isinstance(a, types.Array) or a.layout != "C":
        return None
    result = types.Array(a.dtype, a.ndim, "C")

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        source = make_array(signature.args[0])(context, builder, args[0])
        shape = cgutils.unpack_tuple(builder, source.shape, a.ndim)
        strides = cgutils.unpack_tuple(builder, source.strides, a.ndim)
        out = make_array(signature.return_type)(context, builder)
        populate_array(out, data=source.data, shape=shape, strides=strides, itemsize=source.itemsize, meminfo=None)
        return impl_ret_untracked(context, builder, signature.return_type, out._getvalue())

    return result(a), codegen
