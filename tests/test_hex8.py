"""Element-level verification of the hex8 formulation and of the Taichi kernels against numpy."""

import numpy as np
import pytest
import taichi as ti
from im_element import im_stiffness

from taichi_leaf.fe import hex8, loads
from taichi_leaf.fe import mesh as meshmod
from taichi_leaf.fe.config import Material
from taichi_leaf.fe.solver import State

MAT = Material()


def distorted_block(n=3, amount=0.2, seed=0):
    """A unit-ish block of n^3 hexes with interior nodes moved randomly by up to ``amount`` of a spacing."""
    m = meshmod.box_mesh(0.03, 0.02, 0.01, n, n, n)
    rng = np.random.default_rng(seed)
    p = m.points.copy()
    h = np.array([0.03, 0.02, 0.01]) / n
    interior = np.ones(len(p), bool)
    for side in ("x0", "x1", "y0", "y1", "z0", "z1"):
        interior[m.node_sets[side]] = False
    p[interior] += amount * h * rng.uniform(-1, 1, (interior.sum(), 3))
    m.points = p
    return m, interior


def loose_elements(n=20, seed=1):
    """n unconnected, randomly distorted and rotated elements (each with its own 8 nodes)."""
    rng = np.random.default_rng(seed)
    size = rng.uniform(0.002, 0.02, (n, 1, 3))
    xe = hex8.XI[None] * size / 2 * (1 + 0.15 * rng.uniform(-1, 1, (n, 8, 3)))
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    xe = xe @ Q.T + rng.uniform(-0.1, 0.1, (n, 1, 3))
    return meshmod.Mesh(xe.reshape(-1, 3), np.arange(8 * n).reshape(n, 8))


def test_shape_functions_partition_of_unity_and_gradients():
    rng = np.random.default_rng(0)
    xi = rng.uniform(-1, 1, (50, 3))
    assert np.allclose(hex8.shape(xi).sum(axis=1), 1.0, atol=1e-14)
    assert np.allclose(hex8.dshape(xi).sum(axis=1), 0.0, atol=1e-14)
    assert np.allclose(hex8.shape(hex8.XI), np.eye(8), atol=1e-14)   # Kronecker property at the nodes
    eps = 1e-6
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        fd = (hex8.shape(xi + d) - hex8.shape(xi - d)) / (2 * eps)
        assert np.abs(fd - hex8.dshape(xi)[:, :, j]).max() < 1e-9


def test_hourglass_stiffness_equals_incompatible_mode_element():
    """Closed-form hourglass stiffness = hourglass-space projection of the Wilson-Taylor element."""
    xe = hex8.XI * np.array([0.02, 0.0045, 0.003])
    geo = hex8.element_geometry(xe[None], MAT)
    K = im_stiffness(xe, MAT)
    Kq_im, Kq = np.zeros((12, 12)), np.zeros((12, 12))
    for i in range(3):
        for a in range(4):
            u = np.zeros((8, 3))
            u[:, i] = hex8.H[:, a]
            for j in range(3):
                for b in range(4):
                    w = np.zeros((8, 3))
                    w[:, j] = hex8.H[:, b]
                    Kq_im[4 * i + a, 4 * j + b] = w.ravel() @ K @ u.ravel()
            q = np.zeros((1, 3, 4))
            q[0, i, a] = 1.0
            Kq[:, 4 * i + a] = hex8.hourglass_stress(q, geo["hg"])[0].ravel()
    assert np.abs(Kq - Kq_im).max() < 1e-10 * np.abs(Kq_im).max()


def test_box_element_stiffness_equals_incompatible_mode_element():
    """For a box the whole linearised element (one point + stabilisation) is the incompatible-mode element."""
    xe = hex8.XI * np.array([0.01, 0.006, 0.002])
    geo = hex8.element_geometry(xe[None], MAT)
    K_im = im_stiffness(xe, MAT)
    eps = 1e-9
    K = np.zeros((24, 24))
    for j in range(24):
        d = np.zeros(24)
        d[j] = eps
        fp = hex8.internal_forces((xe.ravel() + d).reshape(1, 8, 3), geo, MAT)[0]
        fm = hex8.internal_forces((xe.ravel() - d).reshape(1, 8, 3), geo, MAT)[0]
        K[:, j] = (fp - fm).ravel() / (2 * eps)
    assert np.abs(K - K_im).max() < 1e-5 * np.abs(K_im).max()   # tolerance: central differences


