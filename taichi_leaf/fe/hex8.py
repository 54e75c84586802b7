"""The 8-node hexahedron: one-point quadrature with physical (assumed-strain) hourglass stabilisation.

Formulation (one element, reference nodes X_a, current nodes x_a, node order in ``mesh``):

* Constant part, total Lagrangian St Venant-Kirchhoff: the uniform gradient
  b_a = (1/V) int grad N_a dV (Flanagan & Belytschko 1981) gives F = sum x_a (x) b_a,
  E = (F^T F - I)/2, S = lam tr(E) I + 2 mu E and forces f_a = V F S b_a. Exactly objective: a rigid
  rotation gives E = 0. The uniform gradient makes the constant-strain patch test exact on distorted meshes.
* Hourglass part: generalised hourglass displacements q_alpha = sum_a gamma_alpha,a x_a with the
  Flanagan-Belytschko gamma vectors (orthogonal to every linear field, so the patch test is untouched),
  taken to the corotated element frame Rc = R(F) R0 (R by polar decomposition). There they meet the
  hourglass stiffness of Wilson-Taylor's incompatible-mode element for a box of half-lengths a, b, c:
  the linear strain fields of the modes (the bending strain the centroid misses) carry their energy, with
  the parasitic shear and the Poisson locking removed, as the incompatible modes remove them. This is the
  idea of Belytschko & Bindeman's assumed-strain stabilisation (LS-DYNA hourglass type 6/QBI): unlike a
  viscous or small "artificial" Flanagan-Belytschko control it is exact in pure bending for rectangular
  elements, so one or two elements through a leaf's thickness bend correctly. The closed form is checked
  against a full incompatible-mode element in the tests.

Hourglass base vectors: h1 = eta*zeta, h2 = zeta*xi, h3 = xi*eta, h4 = xi*eta*zeta.
"""

import numpy as np
import taichi as ti

# Natural coordinates of the 8 nodes (VTK hexahedron order).
XI = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
               [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=float)
# Hourglass base vectors h_alpha at the nodes, shape (8, 4).
H = np.column_stack([XI[:, 1] * XI[:, 2], XI[:, 2] * XI[:, 0], XI[:, 0] * XI[:, 1],
                     XI[:, 0] * XI[:, 1] * XI[:, 2]])
GAUSS2 = XI / np.sqrt(3.0)   # 2x2x2 Gauss points (weights 1)


def shape(xi):
    """Trilinear shape functions N_a(xi) for points xi (..., 3) -> (..., 8)."""
    xi = np.asarray(xi, dtype=float)
    return np.prod(1 + xi[..., None, :] * XI, axis=-1) / 8


def dshape(xi):
    """Derivatives dN_a/dxi_j for points xi (..., 3) -> (..., 8, 3)."""
    xi = np.asarray(xi, dtype=float)
    f = 1 + xi[..., None, :] * XI                        # (..., 8, 3)
    out = np.empty(f.shape)
    for j in range(3):
        others = [k for k in range(3) if k != j]
        out[..., j] = XI[:, j] * f[..., others[0]] * f[..., others[1]] / 8
    return out


def jacobians(xe, xi):
    """J = dX/dxi (m, 3, 3) of elements xe (m, 8, 3) at one point xi."""
    return np.einsum("eai,aj->eij", xe, dshape(xi))


def corner_jacobians(xe):
    """det J at each element's 8 nodes, shape (m, 8): <= 0 means inverted or degenerate."""
    return np.stack([np.linalg.det(jacobians(xe, XI[a])) for a in range(8)], axis=1)


def polar_rotation(F):
    """Rotation R of the polar decomposition F = R U (via SVD), for (m, 3, 3)."""
    U, _, Vt = np.linalg.svd(F)
    R = U @ Vt
    neg = np.linalg.det(R) < 0
    if neg.any():   # only for inverted F: flip the smallest singular direction
        U[neg, :, 2] *= -1
        R[neg] = U[neg] @ Vt[neg]
    return R


