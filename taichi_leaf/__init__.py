"""taichi-leaf: explicit hex8 finite elements in Taichi for multi-leaf springs with friction.

The backend is chosen only at entry points: call :func:`init` once (the CLI and the test
``conftest.py`` do) before building a :class:`taichi_leaf.fe.solver.State`.
"""

import os

# Keep stdout clean for --json output: no banner on import, no info lines on init.
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
os.environ.setdefault("TI_LOG_LEVEL", "warn")

__version__ = "0.1.0"

_ARCHES = ("cpu", "gpu", "cuda", "vulkan")
# The GPU backends with float64; Taichi's own 'gpu' also probes OpenGL, which has none and whose probe
# crashes (segfault) on a machine with Mesa's EGL but no GPU.
_GPU_BACKENDS = ("cuda", "vulkan")
_initialised = None
# Taichi holds its offline-cache lock for the seconds a cache read or write takes; a lock file older than this
# was left by a process killed while holding it
CACHE_LOCK_STALE_S = 600.0


def clear_stale_cache_lock(cache_dir, max_age_s=CACHE_LOCK_STALE_S):
    """Remove Taichi's offline-cache lock ``cache_dir``/ticache.lock if older than ``max_age_s`` (with a warning).

    While the file exists Taichi can neither read nor write its cache, so every later process compiles every
    kernel anew (minutes for the step loops) and says only "Lock ... failed". Returns True if one was removed."""
    import time
    import warnings
    from pathlib import Path

    lock = Path(cache_dir) / "ticache.lock"
    try:
        age = time.time() - lock.stat().st_mtime
    except FileNotFoundError:
        return False
    if age <= max_age_s:
        return False
    lock.unlink(missing_ok=True)
    warnings.warn(f"removed a stale Taichi kernel-cache lock, {lock} ({age / 60:.0f} min old, left by a process "
                  f"killed while holding it): without it every run compiled its kernels anew", stacklevel=3)
    return True


def _env_flag(name, default, hint):
    """The environment's '0' / '1' ``name`` (``default`` if unset) as a bool; any other value a ValueError."""
    flag = os.environ.get(name, default)
    if flag not in ("0", "1"):
        raise ValueError(f"{name}={flag!r}: {hint}")
    return flag == "1"


def init(arch="cpu", threads=None, debug=False, optimize=None):
    """Initialise Taichi on ``arch`` ('cpu', 'gpu': the first of CUDA and Vulkan the machine has, 'cuda'
    or 'vulkan') in float64 (every array is float64 whatever Taichi's default). Returns the backend's
    name. A GPU arch the machine lacks raises ValueError before Taichi starts: no silent CPU fallback.

    ``optimize``: Taichi's whole-kernel passes (common subexpressions, store-to-load forwarding; its
    ``opt_level``). Their cost grows much faster than the kernel: on one core the fused step loop of a
    small model compiles in 5.5 min with them and in 28 s without, and the default spring's road step
    was no faster with them (66.5 against 54.1 us; README, "Compile time"). None takes the environment's
    TAICHI_LEAF_OPTIMIZE ('0' or '1', default '0'), so worker processes started by a sweep or a
    diagnosis inherit the choice. TAICHI_LEAF_FRONTEND_MEMO='0' leaves Taichi's Python front end without
    taichi_leaf.fe.frontend_memo (default '1': memoised, the same IR in less than half the time). On the CPU,
    ndarray to_numpy / from_numpy copy host memory (taichi_leaf.fe.host_copy) instead of compiling Taichi's
    conversion kernels.

    Calling it again with the same settings is a no-op; other settings re-initialise Taichi
    (which drops every field created before).
    """
    global _initialised
    if arch not in _ARCHES:
        raise ValueError(f"arch={arch!r}: choose one of {', '.join(_ARCHES)}")
    if optimize is None:
        optimize = _env_flag("TAICHI_LEAF_OPTIMIZE", "0", "use 0 (fast compile) or 1 (Taichi's whole-kernel passes)")
    memo = _env_flag("TAICHI_LEAF_FRONTEND_MEMO", "1", "use 1 (memoised front end, the default) or 0 (Taichi's own)")
    key = (arch, threads, debug, bool(optimize))
    if _initialised and _initialised[0] == key:
        return _initialised[1]
    import contextlib
    import sys
    import warnings

    import taichi as ti
    from taichi.lang.misc import is_arch_supported

    from .fe import frontend_memo, host_copy

    backend = arch
    if arch != "cpu":
        wanted = _GPU_BACKENDS if arch == "gpu" else (arch,)
        found = [a for a in wanted if is_arch_supported(getattr(ti, a))]
        if not found:
            raise ValueError(f"--arch {arch}: this machine has no {' or '.join(a.upper() for a in wanted)} device "
                             f"(GPU or driver missing); run with --arch cpu")
        backend = found[0]
    # (the cache's 100 MB default evicts kernels a spring of several fibre widths needs)
    kwargs = dict(default_fp=ti.f64, default_ip=ti.i32, offline_cache=True, debug=debug,
                  offline_cache_max_size_of_files=1 << 30)
    if not optimize:
        kwargs["opt_level"] = 0
    if threads is not None and arch == "cpu":
        kwargs["cpu_max_num_threads"] = int(threads)
    clear_stale_cache_lock(ti.lang.impl.default_cfg().offline_cache_file_path)
    if memo:
        frontend_memo.install()
    host_copy.install()     # (host copies of ndarrays on the CPU only: elsewhere Taichi's own)
    with contextlib.redirect_stdout(sys.stderr):   # ti.init prints its arch line on stdout
        ti.init(arch=getattr(ti, backend), **kwargs)
    running = ti.lang.impl.current_cfg().arch.name
    if backend != "cpu" and running != backend:
        warnings.warn(f"--arch {arch}: Taichi could not start {backend} and fell back to the CPU ({running})")
    _initialised = (key, running)
    return running


def is_initialised():
    return _initialised is not None


def initialised_arch():
    """The ``arch`` that ``init`` was called with (None before): what worker processes start on."""
    return _initialised[0][0] if _initialised else None
