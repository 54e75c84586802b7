"""How far any element-wise selective mass scaling could raise the default spring's stable step: the
measured ceiling set by the contact penalty.

    PYTHONPATH=. python benchmarks/step_ceiling.py [--mesh study|file] [--json OUT]

The fibre scaling (mass_scaling) adds inertia to the relative motion of the nodes on each through-thickness
fibre. Here every fibre is frozen (gain 1e3, the planner's limit) and, on top, Olovsson, Simonsson & Unosson's
(IJNME 63, 2005) element-wise added mass alpha m_e (I - 1 1^T / 8) on the element's 8 nodes is added in the
chosen components, to every element (as if held nodes were handled exactly). As alpha grows every relative
motion inside an element gets heavy and the last modes left fast are those of whole leaves moving rigidly
against each other on the contact's penalty springs: their stiffness is the penalty's and their mass each
leaf's own, which no mass scaling that keeps rigid translations exact can change. Stable steps are
safety x damping_factor(zeta) x 2 / omega_max of (K + K_contact, M*) (Lanczos, ``mass_scaling.max_frequency``),
K the element tangent at the unloaded mesh, K_contact the planner's conservative bound (a spring from every
slave node to its nearest master node, in all three components), split into its z part (about the leaves'
normal) and its x-y part (the stick). Prints a table and the highest mode's share of kinetic energy per leaf
with its mean motion (a leaf-rigid mode moves every node of a leaf alike).
"""

import argparse
import json
import math
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import taichi_leaf

MESHES = Path(__file__).resolve().parents[1] / "meshes"


def element_sms(hexes, element_mass, alpha, components):
    """Olovsson's added mass alpha m_e (I - 1 1^T / 8) per element on the given components (sparse 3n x 3n)."""
    n = 3 * (int(hexes.max()) + 1)
    rows, cols, vals = [], [], []
    for c in components:
        for a in range(8):
            for b in range(8):
                rows.append(3 * hexes[:, a] + c)
                cols.append(3 * hexes[:, b] + c)
                vals.append(alpha * element_mass * ((a == b) - 1.0 / 8))
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))


def split_components(K, keep):
    """The entries of K whose row's component is in ``keep`` (the bound's springs are per component)."""
    K = K.tocoo()
    sel = np.isin(K.row % 3, keep)
    return sp.csr_matrix((K.data[sel], (K.row[sel], K.col[sel])), shape=K.shape)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", choices=("study", "file"), default="study")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    taichi_leaf.init(arch="cpu")
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import eigsh

    from taichi_leaf.fe import hex8
    from taichi_leaf.fe import mass_scaling as ms
    from taichi_leaf.fe.contact import friction_preset
    from taichi_leaf.leafspring import stages
    from taichi_leaf.leafspring.spring import load_spring
    from taichi_leaf.ride.study import ROAD_MESH, remesh, road_solver

    spring = load_spring(MESHES / "default_7leaf.toml")
    if args.mesh == "study":
        spring = remesh(spring, ROAD_MESH)
    mesh = stages.spring_mesh(spring)
    st = stages._preload_state(spring, mesh, stages.clamp_plates(spring, mesh, 0.0, 0.0), friction_preset("rusty_dry"),
                               dict(damping_percent=10.0, penalty_scale=0.1), road_solver(fibre_scaling_dt="auto"), 0.1)
    pts, hexes = np.asarray(mesh.points, float), np.asarray(mesh.hexes)
    geo = hex8.element_geometry(pts[hexes], st.material)
    zeta = float(st.contact_data["pair_par"][:, 3].max())
    factor = st.solver.dt_safety * ms.damping_factor(zeta) * 2.0
    fib, _ = ms.thickness_fibres(pts, hexes)
    frozen = ms.mass_matrix(st.node_mass, fib, ms.fibre_beta(pts, fib, st.node_mass, 1.0e3, ms.shear_ratio(st.material)))
    K_el = ms.stiffness_matrix(pts, hexes, geo, st.material)
    K_c = ms.contact_bound_matrix(pts, st.contact_data)
    stiff = {"elements": K_el, "elements + contact": K_el + K_c,
             "elements + contact z (normal)": K_el + split_components(K_c, [2]),
             "elements + contact x-y (stick)": K_el + split_components(K_c, [0, 1])}
    m_e = geo["node_mass"].sum(axis=1)
    out = dict(mesh=args.mesh, elements=len(hexes), dt_planned_s=st.dt, fibre=st.ts.fibre and
               {k: st.ts.fibre[k] for k in ("dt_unscaled", "dt_limit", "gain")}, rows=[])
    print(f"{args.mesh} mesh, {len(hexes)} hex8: unscaled {st.ts.fibre['dt_unscaled'] * 1e6:.3f} us, fibre-scaled "
          f"(planned) {st.dt * 1e6:.3f} us, every fibre frozen {st.ts.fibre['dt_limit'] * 1e6:.3f} us")
    print("stable step (us) with every fibre frozen and alpha m_e (I - 11^T/8) added on every element:")
    print(f"{'components':>10} {'alpha':>7} " + " ".join(f"{k:>30}" for k in stiff))
    for comps, alphas in (("", (0.0,)), ("xy", (1.0, 10.0, 1.0e3)), ("xyz", (1.0, 10.0, 1.0e3))):
        for alpha in alphas:
            M = frozen + element_sms(hexes, m_e, alpha, ["xyz".index(c) for c in comps]) if comps else frozen
            dts = {k: factor / ms.max_frequency(K, M) for k, K in stiff.items()}
            out["rows"].append(dict(components=comps or "-", alpha=alpha, dt_s=dts))
            print(f"{comps or '-':>10} {alpha:7g} " + " ".join(f"{v * 1e6:30.3f}" for v in dts.values()), flush=True)
    # the highest mode of the last row: how much of it is whole leaves moving rigidly
    lam, vec = eigsh(K_el + K_c, k=1, M=M, which="LA", tol=1e-8, ncv=min(K_el.shape[0], 40),
                     v0=ms._start_vector(K_el.shape[0]))
    u = vec[:, 0].reshape(-1, 3)
    n = len(pts)
    _, leaf = connected_components(sp.csr_matrix((np.ones(hexes.size), (np.repeat(hexes[:, 0], 8), hexes.ravel())),
                                                 shape=(n, n)), directed=False)
    w = st.node_mass[:, None] * u ** 2
    leaves = []
    for k in range(leaf.max() + 1):
        s = leaf == k
        mean = (st.node_mass[s, None] * u[s]).sum(axis=0) / st.node_mass[s].sum()
        rigid = st.node_mass[s].sum() * float(mean @ mean) / w[s].sum()
        leaves.append(dict(kinetic_share=float(w[s].sum() / w.sum()), mean_motion=mean.tolist(), rigid_share=rigid))
    out["highest_mode"] = dict(dt_s=factor / math.sqrt(lam[0]), leaves=leaves)
    print(f"highest mode of the last row ({factor / math.sqrt(lam[0]) * 1e6:.3f} us): per leaf, share of the kinetic "
          f"energy / share of the leaf's own that its mean (rigid) motion carries / mean motion")
    for k, d in enumerate(leaves):
        print(f"  leaf {k + 1}: {d['kinetic_share']:.3f} / {d['rigid_share']:.3f} / "
              + " ".join(f"{v:+.3f}" for v in d["mean_motion"]))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
