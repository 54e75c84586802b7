"""Prepared kernel launches: a State's kernels launched with its argument pack without Taichi's per-call
argument handling (README, "Performance", "Prepared launches").

Taichi's ``Kernel.__call__`` takes ~0.7 ms with the State's pack here: it rebuilds the kernel's cache key from
every argument (each of the pack's ~57 arrays type-checked, ``TaichiCallableTemplateMapper.extract``), walks
every argument through a chain of type tests to set it (``recursive_set_args``) and looks the compiled kernel
up again (``Program.compile_kernel``). For the same pack, template arguments and kernel, all of that is the
same at every call. A ``Prepared`` launch does it once: the kernel is materialised and compiled by Taichi's
own ``ensure_compiled`` and ``compile_kernel``, the pack's arrays are listed once, and a call then makes a new
launch context (the launch turns a context's array handles into raw pointers, so one cannot be used twice),
sets the pack, its arrays in the slots Taichi gives them (after the kernel's own arguments) and the values,
and launches. The same calls as Taichi's own launch, in the same order: the results are Taichi's bit for bit
(``tests/test_launch.py``). Written against Taichi 1.7; kernels it does not cover (returns, prints, other
argument kinds) and other Taichi versions take Taichi's own call, and so does everything with
``TAICHI_LEAF_PREPARED_LAUNCH=0``.
"""

import os

try:
    from taichi.lang import impl
    from taichi.lang._ndarray import Ndarray
    from taichi.lang.argpack import ArgPack, ArgPackType
    from taichi.lang.matrix import MatrixType
    from taichi.types import primitive_types
    from taichi.types.annotations import template
    from taichi.types.utils import is_signed
    _INTERNALS = True
except ImportError:      # another Taichi: its own call everywhere
    _INTERNALS = False


def enabled():
    """Prepared launches are used: Taichi's internals found and not switched off."""
    return _INTERNALS and os.environ.get("TAICHI_LEAF_PREPARED_LAUNCH", "1") != "0"


# Taichi's limit on argument elements of a CPU kernel (the pack, each of its members, each value), which its
# own call checks
MAX_ARGS = 64


class Unsupported(Exception):
    """A kernel or argument a prepared launch does not cover (Taichi's own call is used)."""


def _setter(ann, slot):
    """Function(ctx, value) setting a value argument of annotation ``ann`` in ``slot`` as Taichi does."""
    if isinstance(ann, MatrixType) and ann.ndim == 1 and id(ann.dtype) in primitive_types.real_type_ids:
        n = ann.n

        def set_vector(ctx, v):
            if len(v) != n:
                raise ValueError(f"argument {slot}: a vector of {n} values needed, got {len(v)}")
            for i in range(n):
                ctx.set_struct_arg_float((slot, i), float(v[i]))
        return set_vector
    if id(ann) in primitive_types.real_type_ids:
        return lambda ctx, v: ctx.set_arg_float((slot,), float(v))
    if id(ann) in primitive_types.integer_type_ids and is_signed(ann):
        def set_int(ctx, v):
            if int(v) != v:
                raise ValueError(f"argument {slot}: an integer needed, got {v!r}")
            ctx.set_arg_int((slot,), int(v))
        return set_int
    raise Unsupported(f"argument annotation {ann}")


class Prepared:
    """Launches of ``kernel(pack, *templates, *values)`` for one pack and one set of template arguments;
    ``prepared(*values)`` launches it."""

    def __init__(self, kernel, pack, templates, values):
        primal = getattr(kernel, "_primal", None)
        if primal is None:
            raise Unsupported("not a Taichi kernel")
        anns = [a.annotation for a in primal.arguments]
        if not anns or not isinstance(anns[0], ArgPackType) or not isinstance(pack, ArgPack):
            raise Unsupported("the first argument is not an argument pack")
        nt = len(templates)
        if not all(isinstance(a, template) for a in anns[1:1 + nt]) or len(anns) != 1 + nt + len(values):
            raise Unsupported("arguments are not (pack, templates, values)")
        members = anns[0].members
        if 1 + len(members) + len(values) > MAX_ARGS:
            raise Unsupported("too many arguments")        # (Taichi's call says so)
        key = primal.ensure_compiled(pack, *templates, *values)      # materialises (front end) on first use
        if primal.return_type is not None or primal.has_print:
            raise Unsupported("a kernel with a return value or a print")
        self.t_kernel = primal.compiled_kernels[key]
        self.prog = impl.get_runtime().prog
        self.compiled = self.prog.compile_kernel(self.prog.config(), self.prog.get_device_caps(), self.t_kernel)
        self.pack = pack                                 # held: its arrays must outlive the launches
        arrays = []
        for name in members:
            member = pack[name]
            if isinstance(member, Ndarray):
                if member.grad is not None:
                    raise Unsupported(f"pack member {name} has a gradient")
                arrays.append(member.arr)
            elif isinstance(member, ArgPack):
                raise Unsupported(f"pack member {name} is a nested pack")
        # Taichi's slots: the pack 0, the values 1.., then the pack's arrays in member order
        self.arrays = [((1 + len(values) + i,), arr) for i, arr in enumerate(arrays)]
        self.setters = [_setter(ann, 1 + i) for i, ann in enumerate(anns[1 + nt:])]
        self.argpack = pack._ArgPack__argpack

    def __call__(self, *values):
        ctx = self.t_kernel.make_launch_context()
        ctx.set_arg_argpack((0,), self.argpack)
        for setter, v in zip(self.setters, values):
            setter(ctx, v)
        for slot, arr in self.arrays:
            ctx.set_arg_ndarray(slot, arr)
        self.prog.launch_kernel(self.compiled, ctx)


class Launcher:
    """A State's kernel launches with its pack: ``launcher(kernel, *args)`` is ``kernel(pack, *args)``, through
    one Prepared launch per kernel and template arguments (Taichi's own call where one does not apply)."""

    def __init__(self, pack):
        self.pack = pack
        self.prepared = {}
        self.on = enabled()

    def __call__(self, kernel, *args):
        if not self.on:
            return kernel(self.pack, *args)
        nt = _template_count(kernel)
        key = (kernel, args[:nt])
        p = self.prepared.get(key)
        if p is None:
            try:
                p = Prepared(kernel, self.pack, args[:nt], args[nt:])
            except Unsupported:
                p = False
            self.prepared[key] = p
        if p is False:
            return kernel(self.pack, *args)
        p(*args[nt:])
        return None


_TEMPLATES = {}


def _template_count(kernel):
    """How many template arguments follow a kernel's first argument (its pack)."""
    n = _TEMPLATES.get(kernel)
    if n is None:
        primal = getattr(kernel, "_primal", None)
        anns = [a.annotation for a in primal.arguments[1:]] if primal is not None else []
        n = next((k for k, a in enumerate(anns) if not isinstance(a, template)), len(anns))
        _TEMPLATES[kernel] = n
    return n
