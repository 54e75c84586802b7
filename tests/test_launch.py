"""Prepared kernel launches (taichi_leaf.fe.launch) against Taichi's own call: the same numbers, every kind of
argument set, and Taichi's call wherever a prepared launch does not apply."""

import numpy as np
import pytest
import taichi as ti
from taichi.lang.exception import TaichiRuntimeError

from taichi_leaf.fe import launch
from taichi_leaf.fe import loads as L
from taichi_leaf.fe import mesh as meshmod
from taichi_leaf.fe.config import Material, Solver
from taichi_leaf.fe.contact import ContactPair, Friction
from taichi_leaf.fe.solver import (
    InstabilityError,
    Pack,
    State,
    StatePack,
    _step_parallel,
)

MAT = Material()


def two_strips(contact=True):
    """Two 12 mm strips, the lower one held at x = 0 and on a spring at its far end fibre's top node,
    the upper one resting on it (rusty-like friction, mu_s > mu_k), its far end's top nodes linked to a
    body on a spring-damper to the ground, gravity: contact, friction, fibres, bodies and curves at once."""
    lo = meshmod.box_mesh(0.4, 0.04, 0.012, 8, 1, 1)
    hi = meshmod.box_mesh(0.3, 0.04, 0.012, 6, 1, 1, origin=(0.05, 0.0, 0.012))
    m = meshmod.merge(lo=lo, hi=hi)
    p, up = m.points, m.node_sets["hi"]
    m.node_sets["tip"] = up[np.isclose(p[up, 0], 0.35) & np.isclose(p[up, 2], 0.024)]
    m.node_sets["x0"] = m.node_sets["lo"][np.isclose(p[m.node_sets["lo"], 0], 0.0)]
    bc = [L.Fixed("x0"), L.RigidBody("tip", 1.5, ("tip",), "z"), L.SpringDamper("ground", "tip", 2e4, 5.0),
          L.Gravity()]
    pairs = [ContactPair("hi.z0", "lo.z1", Friction(0.4, 0.3, 20.0))] if contact else []
    return m, bc, pairs


