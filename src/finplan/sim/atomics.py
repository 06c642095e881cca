"""Acquire loads and release stores of an int64 array's element, for compiled loops on two threads.

The force loop and the maker of its inputs (:func:`finplan.sim.kernel.gen_ahead`) run at the same time on
two threads where a second CPU may be used: the maker publishes how many steps' inputs it has written (a
release store), the loop reads that count (an acquire load) before it reads those inputs, and publishes
in turn how many it has read, so that the maker writes a slot of its ring again only after the loop has
read it.  A plain load in a loop may be hoisted out of it by the compiler; these are LLVM's atomic
``load acquire`` / ``store release`` (on x86 an ordinary ``mov``: they cost nothing beyond what they
forbid the compiler to move).  A loop that has waited a while gives its CPU away (libc's ``usleep``, called
by its address: :func:`call_sleep`), so that on a busy machine the thread it waits for gets to run.

Without numba the two functions are plain indexing (the plain-Python loops never run on two threads).
"""

from __future__ import annotations

__all__ = ["HAVE_NUMBA", "load_acquire", "store_release", "call_sleep", "load_acquire_py", "store_release_py",
           "call_sleep_py", "usleep_address"]


def load_acquire(a, i):  # pragma: no cover - the compiled version replaces it where numba is installed
    """``a[i]`` (an int64 array), read with acquire ordering."""
    return a[i]


def store_release(a, i, v):  # pragma: no cover - the compiled version replaces it where numba is installed
    """``a[i] = v`` (an int64 array), written with release ordering."""
    a[i] = v


def call_sleep(addr, us):  # pragma: no cover - the compiled version replaces it where numba is installed
    """Call the C function ``int f(unsigned int)`` at address ``addr`` with ``us`` (libc's ``usleep``):
    a waiting loop gives its CPU away.  (Plain Python: nothing.)"""
    return 0


load_acquire_py, store_release_py, call_sleep_py = load_acquire, store_release, call_sleep


def usleep_address() -> int:
    """The address of libc's ``usleep`` (0 where it is not found)."""
    import sys

    if not sys.platform.startswith("linux"):
        return 0
    try:
        import ctypes

        return int(ctypes.cast(ctypes.CDLL(None).usleep, ctypes.c_void_p).value or 0)
    except (OSError, AttributeError):  # pragma: no cover - a libc without usleep
        return 0

HAVE_NUMBA = False
try:  # pragma: no branch
    from llvmlite import ir as _ir
    from numba import types as _types
    from numba.core import cgutils as _cgutils
    from numba.extending import intrinsic as _intrinsic

    from ..jitload import lean_cache_loads

    lean_cache_loads()

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - optional dependency (finplan[sim])
    pass

if HAVE_NUMBA:

    def _item_pointer(context, builder, aryty, ary, idx):
        arr = context.make_array(aryty)(context, builder, ary)
        return _cgutils.get_item_pointer(context, builder, aryty, arr, [idx], wraparound=False)

    @_intrinsic
    def load_acquire(typingctx, a, i):  # noqa: F811 - the compiled twin of the plain function above
        if not (isinstance(a, _types.Array) and a.dtype == _types.int64 and a.ndim == 1):
            return None
        sig = _types.int64(a, _types.intp)

        def codegen(context, builder, signature, args):
            idx = context.cast(builder, args[1], signature.args[1], _types.intp)
            ptr = _item_pointer(context, builder, signature.args[0], args[0], idx)
            return builder.load_atomic(ptr, "acquire", 8)

        return sig, codegen

    @_intrinsic
    def store_release(typingctx, a, i, v):  # noqa: F811 - the compiled twin of the plain function above
        if not (isinstance(a, _types.Array) and a.dtype == _types.int64 and a.ndim == 1):
            return None
        sig = _types.void(a, _types.intp, _types.int64)

        def codegen(context, builder, signature, args):
            idx = context.cast(builder, args[1], signature.args[1], _types.intp)
            val = context.cast(builder, args[2], signature.args[2], _types.int64)
            ptr = _item_pointer(context, builder, signature.args[0], args[0], idx)
            builder.store_atomic(val, ptr, "release", 8)
            return context.get_dummy_value()

        return sig, codegen

    @_intrinsic
    def call_sleep(typingctx, addr, us):  # noqa: F811 - the compiled twin of the plain function above
        if not (isinstance(addr, _types.Integer) and isinstance(us, _types.Integer)):
            return None
        sig = _types.int32(addr, us)

        def codegen(context, builder, signature, args):
            a = context.cast(builder, args[0], signature.args[0], _types.int64)
            u = context.cast(builder, args[1], signature.args[1], _types.uint32)
            fnty = _ir.FunctionType(_ir.IntType(32), [_ir.IntType(32)])
            fn = builder.inttoptr(a, fnty.as_pointer())
            return builder.call(fn, [u])

        return sig, codegen
