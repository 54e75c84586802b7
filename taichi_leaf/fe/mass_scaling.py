"""Selective mass scaling of through-thickness fibres, and the stiffness, mass and modes it is checked with.

Thin leaves set the explicit step through their thickness: the fastest modes of a 12 mm leaf meshed with
50 mm elements are the stretch and shear of the element across its thickness, while ride comfort needs only
bending below 80 Hz. Following Cocchetti, Pagani & Perego (Comput. Struct. 127, 2013) and Confalonieri,
Ghisi & Perego (Comput. Mech. 2015), inertia is added to the RELATIVE motion of the nodes on each
through-thickness fibre only: per fibre of n nodes and global component c,

    M*_c = diag(m) + beta_c (I - 1 1^T / n)

(the algebraic form of Olovsson, Simonsson & Unosson, IJNME 63 (2005), restricted to one fibre). The row
sums of the added part are zero: total mass, momentum, gravity and every rigid translation are untouched.
beta is large for the component along the fibre (thickness stretch, the fastest mode) and smaller across
it (thickness shear, slower by c_s / c_d), which keeps the added rotary inertia of bending low. M* of a
fibre is a diagonal plus a rank-one matrix: the kernels invert it in closed form (Sherman-Morrison), at the
cost of a diagonal mass; prescribed and rigid-body-linked nodes inside a fibre enter through their known
accelerations (``solver.fibre_update``).

The stable step of the scaled model is measured, never assumed: the largest eigenvalue of
(K + K_contact) x = omega^2 M* x (Lanczos, scipy eigsh) of the free assembly, where K is the elements'
tangent stiffness by central differences of the numpy reference forces (``hex8.internal_forces``) and
K_contact a conservative penalty spring from every contact node to its nearest master node. Holding or
linking nodes only lowers the highest frequency (a constrained Rayleigh quotient), so the free model's
limit is safe for every stage.
"""

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import eigsh

from . import hex8

FMAX = 5            # nodes per fibre the kernels take: up to 4 elements through a thickness
THIN_ASPECT = 1.5   # an element is thin when its second-smallest edge is this many times its smallest

# The four edges of the VTK hexahedron along each natural direction xi, eta, zeta.
_EDGES = (((0, 1), (3, 2), (4, 5), (7, 6)), ((0, 3), (1, 2), (4, 7), (5, 6)), ((0, 4), (1, 5), (2, 6), (3, 7)))


def thickness_fibres(points, hexes, aspect=THIN_ASPECT):
    """Node chains through the thickness of thin elements; every other node is a fibre of its own.

    Returns (fibres (nf, FMAX) int32 node ids padded with -1, thin (m,) bool: which elements are thin).
    The thickness direction of an element is its shortest natural direction; a node on more than two
    thickness edges (meshes whose thin directions disagree) is an error naming the node.
    """
    points, hexes = np.asarray(points, float), np.asarray(hexes)
    xe = points[hexes]
    length = np.stack([np.mean([np.linalg.norm(xe[:, b] - xe[:, a], axis=1) for a, b in edges], axis=0)
                       for edges in _EDGES], axis=1)
    srt = np.sort(length, axis=1)
    thin = srt[:, 1] >= aspect * srt[:, 0]
    direction = np.argmin(length, axis=1)
    pairs = set()
    for e in np.where(thin)[0]:
        for a, b in _EDGES[direction[e]]:
            i, j = int(hexes[e, a]), int(hexes[e, b])
            pairs.add((min(i, j), max(i, j)))
    nbr = {}
    for i, j in pairs:
        nbr.setdefault(i, []).append(j)
        nbr.setdefault(j, []).append(i)
    for i, js in nbr.items():
        if len(js) > 2:
            raise ValueError(f"fibre mass scaling: node {i} lies on {len(js)} thickness edges (at "
                             f"{points[i].round(6).tolist()} m): the thin directions of its elements disagree")
    chains, seen = [], set()
    for start in sorted(nbr):
        if start in seen or len(nbr[start]) != 1:
            continue
        chain, prev = [start], None
        while True:
            nxt = [j for j in nbr[chain[-1]] if j != prev]
            if not nxt:
                break
            prev = chain[-1]
            chain.append(nxt[0])
        seen.update(chain)
        chains.append(chain)
    if len(seen) < len(nbr):
        i = min(set(nbr) - seen)
        raise ValueError(f"fibre mass scaling: the thickness edges through node {i} close a loop")
    longest = max((len(c) for c in chains), default=1)
    if longest > FMAX:
        raise ValueError(f"fibre mass scaling: a fibre has {longest} nodes ({longest - 1} elements through the "
                         f"thickness); the kernels take at most {FMAX - 1} elements through")
    single = np.setdiff1d(np.arange(len(points)), np.fromiter(seen, int, len(seen)))
    fib = np.full((len(chains) + len(single), FMAX), -1, np.int32)
    for k, c in enumerate(chains):
        fib[k, :len(c)] = c
    fib[len(chains):, 0] = single
    return fib, thin