def element_geometry(xe, material):
    """Reference quantities of elements xe (m, 8, 3) for ``material``.

    Returns a dict: vol (m,), bgrad (m, 8, 3) uniform gradients, gamma (m, 8, 4) hourglass vectors,
    hc (m, 4, 3) products h_alpha . X_j (gamma = (h - hc b) / 8, what the kernels store instead of gamma),
    R0 (m, 3, 3) element frame, hg (m, 9) hourglass stiffness coefficients, node_mass (m, 8) consistent
    row-sum lumped mass, lc (m,) characteristic length V / A_max.
    """
    xe = np.asarray(xe, dtype=float)
    m = len(xe)
    vol = np.zeros(m)
    bint = np.zeros((m, 8, 3))
    node_mass = np.zeros((m, 8))
    for g in GAUSS2:   # exact for the volume, int grad N dV and int N dV of a trilinear hex
        J = jacobians(xe, g)
        detJ = np.linalg.det(J)
        vol += detJ
        bint += np.einsum("eji,aj->eai", np.linalg.inv(J), dshape(g)) * detJ[:, None, None]
        node_mass += shape(g)[None, :] * detJ[:, None]
    bgrad = bint / vol[:, None, None]
    hc = np.einsum("eai,ak->eki", xe, H)                 # C[alpha, j] = h_alpha . X_j
    gamma = (H[None] - np.einsum("eki,ebi->ebk", hc, bgrad)) / 8
    J0 = jacobians(xe, np.zeros(3))
    half = np.linalg.norm(J0, axis=1)                    # column norms: half-lengths a, b, c
    R0 = polar_rotation(J0 / half[:, None, :])
    ia, ib, ic = (1 / half).T
    E, nu, G = material.E, material.nu, material.mu
    lam2mu = material.lam + 2 * G
    s_n = E / (1 - nu ** 2) * vol / 3      # bending blocks: plane stress across the free direction
    s_s = G * vol / 3                      # twist / warping shear block
    k4 = vol[:, None] / 9 * np.column_stack([lam2mu * ia ** 2 + G * (ib ** 2 + ic ** 2),
                                              lam2mu * ib ** 2 + G * (ia ** 2 + ic ** 2),
                                              lam2mu * ic ** 2 + G * (ia ** 2 + ib ** 2)])
    hg = np.column_stack([ia, ib, ic, s_n, s_s, np.full(m, nu), k4])
    faces = xe[:, [[0, 4, 7, 3], [1, 2, 6, 5], [0, 1, 5, 4], [3, 7, 6, 2], [0, 3, 2, 1], [4, 5, 6, 7]]]
    area = 0.5 * np.linalg.norm(np.cross(faces[:, :, 2] - faces[:, :, 0], faces[:, :, 3] - faces[:, :, 1]), axis=-1)
    lc = vol / area.max(axis=1)
    return dict(vol=vol, bgrad=bgrad, gamma=gamma, hc=hc, R0=R0, hg=hg, node_mass=node_mass * material.rho, lc=lc)


def hourglass_stress(ql, hg):
    """Generalised hourglass forces Q = K q in the element frame; ql (m, 3, 4), hg (m, 9)."""
    ia, ib, ic, s_n, s_s, nu, k4x, k4y, k4z = hg.T
    Q = np.zeros_like(ql)
    # normal bending strains linear in eta: (q3x, q1z); in zeta: (q2x, q1y); in xi: (q3y, q2z)
    for (c1, m1, inv1), (c2, m2, inv2) in (((0, 2, ia), (2, 0, ic)), ((0, 1, ia), (1, 0, ib)),
                                         ((1, 2, ib), (2, 1, ic))):
        e1, e2 = ql[:, c1, m1] * inv1, ql[:, c2, m2] * inv2
        Q[:, c1, m1] = s_n * inv1 * (e1 + nu * e2)
        Q[:, c2, m2] = s_n * inv2 * (e2 + nu * e1)
    # shear of the twist block (q1x, q2y, q3z)
    g1 = ql[:, 0, 0] * ic + ql[:, 2, 2] * ia
    g2 = ql[:, 1, 1] * ic + ql[:, 2, 2] * ib
    g3 = ql[:, 0, 0] * ib + ql[:, 1, 1] * ia
    Q[:, 0, 0] = s_s * (g1 * ic + g3 * ib)
    Q[:, 1, 1] = s_s * (g2 * ic + g3 * ia)
    Q[:, 2, 2] = s_s * (g1 * ia + g2 * ib)
    Q[:, :, 3] = ql[:, :, 3] * np.column_stack([k4x, k4y, k4z])
    return Q