def test_taichi_forces_match_numpy_on_random_deformed_elements():
    m = loose_elements()
    st = State(m, MAT)
    rng = np.random.default_rng(2)
    xe = m.points[m.hexes]
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))          # large rotation + 1 % random strain
    x = (xe + 0.01 * rng.uniform(-1, 1, xe.shape) * np.ptp(xe, axis=1, keepdims=True)) @ Q.T
    st.set_positions(x.reshape(-1, 3))
    f_ti = st.internal_forces().reshape(-1, 8, 3)
    w_int, w_hg, sigma = st.element_results()
    geo = hex8.element_geometry(xe, MAT)
    f_np, wi_np, wh_np, sig_np = hex8.internal_forces(x, geo, MAT)
    assert np.abs(f_ti - f_np).max() < 1e-10 * np.abs(f_np).max()
    assert np.abs(w_int - wi_np).max() < 1e-10 * wi_np.max()
    assert np.abs(w_hg - wh_np).max() < 1e-10 * wh_np.max()
    assert np.abs(sigma - sig_np).max() < 1e-10 * np.abs(sig_np).max()


def _svk_cauchy(F):
    E = 0.5 * (F.T @ F - np.eye(3))
    S = MAT.lam * np.trace(E) * np.eye(3) + 2 * MAT.mu * E
    return F @ S @ F.T / np.linalg.det(F)


def test_constant_strain_patch_test_on_distorted_mesh():
    m, interior = distorted_block()
    st = State(m, MAT)
    rng = np.random.default_rng(3)
    A = np.eye(3) + 1e-3 * rng.uniform(-1, 1, (3, 3))          # uniform strain with some rotation
    st.set_positions(m.points @ A.T + 0.01)
    f = st.internal_forces()
    w_int, w_hg, sigma = st.element_results()
    expect = _svk_cauchy(A)
    assert np.abs(sigma - expect).max() < 1e-9 * np.abs(expect).max()
    assert np.abs(f[interior]).max() < 1e-9 * np.abs(f).max()   # interior nodes in equilibrium
    assert w_hg.max() < 1e-9 * w_int.max()                      # a linear field excites no hourglass mode


def test_rigid_rotation_of_90_degrees_gives_no_stress():
    m, _ = distorted_block()
    st = State(m, MAT)
    axis = np.array([1.0, 2.0, 3.0]) / np.sqrt(14)
    K = np.cross(np.eye(3), axis)
    R = np.eye(3) + K + K @ K           # Rodrigues, 90 degrees
    st.set_positions(m.points @ R.T + np.array([0.1, -0.2, 0.3]))
    _, w_hg, sigma = st.element_results()
    assert np.abs(sigma).max() < 1e-6 * MAT.E
    assert np.abs(st.internal_forces()).max() < 1e-6 * MAT.E * 1e-4   # force scale E * element area


def test_forces_are_objective_under_rotation_of_a_deformed_mesh():
    m, _ = distorted_block()
    st = State(m, MAT)
    rng = np.random.default_rng(4)
    x = m.points + 2e-5 * rng.standard_normal(m.points.shape)   # bending-rich random deformation
    st.set_positions(x)
    f0 = st.internal_forces()
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    st.set_positions(x @ Q.T)
    f1 = st.internal_forces()
    assert np.abs(f1 - f0 @ Q.T).max() < 1e-10 * np.abs(f0).max()


def test_bad_mesh_inputs_are_named():
    m = meshmod.box_mesh(0.01, 0.01, 0.01, 2, 1, 1)
    inverted = m.hexes.copy()
    inverted[1] = inverted[1][[4, 5, 6, 7, 0, 1, 2, 3]]
    with pytest.raises(ValueError, match="element 1 is inverted"):
        meshmod.check_mesh(m.points, inverted)
    pts = m.points.copy()
    pts[5, 1] = np.nan
    with pytest.raises(ValueError, match="node 5 has a non-finite coordinate"):
        meshmod.check_mesh(pts, m.hexes)
    with pytest.raises(ValueError, match="unknown node set 'tip'.*x0"):
        State(m, MAT, [loads.Fixed("tip")])