def fibre_beta(points, fib, node_mass, gain, shear_ratio):
    """Added relative inertia beta (nf, 3) per fibre and global component for a step gain per fibre.

    The component nearest the fibre's axis gets m_mean (gain^2 - 1) (its stretch mode slows by ``gain``
    for two equal nodes), the other two m_mean ((gain shear_ratio)^2 - 1), at least 0: the thickness
    shear is slower than the stretch by shear_ratio = c_s / c_d and needs less.
    """
    beta = np.zeros((len(fib), 3))
    n = (fib >= 0).sum(axis=1)
    multi = np.where(n > 1)[0]
    ids = fib[multi]
    first, last = ids[:, 0], ids[np.arange(len(multi)), n[multi] - 1]
    axis = np.argmax(np.abs(points[last] - points[first]), axis=1)
    m_mean = np.where(ids >= 0, node_mass[np.maximum(ids, 0)], 0.0).sum(axis=1) / n[multi]
    g = np.asarray(gain, float)[multi] if np.ndim(gain) else np.full(len(multi), float(gain))
    b_n = m_mean * np.maximum(g ** 2 - 1, 0.0)
    b_t = m_mean * np.maximum((g * shear_ratio) ** 2 - 1, 0.0)
    beta[multi] = b_t[:, None]
    beta[multi, axis] = b_n
    return beta


def shear_ratio(material):
    """c_s / c_d = sqrt(mu / (lambda + 2 mu)): thickness shear against thickness stretch."""
    return math.sqrt(material.mu / (material.lam + 2 * material.mu))


def mass_matrix(node_mass, fib=None, beta=None):
    """Sparse M* (3n, 3n), dof 3 i + c: lumped masses plus beta_c (I - 1 1^T / n) on every fibre."""
    n_nodes = len(node_mass)
    rows, cols, vals = [np.arange(3 * n_nodes)], [np.arange(3 * n_nodes)], [np.repeat(node_mass, 3)]
    if fib is not None:
        n = (fib >= 0).sum(axis=1)
        for size in range(2, FMAX + 1):
            sel = np.where(n == size)[0]
            if not len(sel):
                continue
            ids = fib[sel, :size]
            for c in range(3):
                b = beta[sel, c]
                for a in range(size):
                    for q in range(size):
                        rows.append(3 * ids[:, a] + c)
                        cols.append(3 * ids[:, q] + c)
                        vals.append(b * ((a == q) - 1.0 / size))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(3 * n_nodes, 3 * n_nodes))