def hourglass_coefficients(hg):
    """The 15 distinct products of :func:`hourglass_stress`'s stiffness (ne, 15), over 64, that the kernels'
    :func:`hourglass_force_ti` takes: bending s_n (ia^2, ib^2, ic^2, nu ia ib, nu ia ic, nu ib ic), twist
    s_s (ib^2 + ic^2, ia^2 + ic^2, ia^2 + ib^2, ia ib, ia ic, ib ic), warping (k4x, k4y, k4z). The 1/64
    (exact: a power of two) takes the two 1/8 of q and of the forces into the stiffness."""
    ia, ib, ic, s_n, s_s, nu, k4x, k4y, k4z = np.asarray(hg, float).T
    return np.column_stack([s_n * ia ** 2, s_n * ib ** 2, s_n * ic ** 2,
                            s_n * nu * ia * ib, s_n * nu * ia * ic, s_n * nu * ib * ic,
                            s_s * (ib ** 2 + ic ** 2), s_s * (ia ** 2 + ic ** 2), s_s * (ia ** 2 + ib ** 2),
                            s_s * ia * ib, s_s * ia * ic, s_s * ib * ic, k4x, k4y, k4z]) / 64


def element_max_frequency(geo, material):
    """Highest natural circular frequency of each free element with its lumped masses (m,) in rad/s.

    Element eigenvalue bound (Irons): no assembled mode is faster than the fastest element. The one-point
    part's nonzero eigenvalues are those of V C^1/2 B M^-1 B^T C^1/2 (6x6); the hourglass part's those of
    G^1/2 K_hg G^1/2 with G = sum_a gamma_a gamma_a^T / m_a (12x12). The two mode sets decouple for
    parallelepipeds, so the larger of the two is the element's highest frequency.
    """
    b, vol, m_a = geo["bgrad"], geo["vol"], geo["node_mass"]
    n = len(vol)
    B = np.zeros((n, 6, 8, 3))
    for i in range(3):
        B[:, i, :, i] = b[:, :, i]
    for row, (j, k) in zip((3, 4, 5), ((1, 2), (0, 2), (0, 1))):   # yz, xz, xy engineering shear
        B[:, row, :, j], B[:, row, :, k] = b[:, :, k], b[:, :, j]
    B = B.reshape(n, 6, 24)
    C = np.zeros((6, 6))
    C[:3, :3] = material.lam
    C[range(3), range(3)] += 2 * material.mu
    C[range(3, 6), range(3, 6)] = material.mu
    w, V = np.linalg.eigh(C)
    Ch = V @ np.diag(np.sqrt(w)) @ V.T
    minv = np.repeat(1.0 / m_a, 3, axis=1)
    A = vol[:, None, None] * np.einsum("ij,ejk,ek,elk,lm->eim", Ch, B, minv, B, Ch)
    w1 = np.linalg.eigvalsh(A)[:, -1]
    G4 = np.einsum("eak,eal,ea->ekl", geo["gamma"], geo["gamma"], 1.0 / m_a)
    K = np.zeros((n, 12, 12))
    for c in range(3):
        for k in range(4):
            q = np.zeros((n, 3, 4))
            q[:, c, k] = 1.0
            K[:, :, 4 * c + k] = hourglass_stress(q, geo["hg"]).reshape(n, 12)
    gw, gv = np.linalg.eigh(G4)
    Gh4 = np.einsum("eij,ej,ekj->eik", gv, np.sqrt(np.maximum(gw, 0)), gv)
    Gh = np.zeros((n, 12, 12))
    for c in range(3):
        Gh[:, 4 * c:4 * c + 4, 4 * c:4 * c + 4] = Gh4
    w2 = np.linalg.eigvalsh(Gh @ K @ Gh)[:, -1]
    return np.sqrt(np.maximum(w1, w2))


