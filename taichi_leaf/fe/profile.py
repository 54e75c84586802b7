"""Per-step profile of a State: what a time step of the fused loop spends on each part.

Each part runs alone in a serial loop of its own kernel (the fused loop's structure) for the same number
of steps: element forces, contact forces (the step loop's evaluation of every slave: stick forces and skip
countdowns advance), the contact search (per call, divided by the search interval), rigid bodies, the fibre
(node) updates; the whole step is ``State.advance``. The parts that change the state run on it and the state
is restored afterwards.
"""

import time

import taichi as ti

from . import hex8
from .contact import contact_force
from .solver import Pack, body_forces, contact_search, fibre_update, gravity_at


@ti.kernel
def _elements(st: Pack, scatter: ti.template(), n: ti.i32):
    ti.loop_config(serialize=True)
    for _ in range(n):
        for e in range(st.conn.shape[0]):
            hex8.element_force(st, e, scatter)


@ti.kernel
def _contact(st: Pack, scatter: ti.template(), ndt: ti.types.vector(2, ti.f64)):
    ti.loop_config(serialize=True)
    for _ in range(ti.cast(ndt[0], ti.i32)):
        for k in range(st.sl_node.shape[0]):
            contact_force(st, k, ndt[1], 1)


@ti.kernel
def _search(st: Pack, scatter: ti.template(), n: ti.i32):
    ti.loop_config(serialize=True)
    for _ in range(n):
        contact_search(st)


@ti.kernel
def _bodies(st: Pack, scatter: ti.template(), fw: ti.template(), ntd: ti.types.vector(3, ti.f64)):
    ti.loop_config(serialize=True)
    for _ in range(ti.cast(ntd[0], ti.i32)):
        body_forces(st, scatter, fw, ntd[1], ntd[2], 0)


@ti.kernel
def _fibres(st: Pack, scatter: ti.template(), fw: ti.template(), ntd: ti.types.vector(3, ti.f64)):
    ti.loop_config(serialize=True)
    for _ in range(ti.cast(ntd[0], ti.i32)):
        fg = gravity_at(st, ntd[1])
        for f in range(st.fib.shape[0]):
            fibre_update(st, scatter, fw, f, ntd[1], ntd[2], 0.0, fg)


def step_profile(st, steps=2000, repeats=3):
    """Seconds per step of each part and of the whole step (medians of ``repeats``); the State is restored.
    Returns dict(parts={name: s per step}, step_s, other_s (the step less the parts: loop overhead,
    curve lookups, atomics), shares). The parts' probes follow the fused (CPU) loop: for the parallel one
    (a GPU's) only the whole step is timed (parts empty)."""
    import statistics

    saved = {k: a.to_numpy() for k, a in st.arrays.items()}
    step0, time0 = st.step, st.time
    every = st.solver.contact_search_every
    probes = dict(
        elements=lambda n: st.launch(_elements, st.scatter, n),
        contact=lambda n: st.launch(_contact, st.scatter, ti.Vector([n, st.dt])),
        search=lambda n: st.launch(_search, st.scatter, max(1, n // every)),
        bodies=lambda n: st.launch(_bodies, st.scatter, st.fw, ti.Vector([n, st.time, st.dt])),
        nodes=lambda n: st.launch(_fibres, st.scatter, st.fw, ti.Vector([n, st.time, st.dt])),
        step=lambda n: st.advance(n))
    if st.loop != "fused":
        probes = dict(step=probes["step"])
    out = {}

    def restore():
        for k, a in saved.items():
            st.arrays[k].from_numpy(a)

    for name, fn in probes.items():
        restore()    # the warm-up too: the previous probe left the State 2000 steps on (nodes: in free flight)
        fn(2)                                            # compile outside the timing
        times = []
        for _ in range(repeats):
            restore()
            t0 = time.perf_counter()
            fn(steps)
            ti.sync()
            times.append((time.perf_counter() - t0) / steps)
        out[name] = statistics.median(times)
    restore()
    st.step, st.time = step0, time0                      # advance() counted the profile's steps
    step = out.pop("step")
    parts = out
    return dict(parts=parts, step_s=step, other_s=step - sum(parts.values()),
                shares={k: v / step for k, v in parts.items()}, steps=steps, elements=st.n_elements,
                slave_nodes=int(len(st.contact_data["sl_node"])), fibres=int(st.fib.shape[0]))