def stiffness_matrix(x, hexes, geo, material, rel_step=1e-6):
    """Sparse tangent stiffness (3n, 3n) of the elements at positions x: central differences of
    ``hex8.internal_forces`` (one column of every element at a time); symmetrised."""
    x = np.asarray(x, float)
    xe = x[hexes]
    h = rel_step * np.cbrt(geo["vol"])
    ke = np.zeros((len(hexes), 24, 24))
    for a in range(8):
        for c in range(3):
            d = np.zeros_like(xe)
            d[:, a, c] = h
            fp = hex8.internal_forces(xe + d, geo, material)[0].reshape(-1, 24)
            fm = hex8.internal_forces(xe - d, geo, material)[0].reshape(-1, 24)
            ke[:, :, 3 * a + c] = (fp - fm) / (2 * h[:, None])
    ke = 0.5 * (ke + ke.transpose(0, 2, 1))
    dof = (3 * hexes[:, :, None] + np.arange(3)).reshape(len(hexes), 24)
    n = 3 * len(x)
    return sp.csr_matrix((ke.ravel(), (np.repeat(dof, 24, axis=1).ravel(), np.tile(dof, (1, 24)).ravel())),
                         shape=(n, n))


def _spring_matrix(n_nodes, a, b, k):
    """Isotropic springs k between nodes a and b (arrays), as a sparse (3n, 3n) matrix."""
    rows, cols, vals = [], [], []
    for c in range(3):
        ia, ib = 3 * a + c, 3 * b + c
        rows += [ia, ib, ia, ib]
        cols += [ia, ib, ib, ia]
        vals += [k, k, -k, -k]
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(3 * n_nodes, 3 * n_nodes))


def contact_bound_matrix(x, cdata):
    """Penalty springs (normal and stick, both of stiffness k = eps A) from every slave node to its
    nearest master node: a stiffness at least as high as any contact state gives (|b|^2 = 2 is the
    largest value of 1 + sum N_a^2 over a segment)."""
    from scipy.spatial import cKDTree

    x = np.asarray(x, float)
    n = len(x)
    if cdata is None or cdata.get("node_area") is None:
        return sp.csr_matrix((3 * n, 3 * n))
    seg, seg_set, eps = cdata["seg_nodes"], cdata["seg_set"], cdata["seg_eps"]
    a_all, b_all, k_all = [], [], []
    for s_id in np.unique(cdata["sl_target"]):
        segs = np.where(seg_set == s_id)[0]
        master = np.unique(seg[segs])
        node_eps = np.zeros(n)
        np.maximum.at(node_eps, seg[segs].ravel(), np.repeat(eps[segs], 4))
        slaves = np.where(cdata["sl_target"] == s_id)[0]
        _, near = cKDTree(x[master]).query(x[cdata["sl_node"][slaves]])
        a_all.append(cdata["sl_node"][slaves])
        b_all.append(master[near])
        k_all.append(node_eps[master[near]] * cdata["sl_area"][slaves])
    return _spring_matrix(n, np.concatenate(a_all), np.concatenate(b_all), np.concatenate(k_all))


def _start_vector(n):
    """A fixed Lanczos start (ARPACK's default is random: the last digits of a result would vary by run)."""
    return np.random.default_rng(0).standard_normal(n)


def max_frequency(K, M):
    """Highest circular frequency (rad/s) of K x = omega^2 M x (Lanczos; converged to 1e-8)."""
    lam = eigsh(K, k=1, M=M, which="LA", tol=1e-8, return_eigenvectors=False, ncv=min(K.shape[0], 40),
                v0=_start_vector(K.shape[0]))[0]
    return math.sqrt(max(lam, 0.0))


def lowest_frequencies(K, M, free, n_modes, shift_hz=20.0, vectors=False):
    """The n_modes lowest natural frequencies (Hz) of the dofs ``free`` (bool (3n,)), and with ``vectors``
    the mode shapes (3n, n_modes) (zero on the other dofs). Shift-invert about -(2 pi shift_hz)^2: far
    enough from the rigid-body modes (0 Hz) that their cluster does not spoil the others (a shift of 0.1 Hz
    left errors of 0.2 %, 20 Hz agrees with a dense solve to 1e-10)."""
    idx = np.where(free)[0]
    Kf, Mf = K[idx][:, idx].tocsc(), M[idx][:, idx].tocsc()
    lam, vec = eigsh(Kf, k=n_modes, M=Mf, sigma=-(2 * math.pi * shift_hz) ** 2, which="LM", v0=_start_vector(len(idx)))
    order = np.argsort(lam)
    f = np.sqrt(np.maximum(lam[order], 0.0)) / (2 * math.pi)
    if not vectors:
        return f
    out = np.zeros((K.shape[0], n_modes))
    out[idx] = vec[:, order]
    return f, out