def internal_forces(xe, geo, material):
    """Numpy reference of the element forces: the baseline and the independent check of the kernels.

    xe: current nodes (m, 8, 3). Returns (forces (m, 8, 3), strain energy of the constant part (m,),
    hourglass energy (m,), Cauchy stress (m, 3, 3)).
    """
    lam, mu = material.lam, material.mu
    b, gam, vol = geo["bgrad"], geo["gamma"], geo["vol"]
    F = np.einsum("eai,eaj->eij", xe, b)
    Ee = 0.5 * (np.einsum("eki,ekj->eij", F, F) - np.eye(3))
    S = lam * np.trace(Ee, axis1=1, axis2=2)[:, None, None] * np.eye(3) + 2 * mu * Ee
    P = F @ S
    f = vol[:, None, None] * np.einsum("eij,eaj->eai", P, b)
    Rc = polar_rotation(F) @ geo["R0"]
    ql = np.einsum("eji,ejk->eik", Rc, np.einsum("eai,eak->eik", xe, gam))
    Ql = hourglass_stress(ql, geo["hg"])
    f += np.einsum("eik,eak->eai", Rc @ Ql, gam)
    w_int = 0.5 * vol * np.einsum("eij,eij->e", S, Ee)
    w_hg = 0.5 * np.einsum("eik,eik->e", ql, Ql)
    sigma = F @ S @ np.transpose(F, (0, 2, 1)) / np.linalg.det(F)[:, None, None]
    return f, w_int, w_hg, sigma


# ---------------------------------------------------------------- Taichi

@ti.func
def newton_polar_step(R):
    """One Newton step R <- (R + R^-T) / 2 towards the rotation of R's polar decomposition: objective, and it
    squares the error of the stretch (the singular values go to (s + 1 / s) / 2)."""
    return 0.5 * (R + R.inverse().transpose())


@ti.func
def polar_rot(F, Ee):
    """Rotation of F = R U (Green-Lagrange strain Ee) by Newton's iteration, from R = F S with S a polynomial
    in E that approximates U^-1 = (I + 2E)^-1/2 = I - E + 3/2 E^2 - ...

    S = I - E leaves the start's stretch U S = I - 3/2 E^2 + O(E^3): one step leaves ~|E|^4 (measured:
    <= 0.96 |E|^4 at 0.1 %), taken up to |E| = 1e-4 (Frobenius norm of E; 1e-16, below the round-off: most
    elements of a leaf spring on the road, whose centroid strain is membrane only). Above, S = I - E + 3/2 E^2
    (one product more) leaves O(|E|^3): one step is at the round-off up to |E| = 3e-3 (the elements of a mesh
    two elements through a leaf, whose centres see half the surface's bending strain; F (I - E) needed two),
    two steps up to 5 % (4e-12 at 10 %), three above. S commutes with U and stays positive (1 - e + 3/2 e^2 >
    0), so the iteration still ends at F's own rotation; above 25 % the start is F itself, three steps, as
    before. A step's inverse costs a division: the element's longest chain of dependent operations (each step
    taken off: ~0.92x its time).
    """
    e2 = (Ee * Ee).sum()
    R = F
    if e2 < 0.0625:
        G = Ee
        if e2 > 1e-8:
            G -= 1.5 * (Ee @ Ee)
        R = F - F @ G
    R = newton_polar_step(R)
    if e2 > 9e-6:
        R = newton_polar_step(R)
    if e2 > 2.5e-3:
        R = newton_polar_step(R)
    return R


