"""Argument checks of the kernel fronts: one line naming the argument and what was wrong.

The fronts call these before a compiled kernel, which would otherwise fail to compile
on an unexpected type, or read out of bounds on an unexpected shape.
"""

import numpy as np


def array(name, a, dtype, shape, contiguous=True):
    """Check that ``a`` is a NumPy array of ``dtype`` with ``shape``; return its first extent.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    a : object
        The value passed.
    dtype : numpy dtype, or tuple of them
        The dtype(s) accepted.
    shape : int or tuple
        The number of dimensions, or the exact shape (an entry None: any extent).
    contiguous : bool
        Require C order (the kernels index such arrays through flat views).

    Raises
    ------
    TypeError
        Not an array, or the wrong dtype.
    ValueError
        The wrong number of dimensions, shape or layout.
    """
    if not isinstance(a, np.ndarray):
        raise TypeError(f"{name}: expected a NumPy array, got {type(a).__name__}")
    dtypes = dtype if isinstance(dtype, tuple) else (dtype,)
    if a.dtype not in dtypes:
        want = " or ".join(np.dtype(d).name for d in dtypes)
        raise TypeError(f"{name}: dtype {a.dtype}, expected {want}")
    if isinstance(shape, int):
        if a.ndim != shape:
            raise ValueError(f"{name}: {a.ndim}-D array of shape {a.shape}, expected {shape}-D")
    elif len(shape) != a.ndim or any(s is not None and s != t for s, t in zip(shape, a.shape)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise ValueError(f"{name}: shape {a.shape}, expected {want}")
    if contiguous and not a.flags.c_contiguous:
        raise ValueError(f"{name}: not C-contiguous (pass np.ascontiguousarray({name}))")
    if not a.flags.writeable and name.startswith("out"):
        raise ValueError(f"{name}: read-only output array")
    return a.shape[0] if a.ndim else 0


def same_shape(name, a, other_name, other):
    """Check that ``a`` has the shape of ``other``."""
    if a.shape != other.shape:
        raise ValueError(f"{name}: shape {a.shape}, expected the shape of {other_name} {other.shape}")


def size(width, height):
    """Check an image size; return it as ints."""
    w = int(width)
    h = int(height)
    if w < 1 or h < 1:
        raise ValueError(f"width, height: {width} x {height}, expected positive")
    return w, h


def proto(name, fp):
    """Check a precision prototype: a (1,) float32 or float64 array."""
    array(name, fp, (np.float32, np.float64), (1,), contiguous=False)
