"""Work sharing for the parallel kernels: threads take work items from a shared counter.

A static split of a loop gives each thread an equal share, and the loop then lasts as
long as the slowest thread's share.  On a shared machine the threads do not run at the
same speed (here one thread to two gave 1.5-1.8x), so the kernels whose items are many
and uneven hand them out one at a time instead: each thread takes the next item when it
is done with one.

numba's on-disk cache does not notice a change here in the kernels that use it (it keys
a kernel on its own file): after editing this module, delete the ``*.nbi``/``*.nbc``
files under ``volrend/_kernels/__pycache__``.
"""

import numba as nb
import numpy as np
from numba.extending import intrinsic

# Parallel iterations that take work items from the shared counter: at least the
# number of threads, or some threads get none (the first iteration a thread runs takes
# items until none are left; the rest find none, at the cost of one atomic add each).
# A constant, as numba cannot cache a kernel that asks for the thread count, and a
# module global is frozen into the cached code.
WORKERS = 256


@intrinsic
def fetch_add(typingctx, arr, idx, val):
    """Atomically add ``val`` to element ``idx`` of the 1-D integer array ``arr`` and
    return the element's previous value (LLVM ``atomicrmw add``, monotonic ordering:
    enough to hand out distinct work items; the parallel loop's join orders the rest)."""
    sig = arr.dtype(arr, idx, val)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        v = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        return builder.atomic_rmw("add", ptr, v, "monotonic")

    return sig, codegen


@nb.njit(cache=True, inline="always")
def work_items(n, block):
    """The number of work items of ``block`` entries in ``n``, and a counter (a (1,) int64
    array at 0) from which the threads take them with :func:`take_item`."""
    return (n + block - 1) // block, np.zeros(1, dtype=np.int64)


@nb.njit(cache=True, inline="always")
def take_item(taken, nitems, block, n):
    """The entries [i0, i1) of the next work item not yet taken, or an empty range once
    all are.  In a kernel::

        nitems, taken = work_items(n, block)
        for worker in nb.prange(WORKERS):
            i0, i1 = take_item(taken, nitems, block, n)
            while i0 < i1:
                ...  # entries i0 .. i1 - 1
                i0, i1 = take_item(taken, nitems, block, n)
    """
    b = fetch_add(taken, 0, 1)
    if b >= nitems:
        return 0, 0
    return b * block, min(n, (b + 1) * block)
