"""Memos for Taichi's Python front end, which turns a kernel's Python AST into Taichi IR in every process, for
every kernel, even when the compiled kernel then comes from the disk cache (README, "Compile time").

Two of its steps redo the same work for every inlined copy of a ``ti.func`` (the hex8 element is inlined
into seven kernels, its node loops unrolled): for each AST node it formats a caret-marked source excerpt,
wrapped by ``textwrap``, as the node's debug info (``ASTTransformerContext.get_pos_info``: about half of the
front end's time), and for each call of a ``ti.func`` it reads and tokenises the function's source anew
(``getsourcelines``). Both results are pure functions of their inputs within a process, so each is memoised on
exactly what it reads: the strings and the IR are the same as without the memo (and so are the kernel-cache
keys). Written against Taichi 1.7; on a Taichi without these functions nothing is changed.
"""

import functools


@functools.cache
def install():
    """Memoise the two front-end steps (once per process). Returns whether they were found."""
    try:
        from taichi.lang import kernel_impl
        from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    except ImportError:
        return False
    if not all(hasattr(m, n) for m, n in ((ASTTransformerContext, "get_pos_info"),
                                          (kernel_impl, "getsourcelines"), (kernel_impl, "getsourcefile"))):
        return False
    ASTTransformerContext.get_pos_info = _memo_pos_info(ASTTransformerContext.get_pos_info)
    # (its one caller, _get_tree_and_ctx, builds a new list from the lines: the memo's are never changed)
    kernel_impl.getsourcelines = _memo_by_function(kernel_impl.getsourcelines)
    kernel_impl.getsourcefile = _memo_by_function(kernel_impl.getsourcefile)
    return True


def pos_info_key(ctx, node):
    """Everything ``get_pos_info(ctx, node)`` reads: the function's file, name, first line and indent, the
    node's kind and span (a block's excerpt ends above its body) and the source lines of that span."""
    body = getattr(node, "body", None)
    return (ctx.file, ctx.func.func.__name__, ctx.lineno_offset, ctx.indent, type(node).__name__,
            node.lineno, node.end_lineno, node.col_offset, node.end_col_offset,
            body[0].lineno if isinstance(body, list) and body else None,
            tuple(ctx.src[node.lineno - 1:node.end_lineno]))


def _memo_pos_info(original):
    memo = {}

    def get_pos_info(self, node):
        key = pos_info_key(self, node)
        info = memo.get(key)
        if info is None:
            info = memo[key] = original(self, node)
        return info

    get_pos_info.original = original
    return get_pos_info


def _memo_by_function(original):
    """``original(func)`` once per function object (a function's source does not change within a process)."""
    memo = {}

    def memoised(func):
        if func not in memo:
            memo[func] = original(func)
        return memo[func]

    memoised.original = original
    return memoised