@ti.func
def hourglass_force_ti(q8, k):
    """:func:`hourglass_stress` of ql = q8 / 8, over 8 (the hourglass forces' 1/8 taken in), from the element's
    :func:`hourglass_coefficients` k: Q = K ql / 8 = (K / 64) q8, exact in the powers of two."""
    Q = ti.Matrix.zero(ti.f64, 3, 4)
    Q[0, 1], Q[1, 0] = k[0] * q8[0, 1] + k[3] * q8[1, 0], k[1] * q8[1, 0] + k[3] * q8[0, 1]
    Q[0, 2], Q[2, 0] = k[0] * q8[0, 2] + k[4] * q8[2, 0], k[2] * q8[2, 0] + k[4] * q8[0, 2]
    Q[1, 2], Q[2, 1] = k[1] * q8[1, 2] + k[5] * q8[2, 1], k[2] * q8[2, 1] + k[5] * q8[1, 2]
    Q[0, 0] = k[6] * q8[0, 0] + k[9] * q8[1, 1] + k[10] * q8[2, 2]
    Q[1, 1] = k[9] * q8[0, 0] + k[7] * q8[1, 1] + k[11] * q8[2, 2]
    Q[2, 2] = k[10] * q8[0, 0] + k[11] * q8[1, 1] + k[8] * q8[2, 2]
    Q[0, 3], Q[1, 3], Q[2, 3] = k[12] * q8[0, 3], k[13] * q8[1, 3], k[14] * q8[2, 3]
    return Q


@ti.func
def hourglass_sums(xs):
    """sum_a h_alpha,a x_a (3 x 4, column alpha) of the 8 node vectors xs by a butterfly over the pairs
    (a, a + 4) that differ in zeta only: 18 sums a component instead of 28."""
    d = [xs[a + 4] - xs[a] for a in ti.static(range(4))]
    c, s = d[2] - d[0], d[3] - d[1]
    h3 = (xs[0] + xs[2] + xs[4] + xs[6]) - (xs[1] + xs[3] + xs[5] + xs[7])
    return ti.Matrix.cols([c + s, c - s, h3, (d[2] + d[0]) - (d[3] + d[1])])


_SPREAD_SIGN = (1, 1, 1, -1, 1, -1, 1, 1)


@ti.func
def hourglass_spread(Q):
    """Node a's sum_alpha h_alpha,a Q[:, alpha] of a 3 x 4 Q, for the 8 nodes, by a butterfly (12 sums a
    component instead of 24); node a's is returned times _SPREAD_SIGN[a] (its sign goes into the caller's
    add)."""
    q = [ti.Vector([Q[0, k], Q[1, k], Q[2, k]]) for k in ti.static(range(4))]
    p, m, u, w = q[0] + q[1], q[0] - q[1], q[2] + q[3], q[2] - q[3]
    return [p + w, m - w, w - p, m + w, u - p, m + u, p + u, m - u]


@ti.func
def element_kinematics(st: ti.template(), e):
    """F, Green-Lagrange E, PK2 S, frame Rc, and the local hourglass q8 = 8 q and Q8 = Q / 8 of element e.

    q_alpha = sum_a gamma_alpha,a x_a is computed as (sum_a h_alpha,a x_a - F C_alpha) / 8, which needs
    only the 12 numbers C = h . X per element instead of the 32 gammas; the 1/8 (and that of the forces,
    f = ... + Rc Q gamma, gamma = (h - C b) / 8) goes into the stiffness (hourglass_force_ti).
    """
    nodes, b = st.conn[e], st.bgrad[e]
    xs = [st.x[nodes[a]] for a in ti.static(range(8))]
    F = ti.Matrix.zero(ti.f64, 3, 3)
    for a in ti.static(range(8)):
        F += xs[a].outer_product(ti.Vector([b[a, 0], b[a, 1], b[a, 2]]))
    xh = hourglass_sums(xs)
    lam, mu = st.lam_mu[e][0], st.lam_mu[e][1]
    I = ti.Matrix.identity(ti.f64, 3)
    Ee = 0.5 * (F.transpose() @ F - I)
    S = lam * Ee.trace() * I + 2.0 * mu * Ee
    Rc = polar_rot(F, Ee) @ st.R0[e]
    q8 = Rc.transpose() @ (xh - F @ st.hc[e].transpose())
    return F, Ee, S, Rc, q8, hourglass_force_ti(q8, st.hk[e])