def compare_modes(K, M0, M1, free, n_modes, points, band_hz=200.0):
    """Elastic modes below band_hz (above 1 Hz) of (K, M0), each matched to the mode of (K, M1) most like it
    (modal assurance), split into the plane model's modes (symmetric about the x-z plane y = 0: vertical
    and longitudinal bending, stretch) and the others (antisymmetric: torsion, lateral bending), by the
    share of the kinetic energy in the part of the shape antisymmetric in y (mesh nodes mirrored by a
    nearest-node search; a mesh without mirror nodes counts every mode in-plane).
    Returns dict(in_plane=[(f0, f1)], out_of_plane=[(f0, f1)])."""
    from scipy.spatial import cKDTree

    f0, v0 = lowest_frequencies(K, M0, free, n_modes, vectors=True)
    f1, v1 = lowest_frequencies(K, M1, free, n_modes, vectors=True)
    mac = np.abs(v0.T @ (M0 @ v1))
    d, mirror = cKDTree(points).query(points * [1.0, -1.0, 1.0])
    symmetric_mesh = d.max() < 1e-6 * np.ptp(points, axis=0).max()
    m = M0.diagonal()
    out = dict(in_plane=[], out_of_plane=[])
    for j in np.where((f0 > 1.0) & (f0 < band_hz))[0]:
        u = v0[:, j].reshape(-1, 3)
        anti = 0.5 * (u - u[mirror] * [1.0, -1.0, 1.0])
        share = np.sum(m * anti.ravel() ** 2) / np.sum(m * u.ravel() ** 2) if symmetric_mesh else 0.0
        out["in_plane" if share < 0.5 else "out_of_plane"].append((float(f0[j]), float(f1[np.argmax(mac[j])])))
    return out


def damping_factor(zeta):
    """Central-difference stability limit of a mode with damping ratio zeta, relative to the undamped
    2 / omega: sqrt(1 + zeta^2) - zeta (Belytschko, Liu & Moran, Nonlinear FE, eq. 6.3.26)."""
    return math.sqrt(1.0 + zeta * zeta) - zeta


_PLANS = {}   # the stages of one run build several States of the same model: plan it once per process


def _round_down(dt):
    """dt to 3 significant digits, down: a fitted step that does not depend on a measurement's last digits
    (another machine's BLAS), so runs repeat and checkpoints resume with the same step."""
    scale = 10.0 ** (math.floor(math.log10(dt)) - 2)
    return math.floor(dt / scale) * scale


def plan_fibre_scaling(points, hexes, geo, material, node_mass, cdata, zeta, target, safety, fit=False,
                       modes_hz=200.0, modes_tol=0.01, n_modes=12):
    """plan_fibre_scaling_uncached, remembered per model (mesh, masses, contact surfaces) and settings."""
    import hashlib

    h = hashlib.sha1()
    for a in [points, hexes, node_mass] + ([cdata[k] for k in ("seg_nodes", "seg_eps", "sl_node", "sl_area")]
                                          if cdata is not None else []):
        h.update(np.ascontiguousarray(a).tobytes())
    key = (h.hexdigest(), material, zeta, target, safety, fit, modes_hz, modes_tol, n_modes)
    if key not in _PLANS:
        _PLANS[key] = plan_fibre_scaling_uncached(points, hexes, geo, material, node_mass, cdata, zeta, target,
                                                  safety, fit, modes_hz, modes_tol, n_modes)
    plan = _PLANS[key]
    return dict(plan, fib=plan["fib"].copy(), beta=plan["beta"].copy())


