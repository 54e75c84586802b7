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
    gamma = (H[None] - np.einsum("eai,ak,ebi->ebk", xe, H, bgrad)) / 8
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
    return dict(vol=vol, bgrad=bgrad, gamma=gamma, R0=R0, hg=hg, node_mass=node_mass * material.rho, lc=lc)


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
def polar_rot(F):
    """Rotation of F = R U by Newton's iteration R <- (R + R^-T)/2 (quadratic; F is near a rotation)."""
    R = F
    for _ in ti.static(range(5)):
        R = 0.5 * (R + R.inverse().transpose())
    return R


@ti.func
def hourglass_stress_ti(ql, hg):
    """Taichi twin of :func:`hourglass_stress` for one element (ql 3x4, hg 9-vector)."""
    ia, ib, ic, s_n, s_s, nu = hg[0], hg[1], hg[2], hg[3], hg[4], hg[5]
    Q = ti.Matrix.zero(ti.f64, 3, 4)
    e1, e2 = ql[0, 2] * ia, ql[2, 0] * ic
    Q[0, 2], Q[2, 0] = s_n * ia * (e1 + nu * e2), s_n * ic * (e2 + nu * e1)
    e1, e2 = ql[0, 1] * ia, ql[1, 0] * ib
    Q[0, 1], Q[1, 0] = s_n * ia * (e1 + nu * e2), s_n * ib * (e2 + nu * e1)
    e1, e2 = ql[1, 2] * ib, ql[2, 1] * ic
    Q[1, 2], Q[2, 1] = s_n * ib * (e1 + nu * e2), s_n * ic * (e2 + nu * e1)
    g1 = ql[0, 0] * ic + ql[2, 2] * ia
    g2 = ql[1, 1] * ic + ql[2, 2] * ib
    g3 = ql[0, 0] * ib + ql[1, 1] * ia
    Q[0, 0] = s_s * (g1 * ic + g3 * ib)
    Q[1, 1] = s_s * (g2 * ic + g3 * ia)
    Q[2, 2] = s_s * (g1 * ia + g2 * ib)
    Q[0, 3], Q[1, 3], Q[2, 3] = ql[0, 3] * hg[6], ql[1, 3] * hg[7], ql[2, 3] * hg[8]
    return Q


@ti.func
def element_kinematics(st: ti.template(), e):
    """F, Green-Lagrange E, PK2 S, local hourglass q and Q, frame Rc of element e."""
    F = ti.Matrix.zero(ti.f64, 3, 3)
    q = ti.Matrix.zero(ti.f64, 3, 4)
    for a in ti.static(range(8)):
        xa = st.x[st.conn[e, a]]
        F += xa.outer_product(st.bgrad[e, a])
        q += xa.outer_product(st.gam[e, a])
    lam, mu = st.lam_mu[e][0], st.lam_mu[e][1]
    I = ti.Matrix.identity(ti.f64, 3)
    Ee = 0.5 * (F.transpose() @ F - I)
    S = lam * Ee.trace() * I + 2.0 * mu * Ee
    Rc = polar_rot(F) @ st.R0[e]
    ql = Rc.transpose() @ q
    Ql = hourglass_stress_ti(ql, st.hg[e])
    return F, Ee, S, Rc, ql, Ql


@ti.func
def element_force(st: ti.template(), e):
    """Write the 8 internal nodal forces of element e into st.fe[e, a]; returns det F."""
    F, Ee, S, Rc, ql, Ql = element_kinematics(st, e)
    P = st.vol[e] * (F @ S)
    Qg = Rc @ Ql
    for a in ti.static(range(8)):
        st.fe[e, a] = P @ st.bgrad[e, a] + Qg @ st.gam[e, a]
    return F.determinant()


@ti.func
def element_energy(st: ti.template(), e):
    """(strain energy of the constant part, hourglass energy) of element e, and its Cauchy stress."""
    F, Ee, S, Rc, ql, Ql = element_kinematics(st, e)
    w_int = 0.5 * st.vol[e] * (S * Ee).sum()
    w_hg = 0.5 * (ql * Ql).sum()
    sigma = F @ S @ F.transpose() / F.determinant()
    return w_int, w_hg, sigma