def run(m, bc, pairs, loop, prepared, steps=300):
    """A State advanced in two calls with a trace, its energies, internal forces and a reaction read:
    every kernel a State launches. Returns the State and what was read."""
    st = State(m, MAT, bc, Solver(energy_every=50, fibre_scaling_dt=4.0e-6), contact=pairs, loop=loop)
    st.launch.on = prepared
    st.advance(steps // 2)
    st.set_trace(50, steps)
    st.launch.on = prepared       # (set_trace made a new pack and launcher)
    st.advance(steps - steps // 2)
    read = dict(energies=st.energies(), f=st.internal_forces(), reaction=st.reaction("x0"),
                trace=st.trace_rows(), now=st.trace_now())
    return st, read


def arrays(st):
    return {k: a.to_numpy() for k, a in st.arrays.items()}


@pytest.mark.parametrize("loop,contact", [("fused", True), ("parallel", False)])
def test_prepared_launches_give_taichis_own_numbers_bit_for_bit(loop, contact):
    """Two strips (contact with static friction, fibres, a body, gravity), each loop structure: every array of
    the State and everything read from it the same bit for bit with prepared launches and with Taichi's own
    call. The parallel loop without contact: its contact adds its forces with atomics, whose order the
    threads decide (that case is the next test's). The comparison catches a launch that passes an array in
    another's slot: the same run with x and v swapped in the step's prepared launch differs (or inverts)."""
    m, bc, pairs = two_strips(contact)
    ref, ref_read = run(m, bc, pairs, loop, False)
    st, read = run(m, bc, pairs, loop, True)
    used = [k[0].__name__ for k, p in st.launch.prepared.items() if isinstance(p, launch.Prepared)]
    assert ("_run_fused" if loop == "fused" else "_step_parallel") in used, used
    assert np.abs(ref.displacements()).max() > 1e-6        # the strips moved
    if loop == "parallel" and st.scatter == 1:
        # a GPU (TAICHI_LEAF_ARCH=gpu, benchmarks/gpu_check.sh): the elements scatter with atomics in an order
        # the device decides; the loop structures' own tolerance, 1e-12 of the positions
        assert np.abs(st.positions() - ref.positions()).max() < 1e-12 * np.abs(m.points).max()
        return
    a, b = arrays(ref), arrays(st)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert read["energies"] == ref_read["energies"]
    for k in ("f", "reaction", "trace", "now"):
        assert np.array_equal(read[k], ref_read[k]), k
    if loop == "parallel":      # the check can fail: x and v passed in each other's slots
        bad = State(m, MAT, bc, Solver(energy_every=50, fibre_scaling_dt=4.0e-6), loop=loop)
        bad.advance(1)
        bad.advance(1)
        p = bad.launch.prepared[(_step_parallel, (bad.scatter, bad.fw, 1))]
        names = list(StatePack.members)          # the pack's arrays, in Prepared.arrays' order
        slots = [s for s, _ in p.arrays]
        arrs = [arr for _, arr in p.arrays]
        ix, iv = names.index("x"), names.index("v")
        arrs[ix], arrs[iv] = arrs[iv], arrs[ix]
        p.arrays = list(zip(slots, arrs))
        good = State(m, MAT, bc, Solver(energy_every=50, fibre_scaling_dt=4.0e-6), loop=loop)
        good.advance(1)
        good.advance(1)
        good.advance(5)
        try:
            bad.advance(5)
            differs = not np.array_equal(bad.positions(), good.positions())
        except InstabilityError:          # (the elements took velocities for positions)
            differs = True
        assert differs


def test_prepared_launches_of_the_parallel_loop_with_contact_agree_to_round_off():
    """The parallel loop with contact (frictionless: no stick/slip decision amplifies the atomics' order):
    prepared against Taichi's call to 1e-12 of the positions, as the loop structures' own test."""
    m, bc, pairs = two_strips(True)
    pairs = [ContactPair("hi.z0", "lo.z1")]
    ref, _ = run(m, bc, pairs, "parallel", False)
    st, _ = run(m, bc, pairs, "parallel", True)
    assert any(key[0] is _step_parallel and isinstance(p, launch.Prepared)      # (a GPU takes 10 steps a launch)
               for key, p in st.launch.prepared.items())
    assert np.abs(ref.displacements()).max() > 1e-6
    assert np.abs(st.positions() - ref.positions()).max() < 1e-12 * np.abs(m.points).max()


@ti.kernel
def _vector(st: Pack, scatter: ti.template(), v: ti.types.vector(3, ti.f64)):
    for c in ti.static(range(3)):
        st.sums[c] = v[c] + scatter * 1000


@ti.kernel
def _int(st: Pack, scatter: ti.template(), n: ti.i32):
    st.sums[3] = n


@ti.kernel
def _float(st: Pack, scatter: ti.template(), t: ti.f64):
    st.sums[4] = t


@ti.kernel
def _two(st: Pack, scatter: ti.template(), n: ti.i32, t: ti.f64):
    st.sums[3] = n + t


@ti.kernel
def _returns(st: Pack, scatter: ti.template()) -> ti.f64:
    return st.sums[4] * 2.0 + scatter


def test_prepared_launch_sets_every_kind_of_value_and_leaves_the_rest_to_taichi(monkeypatch):
    """Vector, integer and float values and a template argument reach the kernel; a wrong vector length or a
    non-integer for an integer is refused naming the argument; a kernel with a return value takes Taichi's
    call (and returns), and so does one with more argument elements than a CPU kernel takes (Taichi's call
    refuses it, as without prepared launches); TAICHI_LEAF_PREPARED_LAUNCH=0 switches them off."""
    m, bc, _ = two_strips(False)
    st = State(m, MAT, bc, Solver())
    for n, t, v in ((7, 0.25, (1.0, -2.0, 3.5)), (-3, 1e-300, (0.0, 0.0, -1e300))):
        st.launch(_vector, 2, ti.Vector(v))
        st.launch(_int, 2, n)
        st.launch(_float, 2, t)
        assert list(st.sums.to_numpy()[:5]) == [v[0] + 2000, v[1] + 2000, v[2] + 2000, n, t]
    for k in (_vector, _int, _float):
        assert isinstance(st.launch.prepared[(k, (2,))], launch.Prepared), k
    with pytest.raises(ValueError, match="argument 1: a vector of 3 values"):
        st.launch(_vector, 2, ti.Vector([1.0, 2.0]))
    with pytest.raises(ValueError, match="argument 1: an integer"):
        st.launch(_int, 2, 1.5)
    assert st.launch(_returns, 3) == 2 * 1e-300 + 3
    assert st.launch.prepared[(_returns, (3,))] is False
    with pytest.raises(TaichiRuntimeError, match="Do not exceed 64"):
        st.launch(_two, 2, 1, 0.5)
    assert st.launch.prepared[(_two, (2,))] is False
    monkeypatch.setenv("TAICHI_LEAF_PREPARED_LAUNCH", "0")
    off = State(m, MAT, bc, Solver())
    assert not off.launch.on
    off.launch(_int, 1, 4)
    assert off.sums.to_numpy()[3] == 4 and not off.launch.prepared


def test_the_parallel_loop_takes_several_steps_a_launch_where_no_search_or_trace_row_falls_inside():
    """steps_per_launch = 2 (a GPU takes solver.GPU_STEPS_PER_LAUNCH) against the CPU's 1: two strips with
    frictionless contact, fibres, a body and gravity, traced every 50 steps, searched every 10; advances of 3
    (its last step alone), 148 (starting off a multiple of 2) and 149 steps. Positions to 1e-12 of the
    coordinates and trace rows to 1e-9 of each column's largest value (the sub-steps' times are summed in the
    kernel, t0 + k dt, where the single steps take them from Python: round-off, amplified by the contact's
    atomics in an order the threads decide); every 2-step launch starts on an even step, and a single step
    only where a block would not fit. A step count that is not a whole number >= 1 is refused."""
    m, bc, _ = two_strips(True)
    pairs = [ContactPair("hi.z0", "lo.z1")]
    out = {}
    for ks in (1, 2):
        st = State(m, MAT, bc, Solver(energy_every=50, fibre_scaling_dt=4.0e-6), contact=pairs, loop="parallel",
                   steps_per_launch=ks)
        assert st.steps_per_launch == ks and st.solver.contact_search_every == 10
        st.set_trace(50, 200)
        launches = []
        call = st.launch.__call__

        def counted(kernel, *args):
            if kernel is _step_parallel:
                launches.append((st.step, args[2]))
            return call(kernel, *args)

        st.launch = counted
        for n in (3, 148, 149):
            first = st.step
            starts = len(launches)
            st.advance(n)
            steps = launches[starts:]
            assert sum(k for _, k in steps) == n
            if ks == 2:      # the advance's own steps: a block at every even step where it fits
                k_at = first
                for _, k in steps:
                    assert k == (2 if k_at % 2 == 0 and k_at + 2 <= first + n else 1), (first, n, steps)
                    k_at += k
            else:
                assert all(k == 1 for _, k in steps)
        out[ks] = st.positions(), st.trace_rows()
    (x1, tr1), (x2, tr2) = out[1], out[2]
    assert np.abs(x1 - m.points).max() > 1e-6
    assert np.abs(x2 - x1).max() < 1e-12 * np.abs(m.points).max()
    assert tr1.shape == tr2.shape and len(tr1) >= 2
    scale = np.maximum(np.abs(tr1).max(axis=0), 1e-300)
    assert (np.abs(tr2 - tr1) <= 1e-9 * scale).all()
    for bad in (0, 1.5, -2, float("nan"), "4"):
        with pytest.raises(ValueError, match="steps_per_launch"):
            State(m, MAT, bc, Solver(), loop="parallel", steps_per_launch=bad)
