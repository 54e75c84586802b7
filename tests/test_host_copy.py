"""taichi_leaf.fe.host_copy: ndarray to_numpy / from_numpy by host copies on the CPU give Taichi's own results."""

import numpy as np
import pytest
import taichi as ti
from taichi.lang._ndarray import Ndarray

from taichi_leaf.fe import host_copy

KINDS = [  # (element type, shape): every kind the State holds, and 2-D ones
    (ti.f64, (7,)), (ti.i32, (5, 3)), (ti.types.vector(3, ti.f64), (6,)), (ti.types.vector(4, ti.i32), (3,)),
    (ti.types.matrix(3, 3, ti.f64), (4,)), (ti.types.vector(2, ti.f64), (3, 5)),
]


def _original(nd, name, *args):
    fn = getattr(Ndarray, name).original
    if "matrix" in name:
        return fn(nd, *args, as_vector=int(isinstance(nd, ti.lang.matrix.VectorNdarray)))
    return fn(nd, *args)


@ti.kernel
def _double(a: ti.types.ndarray(dtype=ti.types.vector(3, ti.f64), ndim=1)):
    for i in range(a.shape[0]):
        a[i] = 2.0 * a[i] + ti.Vector([i, 0.0, -i])


@pytest.mark.parametrize("dtype, shape", KINDS)
def test_host_copies_equal_taichis_conversions_both_ways(dtype, shape):
    assert host_copy.install()
    nd = ti.ndarray(dtype, shape)
    matrix = "matrix" if isinstance(nd, (ti.lang.matrix.VectorNdarray, ti.lang.matrix.MatrixNdarray)) else ""
    to, frm = f"_ndarray{'_' + matrix if matrix else ''}_to_numpy", f"_ndarray{'_' + matrix if matrix else ''}_from_numpy"
    full = tuple(nd.arr.total_shape())
    rng = np.random.default_rng(3)
    src = rng.normal(size=full) * 1e3
    if nd.dtype == ti.i32:
        src = np.round(src).astype(np.int32)
    nd.from_numpy(src)                                       # host copy in
    got = _original(nd, to)                                  # Taichi's kernel out
    np.testing.assert_array_equal(got, src)                  # exact: a copy, no arithmetic
    _original(nd, frm, src[..., ::-1].copy())   # Taichi's kernel in
    out = nd.to_numpy()                                      # host copy out
    assert out.shape == full and out.dtype == got.dtype
    np.testing.assert_array_equal(out, src[..., ::-1])
    out[...] = 0                                             # a copy: the ndarray keeps its values
    np.testing.assert_array_equal(nd.to_numpy(), src[..., ::-1])


def test_from_numpy_casts_and_checks_as_taichi_does():
    nd = ti.ndarray(ti.i32, (4,))
    nd.from_numpy(np.array([1.9, -1.9, 3.0, 7.5]))          # float into int: truncated, as the kernel's cast
    np.testing.assert_array_equal(nd.to_numpy(), [1, -1, 3, 7])
    v = ti.ndarray(ti.types.vector(3, ti.f64), (4,))
    v.from_numpy(np.arange(24.0).reshape(4, 6)[:, ::2])     # not contiguous
    np.testing.assert_array_equal(v.to_numpy(), np.arange(24.0).reshape(4, 6)[:, ::2])
    with pytest.raises(ValueError, match="Mismatch shape"):
        v.from_numpy(np.zeros((4, 2)))
    with pytest.raises(TypeError, match="expected"):
        v.from_numpy([[0.0] * 3] * 4)


def test_kernels_see_host_writes_and_host_reads_see_kernel_writes():
    a = ti.ndarray(ti.types.vector(3, ti.f64), (5,))
    x = np.arange(15.0).reshape(5, 3)
    a.from_numpy(x)
    _double(a)
    i = np.arange(5.0)
    np.testing.assert_array_equal(a.to_numpy(), 2 * x + np.column_stack([i, 0 * i, -i]))
