"""An independent Wilson-Taylor incompatible-mode hex8 (2x2x2 Gauss, 9 modes, condensed): test reference."""

import numpy as np

from taichi_leaf.fe import hex8


def elasticity(material):
    lam, mu = material.lam, material.mu
    C = np.zeros((6, 6))
    C[:3, :3] = lam
    C[np.arange(3), np.arange(3)] += 2 * mu
    C[np.arange(3, 6), np.arange(3, 6)] = mu
    return C


def strain_matrix(dNdx):
    """Engineering strain (xx, yy, zz, yz, xz, xy) from gradients dNdx (n, 3) of n scalar fields."""
    n = len(dNdx)
    B = np.zeros((6, 3 * n))
    for a in range(n):
        dx, dy, dz = dNdx[a]
        B[:, 3 * a:3 * a + 3] = [[dx, 0, 0], [0, dy, 0], [0, 0, dz], [0, dz, dy], [dz, 0, dx], [dy, dx, 0]]
    return B


def im_stiffness(xe, material):
    """24x24 condensed stiffness of the incompatible-mode element with nodes xe (8, 3)."""
    C = elasticity(material)
    J0 = hex8.jacobians(xe[None], np.zeros(3))[0]
    det0 = np.linalg.det(J0)
    Kuu = np.zeros((24, 24)); Kua = np.zeros((24, 9)); Kaa = np.zeros((9, 9))
    for g in hex8.GAUSS2:
        J = hex8.jacobians(xe[None], g)[0]
        detJ = np.linalg.det(J)
        B = strain_matrix(hex8.dshape(g) @ np.linalg.inv(J))
        dP = np.diag(-2 * g)                               # d(1 - xi_j^2)/dxi_k
        G = strain_matrix(dP @ np.linalg.inv(J0)) * det0 / detJ   # Taylor's correction
        Kuu += B.T @ C @ B * detJ
        Kua += B.T @ C @ G * detJ
        Kaa += G.T @ C @ G * detJ
    return Kuu - Kua @ np.linalg.solve(Kaa, Kua.T)
