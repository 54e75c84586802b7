"""Host copies of Taichi ndarrays on the CPU without Taichi's conversion kernels.

Taichi's ``ndarray.to_numpy()`` and ``from_numpy()`` launch a kernel of its own (``ndarray_to_ext_arr`` and
three more), and every combination of dtype, element shape and dimension of an ndarray materialises and
compiles another instance of it: in a road-run process 2.1 s of compiles on an empty kernel cache and 0.5 s of
front end on a full one (README, "Compile time"), and a launch with Python's argument handling at every
energy sample. On the CPU an ndarray is one host allocation in C order, element dimensions last, so its
values are copied with numpy from that memory instead (``Program.get_ndarray_data_ptr_as_int``): the same
numbers, the same shape and dtype checks and errors, a new array for every read. On any other arch, or on a
Taichi without that call, nothing changes. Written against Taichi 1.7.
"""

import ctypes
import functools

import numpy as np


@functools.cache
def install():
    """Route ndarray to_numpy / from_numpy through host copies on the CPU (once per process). Returns whether
    Taichi has what they need."""
    try:
        from taichi._lib import core
        from taichi.lang import impl
        from taichi.lang._ndarray import Ndarray
        from taichi.lang.util import to_numpy_type
    except ImportError:
        return False
    names = ("_ndarray_to_numpy", "_ndarray_matrix_to_numpy", "_ndarray_from_numpy", "_ndarray_matrix_from_numpy")
    if not all(hasattr(Ndarray, n) for n in names) or not hasattr(core.Program, "get_ndarray_data_ptr_as_int"):
        return False
    cpu = {core.Arch.x64, core.Arch.arm64}

    def view(nd):
        """A numpy view of ndarray ``nd``'s memory, or None where it is not host memory."""
        if impl.current_cfg().arch not in cpu:
            return None
        impl.get_runtime().sync()       # (CPU launches return when done; this keeps that an assumption of Taichi's)
        shape = tuple(nd.arr.total_shape())
        dtype = np.dtype(to_numpy_type(nd.dtype))
        size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize      # (Taichi has no empty ndarray)
        ptr = impl.get_runtime().prog.get_ndarray_data_ptr_as_int(nd.arr)
        return np.frombuffer((ctypes.c_char * size).from_address(ptr), dtype).reshape(shape)

    def reader(original):
        def to_numpy(self, *args, **kwargs):
            v = view(self)
            return original(self, *args, **kwargs) if v is None else v.copy()
        return to_numpy

    def writer(original):
        def from_numpy(self, arr, *args, **kwargs):
            v = view(self)
            if v is None:
                return original(self, arr, *args, **kwargs)
            if not isinstance(arr, np.ndarray):
                raise TypeError(f"{np.ndarray} expected, but {type(arr)} provided")
            if v.shape != tuple(arr.shape):
                raise ValueError(f"Mismatch shape: {v.shape} expected, but {tuple(arr.shape)} provided")
            np.copyto(v, arr, casting="unsafe")     # as Taichi's kernel: each value cast to the ndarray's dtype
            return None
        return from_numpy

    for n in names:
        original = getattr(Ndarray, n)
        setattr(Ndarray, n, (reader if "to_numpy" in n else writer)(original))
        getattr(Ndarray, n).original = original
    return True