@ti.func
def element_force(st: ti.template(), e, scatter: ti.template()):
    """Internal nodal forces of element e added to the force rows st.f; returns det F.

    scatter = 1: into its nodes' rows (a serial loop, or atomics in a parallel one); scatter = P >= 2: one of
    P threads, each running a contiguous part of the elements, adds them with plain adds into the rows
    st.tgt[e] (its nodes', or the extra rows of nodes that an earlier part owns: solver.assembly_parts).

    f_a = (V F S) b_a + Qg gamma_a = (V F S - Qg C / 8) b_a + (Qg h_a) / 8, Qg = Rc Q. Qg / 8 is taken
    once (exact: a power of two), so the h_a = +-1 terms are sums, not products.

    Returns (det F, strain energy of the constant part, hourglass energy; :func:`strain_energies`): an
    energy sample takes forces and energies from one evaluation (where they are unused the compiler drops
    them), and a kernel then holds one copy of the element fewer.
    """
    F, Ee, S, Rc, q8, Q8 = element_kinematics(st, e)
    Qg8 = Rc @ Q8
    P = st.vol[e] * (F @ S) - Qg8 @ st.hc[e]
    nodes, b = st.conn[e], st.bgrad[e]
    qh = hourglass_spread(Qg8)
    for a in ti.static(range(8)):
        fa = P @ ti.Vector([b[a, 0], b[a, 1], b[a, 2]])
        if ti.static(_SPREAD_SIGN[a] > 0):
            fa += qh[a]
        else:
            fa -= qh[a]
        if ti.static(scatter >= 2):
            j = st.tgt[e][a]
            st.f[j] = st.f[j] + fa     # a plain add: no other thread writes row j (+= would be an atomic)
        else:
            st.f[nodes[a]] += fa
    wi, wh = strain_energies(st, e, Ee, S, q8, Q8)
    return F.determinant(), wi, wh


@ti.func
def strain_energies(st: ti.template(), e, Ee, S, q8, Q8):
    """(strain energy of the constant part, hourglass energy q . Q / 2 = q8 . Q8 / 2) of element e from its
    kinematics."""
    return 0.5 * st.vol[e] * (S * Ee).sum(), 0.5 * (q8 * Q8).sum()


@ti.func
def element_state(st: ti.template(), e):
    """(surface stresses as :func:`surface_stress`, strain energy of the constant part, hourglass energy,
    Cauchy stress at the centre) of element e from one evaluation: the outputs of the current state."""
    F, Ee, S, Rc, q8, Q8 = element_kinematics(st, e)
    sig = F @ S @ F.transpose() / F.determinant()
    wi, wh = strain_energies(st, e, Ee, S, q8, Q8)
    return surface_stress_of(st, e, sig, Rc, 0.125 * q8), wi, wh, sig


@ti.func
def bending_stress_at(ql, hg, vol, k, zeta):
    """Stress (3x3, element frame) of the hourglass field linear through the thin natural direction k, at
    zeta in [-1, 1] along it: the bending strain the centroid misses (Belytschko & Bindeman 1993).

    The assumed-strain field whose energy :func:`hourglass_stress` integrates: the bending pair linear in
    that coordinate, in plane stress across it (E' = E / (1 - nu^2) = 3 s_n / V), and the twist shear in the
    plane normal to it (G = 3 s_s / V): plate bending and twisting. The modes that vary along the faces
    are left out: they carry the Poisson strains of an axial strain varying along the element (which the
    trilinear field cannot hold), and their plane-stress assumption turns those into spurious stresses of a
    few % of the bending stress; the mesh resolves variations along a leaf.
    """
    ia, ib, ic, nu = hg[0], hg[1], hg[2], hg[5]
    Ep, G = 3.0 * hg[3] / vol * zeta, 3.0 * hg[4] / vol * zeta
    s = ti.Matrix.zero(ti.f64, 3, 3)
    if k == 2:
        e1, e2 = ql[0, 1] * ia, ql[1, 0] * ib
        s[0, 0], s[1, 1] = Ep * (e1 + nu * e2), Ep * (e2 + nu * e1)
        s[0, 1] = G * (ql[0, 0] * ib + ql[1, 1] * ia)
        s[1, 0] = s[0, 1]
    elif k == 1:
        e1, e2 = ql[0, 2] * ia, ql[2, 0] * ic
        s[0, 0], s[2, 2] = Ep * (e1 + nu * e2), Ep * (e2 + nu * e1)
        s[0, 2] = G * (ql[0, 0] * ic + ql[2, 2] * ia)
        s[2, 0] = s[0, 2]
    else:
        e1, e2 = ql[1, 2] * ib, ql[2, 1] * ic
        s[1, 1], s[2, 2] = Ep * (e1 + nu * e2), Ep * (e2 + nu * e1)
        s[1, 2] = G * (ql[1, 1] * ic + ql[2, 2] * ib)
        s[2, 1] = s[1, 2]
    return s


