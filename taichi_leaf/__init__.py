"""taichi-leaf: explicit hex8 finite elements in Taichi for multi-leaf springs with friction.

The backend is chosen only at entry points: call :func:`init` once (the CLI and the test
``conftest.py`` do) before building a :class:`taichi_leaf.solver.State`.
"""

import os

# Keep stdout clean for --json output: no banner on import, no info lines on init.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
os.environ.setdefault("TI_LOG_LEVEL", "warn")

__version__ = "0.1.0"

_ARCHES = ("cpu", "gpu", "cuda", "vulkan")
_initialised = None


def init(arch="cpu", fp64=True, threads=None, debug=False):
    """Initialise Taichi on ``arch`` ('cpu', 'gpu', 'cuda' or 'vulkan'), float64 by default.

    Calling it again with the same settings is a no-op; other settings re-initialise Taichi
    (which drops every field created before).
    """
    global _initialised
    if arch not in _ARCHES:
        raise ValueError(f"arch={arch!r}: choose one of {', '.join(_ARCHES)}")
    key = (arch, fp64, threads, debug)
    if _initialised == key:
        return
    import contextlib
    import sys

    import taichi as ti

    kwargs = dict(default_fp=ti.f64 if fp64 else ti.f32, default_ip=ti.i32,
                  offline_cache=True, debug=debug)
    if threads is not None and arch == "cpu":
        kwargs["cpu_max_num_threads"] = int(threads)
    with contextlib.redirect_stdout(sys.stderr):   # ti.init prints its arch line on stdout
        ti.init(arch=getattr(ti, arch), **kwargs)
    _initialised = key


def is_initialised():
    return _initialised is not None