@pytest.mark.parametrize("kwargs, name", [(dict(E=-1.0), "Material.E"), (dict(nu=0.5), "Material.nu"),
                                          (dict(nu=-1.2), "Material.nu"), (dict(rho=0.0), "Material.rho")])
def test_non_physical_material_is_refused(kwargs, name):
    with pytest.raises(ValueError, match=name):
        Material(**kwargs)


M3 = ti.types.matrix(3, 3, ti.f64)


@ti.kernel
def _polar(F: ti.types.ndarray(dtype=M3, ndim=1), out: ti.types.ndarray(dtype=M3, ndim=1)):
    for i in range(F.shape[0]):
        Fi = F[i]
        out[i] = hex8.polar_rot(Fi, 0.5 * (Fi.transpose() @ Fi - ti.Matrix.identity(ti.f64, 3)))


@pytest.mark.parametrize("strain, tol", [(1e-5, 1e-14), (9e-5, 1e-14), (1.2e-4, 1e-14), (1e-3, 1e-14), (2.5e-3, 1e-14),
                                         (6e-3, 1e-14), (0.012, 1e-14), (0.045, 1e-14), (0.1, 1e-14),
                                         (0.2, 1e-12), (0.6, 3e-3)])
def test_kernel_polar_rotation_matches_the_svd_in_every_regime(strain, tol):
    """hex8.polar_rot against the SVD's rotation for F = Q U, |U - I| = strain (Frobenius), random Q and U.
    Tolerances from the error of the iteration (its docstring; round-off 1e-14): one Newton step from
    F (I - E) up to |E| = 1e-4, one from F (I - E + 3/2 E^2) up to 3e-3, two up to 5 %, three above, three
    from F above 25 % (the 0.6 case: ~1e-3, as before). One step at 0.1 % from F (I - E) would leave ~1e-12,
    one step at 6e-3 from the second-order start ~1e-13, two at 10 % ~4e-12."""
    rng = np.random.default_rng(7)
    n = 200
    A = rng.standard_normal((n, 3, 3))
    A = A + A.transpose(0, 2, 1)
    U = np.eye(3) + strain * A / np.linalg.norm(A, axis=(1, 2))[:, None, None]
    Q = np.linalg.qr(rng.standard_normal((n, 3, 3)))[0]
    Q *= np.sign(np.linalg.det(Q))[:, None, None]
    F, out = ti.ndarray(M3, n), ti.ndarray(M3, n)
    F.from_numpy(Q @ U)
    _polar(F, out)
    assert np.abs(out.to_numpy() - hex8.polar_rotation(Q @ U)).max() < tol


@ti.kernel
def _butterflies(x: ti.types.ndarray(dtype=ti.types.vector(3, ti.f64), ndim=1),
                 sums: ti.types.ndarray(dtype=ti.types.matrix(3, 4, ti.f64), ndim=1),
                 spread: ti.types.ndarray(dtype=ti.types.vector(3, ti.f64), ndim=1)):
    xs = [x[a] for a in ti.static(range(8))]
    xh = hex8.hourglass_sums(xs)
    sums[0] = xh
    qh = hex8.hourglass_spread(xh)
    for a in ti.static(range(8)):
        spread[a] = hex8._SPREAD_SIGN[a] * qh[a]


def test_hourglass_butterflies_equal_the_sums_over_the_base_vectors():
    """The element's butterflies against the hourglass base vectors H (8 x 4): sum_a H[a, k] x_a and, for a
    3 x 4 Q, node a's sum_k H[a, k] Q[:, k] (sign table included); exact up to round-off (sums of +-x)."""
    x = np.random.default_rng(5).standard_normal((8, 3))
    xa, sums, spread = ti.ndarray(ti.types.vector(3, ti.f64), 8), ti.ndarray(ti.types.matrix(3, 4, ti.f64), 1), \
        ti.ndarray(ti.types.vector(3, ti.f64), 8)
    xa.from_numpy(x)
    _butterflies(xa, sums, spread)
    xh = x.T @ hex8.H
    assert np.abs(sums.to_numpy()[0] - xh).max() < 1e-14
    assert np.abs(spread.to_numpy() - hex8.H @ xh.T).max() < 1e-13