@ti.func
def von_mises_ti(s):
    """Huber-Mises-Hencky equivalent stress of a symmetric 3x3 stress."""
    return ti.sqrt(0.5 * ((s[0, 0] - s[1, 1]) ** 2 + (s[1, 1] - s[2, 2]) ** 2 + (s[2, 2] - s[0, 0]) ** 2)
                   + 3.0 * (s[0, 1] ** 2 + s[0, 2] ** 2 + s[1, 2] ** 2))


SURFACE_HOT = (14, 12, 15, 13)       # surface_stress slots of a hot spot's record: top sxx, top vm, bottom sxx, bottom vm


@ti.func
def surface_stress(st: ti.template(), e):
    """Stress at the two faces of element e normal to its thinnest natural direction (a leaf's top and bottom).

    Centre (Cauchy) stress plus the through-thickness bending field (:func:`bending_stress_at`, small strain
    in the corotated frame Rc), uniform over each face. Of equally thin directions the last natural one
    counts. "Top" is the face whose reference outward normal points up (+z; +1 if level).
    Returns an 18-vector: Voigt stress (global xx, yy, zz, yz, xz, xy) at the top face [0:6] and the bottom
    one [6:12], their von Mises [12], [13], the normal stress along the element axis closest to global x
    (the leaf tangent) [14], [15], and the local face ids (``mesh.HEX_FACES`` rows) of top [16] and bottom [17].
    """
    F, Ee, S, Rc, q8, Q8 = element_kinematics(st, e)
    return surface_stress_of(st, e, F @ S @ F.transpose() / F.determinant(), Rc, 0.125 * q8)


@ti.func
def surface_stress_of(st: ti.template(), e, sig, Rc, ql):
    """:func:`surface_stress` of element e from its Cauchy stress sig, frame Rc and local hourglass ql."""
    sl = Rc.transpose() @ sig @ Rc
    hg, R0 = st.hg[e], st.R0[e]
    k = 0                                            # thinnest: largest inverse half-length; of equal
    if hg[1] >= hg[k] * (1.0 - 1e-9):                # ones (a square section) the later, zeta for meshes
        k = 1                                        # that number the thickness last
    if hg[2] >= hg[k] * (1.0 - 1e-9):
        k = 2
    j = 0                                            # along the leaf: axis closest to global x
    if ti.abs(R0[0, 1]) > ti.abs(R0[0, j]):
        j = 1
    if ti.abs(R0[0, 2]) > ti.abs(R0[0, j]):
        j = 2
    up = 1.0
    if R0[2, k] < -1e-9:                             # a level face (round-off) keeps +1
        up = -1.0
    out = ti.Vector.zero(ti.f64, 18)
    for side in ti.static(range(2)):
        zeta = up * (1.0 - 2.0 * side)
        s = sl + bending_stress_at(ql, hg, st.vol[e], k, zeta)
        sg = Rc @ s @ Rc.transpose()
        for c in ti.static(range(6)):
            out[6 * side + c] = sg[(0, 1, 2, 1, 0, 0)[c], (0, 1, 2, 2, 2, 1)[c]]
        out[12 + side] = von_mises_ti(s)
        for d in ti.static(range(3)):
            if d == j:
                out[14 + side] = s[d, d]
        out[16 + side] = 2.0 * k + (1.0 if zeta > 0 else 0.0)
    return out
