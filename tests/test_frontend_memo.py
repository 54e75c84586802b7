import inspect

import numpy as np
import pytest
import taichi as ti
from taichi.lang import kernel_impl
from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext

from taichi_leaf.fe import frontend_memo


def test_the_memoised_front_end_gives_taichis_own_debug_info_sources_and_errors(monkeypatch):
    """taichi_leaf.fe.frontend_memo: for every AST node of a kernel that inlines a ti.func three times (a static
    loop; the func has multi-line blocks) the memo returns the very string Taichi's own get_pos_info builds
    (compared call by call), the inlined copies are served from it, the kernel computes what it should, and a
    faulty kernel's error names its file, line and the caret as before. The source memo returns what inspect
    reads, the same lines at every call."""
    assert frontend_memo.install()      # (taichi_leaf.init installed it already; a second call is a no-op)
    memo = ASTTransformerContext.get_pos_info
    original = memo.original
    calls = []

    def checked(self, node):
        got = memo(self, node)
        calls.append((got, original(self, node)))
        return got

    monkeypatch.setattr(ASTTransformerContext, "get_pos_info", checked)

    @ti.func
    def quadruple_if_positive(x):
        y = x
        for _ in range(2):
            if y > 0.0:
                y = y * 2.0
        return y

    @ti.kernel
    def add_three(a: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        for i in range(a.shape[0]):
            for j in ti.static(range(3)):
                a[i] += quadruple_if_positive(a[i] + j)

    a = np.ones(4)
    add_three(a)
    np.testing.assert_array_equal(a, 153.0)    # 1 + 4 = 5, 5 + 4 (5 + 1) = 29, 29 + 4 (29 + 2) = 153
    assert len(calls) > 50
    assert all(got == own for got, own in calls)
    assert len({got for got, _ in calls}) < 0.6 * len(calls)    # the copies repeat: the memo serves them

    @ti.kernel
    def faulty(a: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        for i in range(a.shape[0]):
            a[i] = undefined_name * 2.0   # noqa: F821

    calls.clear()
    with pytest.raises(ti.TaichiNameError) as err:
        faulty(a)
    line = inspect.getsourcelines(faulty.__wrapped__)[1] + 3      # (from the decorator's line)
    assert f'{__file__}", line {line}' in str(err.value) and "undefined_name" in str(err.value)
    assert "^^^" in str(err.value)
    assert calls and all(got == own for got, own in calls)

    lines = kernel_impl.getsourcelines(quadruple_if_positive.func.func)
    assert lines == inspect.getsourcelines(quadruple_if_positive.func.func)
    assert kernel_impl.getsourcelines(quadruple_if_positive.func.func) is lines
