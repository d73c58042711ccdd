"""Work sharing for the kernels: threads take work items from a shared counter.

A static split of a loop gives each thread an equal share, and the loop then lasts as
long as the slowest thread's share.  On a shared machine the threads do not run at the
same speed (here one thread to two gave 1.5-1.8x), so the kernels hand their items out
one at a time instead: each thread takes the next item when it is done with one.

The kernels are serial ``nogil`` functions; the thread team of :mod:`.threads` calls one
on several Python threads at once, all sharing one control array ``ctl`` (int64,
:data:`CTL_SIZE` entries: the next item, the items done, the cancel flag, the number
of items, the entries per item).  A kernel's loop over ``n`` entries reads::

    i0, i1 = first_item(ctl, n)
    while i0 < i1:
        ...  # entries i0 .. i1 - 1
        i0, i1 = next_item(ctl, n)

so the kernel checks the cancel flag once per work item and counts the items done
(the calling thread reads both for Ctrl-C and the progress callback).  The two are
plain compiled functions, not inlined: a call per work item costs nothing measurable,
and each kernel then compiles faster (an inlined helper is copied and typed again at
every call site: the per-voxel kernels 0.1-0.3 s less each).

numba's on-disk cache does not notice a change here in the kernels that use it (it keys
a kernel on its own file): after editing this module, delete the ``*.nbi``/``*.nbc``
files under ``volrend/_kernels/__pycache__`` (or use an empty ``NUMBA_CACHE_DIR``).
"""

import numba as nb
from numba.extending import intrinsic

# Entries of the control array shared by a team's threads.
NEXT = 0     # the next work item to hand out
DONE = 1     # work items finished
CANCEL = 2   # non-zero: take no more items
TOTAL = 3    # the number of work items (written by the kernel)
BLOCK = 4    # entries per work item (written by the caller)
SLOT = 5     # thread slots handed out (see thread_slot)
CTL_SIZE = 8


@intrinsic
def fetch_add(typingctx, arr, idx, val):
    """Atomically add ``val`` to element ``idx`` of the 1-D integer array ``arr`` and
    return the element's previous value (LLVM ``atomicrmw add``, monotonic ordering:
    enough to hand out distinct work items; the threads' join orders the rest).  With
    ``val = 0`` it is an atomic read the compiler cannot hoist out of a loop."""
    sig = arr.dtype(arr, idx, val)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        v = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        return builder.atomic_rmw("add", ptr, v, "monotonic")

    return sig, codegen


@nb.njit(cache=True, inline="always")
def _take(ctl, n, block, nitems):
    if fetch_add(ctl, CANCEL, 0) != 0:
        return 0, 0
    b = fetch_add(ctl, NEXT, 1)
    if b >= nitems:
        return 0, 0
    i1 = (b + 1) * block
    return b * block, (i1 if i1 < n else n)


@nb.njit(cache=True, nogil=True)
def first_item(ctl, n):
    """The entries [i0, i1) of the first work item this thread takes out of ``n``
    entries (``ctl[BLOCK]`` entries an item), or an empty range when none is left or
    the run is cancelled.  Also records the number of items in ``ctl[TOTAL]``."""
    block = ctl[BLOCK]
    nitems = (n + block - 1) // block
    ctl[TOTAL] = nitems
    return _take(ctl, n, block, nitems)


@nb.njit(cache=True, nogil=True)
def next_item(ctl, n):
    """Count the item just finished as done and take the next one (as :func:`first_item`)."""
    fetch_add(ctl, DONE, 1)
    block = ctl[BLOCK]
    nitems = (n + block - 1) // block
    return _take(ctl, n, block, nitems)


@nb.njit(cache=True, nogil=True)
def thread_slot(ctl):
    """A number of this thread's own in the run, 0, 1, ... (one call per thread at the
    start of a kernel): the row of a per-thread scratch array.  A team of n threads gets
    0 .. n - 1."""
    return fetch_add(ctl, SLOT, 1)