def plan_fibre_scaling_uncached(points, hexes, geo, material, node_mass, cdata, zeta, target, safety, fit=False,
                                modes_hz=200.0, modes_tol=0.01, n_modes=12):
    """Fibres, beta and the measured step for a target step; errors name the target and the limit.

    The gain is raised until safety x damping_factor(zeta) x 2 / omega_max(K + K_contact, M*) reaches the
    target (omega_max measured each time). Returns dict(fib, beta, dt_stable, dt_unscaled, dt_limit,
    gain, inertia_kg (trace of the added matrix / 3), modes_hz: the free-free elastic modes of the bodies
    (leaves) below ``modes_hz``, unscaled and scaled (compare_modes), max_mode_change of the in-plane ones,
    max_out_of_plane_change, target: the step planned). An in-plane mode moving by more than ``modes_tol`` is
    an error too. With ``fit`` the target is lowered instead, to 0.97 of the limit and then by 15 % at a time
    until the modes stay within the tolerance (a default that any spring can take).
    """
    fib, _ = thickness_fibres(points, hexes)
    K_el = stiffness_matrix(points, hexes, geo, material)
    K = K_el + contact_bound_matrix(points, cdata)
    factor = safety * damping_factor(zeta) * 2.0
    ratio = shear_ratio(material)

    def measured(gain):
        beta = fibre_beta(points, fib, node_mass, gain, ratio)
        return factor / max_frequency(K, mass_matrix(node_mass, fib, beta)), beta

    dt0, _ = measured(1.0)
    limit, _ = measured(1.0e3)
    if target > limit * (1 - 1e-9) and fit:
        target = _round_down(0.97 * limit)
    if target > limit * (1 - 1e-9):
        raise ValueError(f"Solver.fibre_scaling_dt={target:.4g} s is above what the in-plane mesh and the contact "
                         f"penalty allow with every fibre frozen ({limit:.4g} s, measured; unscaled {dt0:.4g} s): "
                         f"use a target below {limit:.4g} s, longer elements or a softer contact penalty")
    # the bodies' own (free-free) modes: 6 rigid-body modes per body, then n_modes elastic ones
    n_bodies = connected_components(sp.csr_matrix((np.ones(hexes.size), (np.repeat(hexes[:, 0], 8), hexes.ravel())),
                                                  shape=(len(points), len(points))), directed=False)[0]
    free = np.ones(K.shape[0], bool)
    k = min(6 * n_bodies + n_modes, K.shape[0] - 2)

    def worst(pairs):
        return max((abs(b / a - 1) for a, b in pairs), default=0.0)

    while True:
        gain, dt = max(1.0, target / dt0), 0.0
        for _ in range(30):
            dt, beta = measured(gain)
            if dt >= target:
                break
            gain *= 1.02 * target / dt
        else:
            raise ValueError(f"Solver.fibre_scaling_dt={target:.4g} s not reached (measured {dt:.4g} s at a gain "
                             f"of {gain:.3g}; limit {limit:.4g} s)")
        modes = compare_modes(K_el, mass_matrix(node_mass), mass_matrix(node_mass, fib, beta), free, k, points,
                              modes_hz)
        change = worst(modes["in_plane"])
        if change <= modes_tol or (fit and target <= dt0):
            break
        if not fit:
            raise ValueError(f"Solver.fibre_scaling_dt={target:.4g} s moves an in-plane mode below {modes_hz:g} Hz "
                             f"by {100 * change:.2f} % (tolerance {100 * modes_tol:g} %): use a smaller target")
        target = _round_down(max(dt0, 0.85 * target))
    return dict(fib=fib, beta=beta, target=target, dt_stable=dt, dt_unscaled=dt0, dt_limit=limit, gain=gain,
                inertia_kg=float(beta.sum(axis=1) @ ((fib >= 0).sum(axis=1) - 1) / 3),
                modes_hz=modes, max_mode_change=change, max_out_of_plane_change=worst(modes["out_of_plane"]))
