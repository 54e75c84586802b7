"""Structured hex8 meshes with named node and face sets (numpy only).

Hex8 node order is VTK / meshio ``hexahedron``: nodes 0-3 on the face zeta = -1 counter-clockwise
seen from +zeta, nodes 4-7 above them on zeta = +1. In natural coordinates:
    0 (-1,-1,-1)  1 (+1,-1,-1)  2 (+1,+1,-1)  3 (-1,+1,-1)
    4 (-1,-1,+1)  5 (+1,-1,+1)  6 (+1,+1,+1)  7 (-1,+1,+1)
Faces are quads of node ids ordered counter-clockwise seen from outside (outward normal).
"""

from dataclasses import dataclass, field

import numpy as np

from . import hex8

# Local node ids of the six faces, outward normal, in the order -xi, +xi, -eta, +eta, -zeta, +zeta.
HEX_FACES = np.array([
    [0, 4, 7, 3], [1, 2, 6, 5],
    [0, 1, 5, 4], [3, 7, 6, 2],
    [0, 3, 2, 1], [4, 5, 6, 7],
])


@dataclass
class Mesh:
    points: np.ndarray                      # (n, 3) reference coordinates, m
    hexes: np.ndarray                       # (m, 8) node ids, VTK order
    node_sets: dict = field(default_factory=dict)   # name -> node ids
    face_sets: dict = field(default_factory=dict)   # name -> (k, 4) node ids, outward
    cell_data: dict = field(default_factory=dict)   # name -> (m,) per-element values (e.g. leaf_id)

    @property
    def n_nodes(self):
        return len(self.points)

    @property
    def n_elements(self):
        return len(self.hexes)

    def node_set(self, name):
        """The node ids of a named set; an unknown name is an error listing the known ones."""
        if name not in self.node_sets:
            raise KeyError(f"unknown node set {name!r}; this mesh has: {', '.join(sorted(self.node_sets))}")
        return self.node_sets[name]

    def face_set(self, name):
        if name not in self.face_sets:
            raise KeyError(f"unknown face set {name!r}; this mesh has: {', '.join(sorted(self.face_sets))}")
        return self.face_sets[name]


def check_mesh(points, hexes, where="mesh"):
    """Raise ValueError on NaN coordinates, bad connectivity or inverted/degenerate elements.

    Inverted or degenerate means det J <= 0 at any of the element's eight nodes.
    """
    points = np.asarray(points, dtype=float)
    hexes = np.asarray(hexes)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{where}: points must have shape (n, 3), got {points.shape}")
    if hexes.ndim != 2 or hexes.shape[1] != 8:
        raise ValueError(f"{where}: hexes must have shape (m, 8), got {hexes.shape}")
    bad = np.where(~np.isfinite(points).all(axis=1))[0]
    if len(bad):
        raise ValueError(f"{where}: node {bad[0]} has a non-finite coordinate {points[bad[0]].tolist()}"
                         f" ({len(bad)} such nodes)")
    if hexes.min() < 0 or hexes.max() >= len(points):
        e = int(np.where((hexes < 0).any(1) | (hexes >= len(points)).any(1))[0][0])
        raise ValueError(f"{where}: element {e} refers to a node outside 0..{len(points) - 1}: {hexes[e].tolist()}")
    detj = hex8.corner_jacobians(points[hexes])
    scale = np.abs(detj).max(axis=1, keepdims=True) + 1e-300
    bad = np.argwhere(detj <= 1e-12 * scale)
    if len(bad):
        e, a = bad[0]
        raise ValueError(f"{where}: element {e} is inverted or degenerate: det J = {detj[e, a]:.3e} <= 0 at its "
                         f"local node {a} (global node {hexes[e, a]}); check the node order (VTK hexahedron) "
                         f"and the geometry ({len(np.unique(bad[:, 0]))} such elements)")


def box_mesh(lx, ly, lz, nx, ny, nz, origin=(0.0, 0.0, 0.0)):
    """A block [0,lx]x[0,ly]x[0,lz] (shifted by origin) of nx*ny*nz hexes.

    Node sets: 'all', 'x0', 'x1', 'y0', 'y1', 'z0', 'z1' (the six sides); face sets with the same
    side names.
    """
    for name, n in (("nx", nx), ("ny", ny), ("nz", nz)):
        if int(n) != n or n < 1:
            raise ValueError(f"{name}={n!r}: number of divisions must be an integer >= 1")
    for name, l in (("lx", lx), ("ly", ly), ("lz", lz)):
        if not l > 0:
            raise ValueError(f"{name}={l!r}: length must be > 0")
    xs = np.linspace(0, lx, nx + 1) + origin[0]
    ys = np.linspace(0, ly, ny + 1) + origin[1]
    zs = np.linspace(0, lz, nz + 1) + origin[2]
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
    points = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    nid = np.arange(len(points)).reshape(nx + 1, ny + 1, nz + 1)
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    hexes = np.column_stack([
        nid[i, j, k], nid[i + 1, j, k], nid[i + 1, j + 1, k], nid[i, j + 1, k],
        nid[i, j, k + 1], nid[i + 1, j, k + 1], nid[i + 1, j + 1, k + 1], nid[i, j + 1, k + 1],
    ])
    node_sets = {"all": nid.ravel(),
                 "x0": nid[0].ravel(), "x1": nid[-1].ravel(),
                 "y0": nid[:, 0].ravel(), "y1": nid[:, -1].ravel(),
                 "z0": nid[:, :, 0].ravel(), "z1": nid[:, :, -1].ravel()}
    face_sets = {}
    for side, local_face, mask in (("x0", 0, i == 0), ("x1", 1, i == nx - 1), ("y0", 2, j == 0),
                                   ("y1", 3, j == ny - 1), ("z0", 4, k == 0), ("z1", 5, k == nz - 1)):
        face_sets[side] = hexes[mask][:, HEX_FACES[local_face]]
    return Mesh(points, hexes, node_sets, face_sets)


def nodes_where(mesh, predicate):
    """Node ids whose reference coordinates satisfy ``predicate(x, y, z)`` (vectorised)."""
    p = mesh.points
    return np.where(predicate(p[:, 0], p[:, 1], p[:, 2]))[0]


def merge(**parts):
    """One Mesh from named parts (separate bodies); their sets become 'part.set', plus 'part' (all nodes)."""
    points, hexes, node_sets, face_sets, offset = [], [], {}, {}, 0
    cell_data = {}
    for name, m in parts.items():
        points.append(m.points)
        hexes.append(m.hexes + offset)
        node_sets[name] = np.arange(offset, offset + m.n_nodes)
        for k, v in m.node_sets.items():
            node_sets[f"{name}.{k}"] = np.asarray(v) + offset
        for k, v in m.face_sets.items():
            face_sets[f"{name}.{k}"] = np.asarray(v) + offset
        for k, v in m.cell_data.items():
            cell_data.setdefault(k, []).append(np.asarray(v))
        offset += m.n_nodes
    cell_data = {k: np.concatenate(v) for k, v in cell_data.items() if len(v) == len(parts)}
    return Mesh(np.vstack(points), np.vstack(hexes), node_sets, face_sets, cell_data)
