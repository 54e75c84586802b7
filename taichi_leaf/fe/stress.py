"""Surface stresses of every element (top and bottom faces, ``hex8.surface_stress``) and hot-spot histories.

One kernel evaluates all elements (``element_rows``: a State's surface fields, the static state of a road run,
and the centre stresses and strain energies of ``State.element_results``). A road run's
hot spots and its peak map are evaluated inside the step loop with the State's trace (``State.set_trace``):
no launch and no host copy per sample. The kernel takes only the State's arrays that the element reads
(``Geometry``, the same ndarrays): a launch with the whole State pack costs ~7 x more (0.99 against 0.13 ms,
122 hex8, 2 CPU cores).
"""

import numpy as np
import taichi as ti

from . import hex8
from .mesh import HEX_FACES
from .solver import StatePack

NS = 30          # hex8.surface_stress's 18 values, the larger von Mises of the two faces [18], the strain
PEAK, ENERGIES, CAUCHY = 18, 19, 21         # energies [19:21] and the centre's Cauchy stress (3x3, row-major) [21:30]
_Row = ti.types.vector(NS, ti.f64)
HOT_COLUMNS = ("top_sxx", "top_vm", "bottom_sxx", "bottom_vm")   # per hot spot, MPa in stress.csv
_GEOMETRY = ("conn", "bgrad", "hc", "vol", "R0", "hg", "hk", "lam_mu", "x")     # what hex8.surface_stress reads
Geometry = ti.types.argpack(**{k: ti.types.ndarray(dtype=StatePack.members[k][0], ndim=StatePack.members[k][1])
                               for k in _GEOMETRY})


def geometry(st):
    """The Geometry argument pack of State ``st`` (its own ndarrays, no copies)."""
    return Geometry(**{k: st.arrays[k] for k in _GEOMETRY})


@ti.kernel
def _element_rows(g: Geometry, out: ti.types.ndarray(dtype=_Row, ndim=1)):
    for e in range(g.conn.shape[0]):
        s, wi, wh, sig = hex8.element_state(g, e)
        for c in ti.static(range(18)):
            out[e][c] = s[c]
        out[e][PEAK] = ti.max(s[12], s[13])
        out[e][ENERGIES], out[e][ENERGIES + 1] = wi, wh
        for c in ti.static(range(9)):
            out[e][CAUCHY + c] = sig[c // 3, c % 3]


def element_rows(st):
    """(ne, NS) array of every element's outputs in the current state (columns above): one kernel, one copy
    of the element in every process for all of them."""
    out = ti.ndarray(_Row, st.n_elements)
    _element_rows(geometry(st), out)
    return out.to_numpy()


def surface_stress(st):
    """Surface stresses of the current state as numpy arrays (Pa): ``stress_top``, ``stress_bottom`` (ne, 6)
    Voigt, ``von_mises_top``, ``von_mises_bottom`` (ne,), ``sigma_xx_top``, ``sigma_xx_bottom`` (ne,) along
    the leaf, and ``faces`` (ne, 2, 4) the node ids of the top and bottom faces."""
    r = element_rows(st)
    faces = st.mesh.hexes[np.arange(st.n_elements)[:, None, None], HEX_FACES[r[:, 16:18].astype(int)]]
    return dict(stress_top=r[:, 0:6], stress_bottom=r[:, 6:12], von_mises_top=r[:, 12], von_mises_bottom=r[:, 13],
                sigma_xx_top=r[:, 14], sigma_xx_bottom=r[:, 15], faces=faces)


def face_average(st, faces, top, bottom):
    """Nodal average of top/bottom face values over the faces that hold each node (weighted by element
    volume): the continuous surface field where faces meet."""
    from ..io import nodal_average
    vol = np.repeat(st.vol.to_numpy(), 2)
    return nodal_average(faces.reshape(-1, 4), st.n_nodes, np.column_stack([top, bottom]).ravel(), vol)


def surface_von_mises(st, s=None):
    """Per element the larger of its top and bottom face von Mises (Pa), the VTU's von_mises_max."""
    s = surface_stress(st) if s is None else s
    return np.maximum(s["von_mises_top"], s["von_mises_bottom"])


def surface_fields(st):
    """VTU point and cell data of the surface stresses (names and units: README, Outputs)."""
    s = surface_stress(st)
    vm_max = surface_von_mises(st, s)
    cell = {k: s[k] for k in ("von_mises_top", "von_mises_bottom", "sigma_xx_top", "sigma_xx_bottom",
                              "stress_top", "stress_bottom")}
    cell["von_mises_max"] = vm_max
    point = dict(von_mises_surface_nodal=face_average(st, s["faces"], s["von_mises_top"], s["von_mises_bottom"]),
                 sigma_xx_surface_nodal=face_average(st, s["faces"], s["sigma_xx_top"], s["sigma_xx_bottom"]))
    return point, cell


class Recorder:
    """Hot-spot stress histories and the peak map of a run (road runs): per leaf (cell data ``leaf_id``, else
    the whole mesh) the element of highest surface von Mises in the state at construction (the static load),
    then the ``named`` elements. The step loop evaluates them (``State.set_trace`` with ``elements``, which
    also raises the running peak of every element, ``State.stress_peak``, here started at the static state);
    ``sample(rows)`` keeps the hot-spot columns of trace rows."""

    def __init__(self, st, named=()):
        ne = st.n_elements
        for e in named:
            if isinstance(e, bool) or not isinstance(e, (int, np.integer)) or not 0 <= e < ne:
                raise ValueError(f"hot spot element {e!r}: the mesh has elements 0..{ne - 1}")
        self.static = element_rows(st)[:, PEAK]
        leaf = np.asarray(st.mesh.cell_data.get("leaf_id", np.ones(ne, int)))
        xc = st.mesh.points[st.mesh.hexes].mean(axis=1)[:, 0]
        picks = [(int(sel[np.argmax(self.static[sel])]), "leaf peak") for sel in
                 (np.where(leaf == k)[0] for k in np.unique(leaf))]
        picks += [(int(e), "named") for e in named if int(e) not in {p for p, _ in picks}]
        self.spots = [dict(element=e, leaf=int(leaf[e]), x_m=float(xc[e]), reason=why,
                           static_von_mises_Pa=float(self.static[e])) for e, why in picks]
        self.elements = np.array([e for e, _ in picks], np.int32)
        st.set_stress_peak(self.static)
        self.hist, self.times = [], []
        self.mesh, self.displacement, self.pressure = st.mesh, st.displacements(), st.contact_pressure()
        self.state = st

    def sample(self, rows):
        """Keep the hot-spot values (Pa) of trace rows (``State.trace_rows`` of a State traced with
        ``elements=self.elements``)."""
        f = self.state.trace_fields(rows)
        self.times.extend(f["time_s"].tolist())
        self.hist.extend(f["hot"])

    def report(self, out_dir=None):
        """Hot spots with their extremes, the peak of the whole run; with ``out_dir`` also stress.csv (time_s,
        e<element>_<top|bottom>_<sxx|vm>_MPa) and the peak map stress_peak/ (a one-step VTU series: cell data
        von_mises_peak, von_mises_static (Pa), point data displacement and contact_pressure of the static
        state)."""
        from ..io import VTUSeries, nodal_average, write_csv
        h = np.array(self.hist).reshape(len(self.hist), len(self.spots), len(HOT_COLUMNS)) / 1e6
        peak = self.state.stress_peak()
        for k, spot in enumerate(self.spots):
            spot.update(peak_von_mises_Pa=float(peak[spot["element"]]),
                        sxx_top_range_MPa=[float(h[:, k, 0].min()), float(h[:, k, 0].max())],
                        sxx_bottom_range_MPa=[float(h[:, k, 2].min()), float(h[:, k, 2].max())])
        e = int(np.argmax(peak))
        xc = self.mesh.points[self.mesh.hexes[e]].mean(axis=0)
        summary = dict(hot_spots=self.spots, samples=len(self.times), peak_von_mises_Pa=float(peak[e]),
                       peak_element=e, peak_x_m=float(xc[0]))
        if out_dir is not None:
            cols = {"time_s": np.array(self.times)}
            for k, spot in enumerate(self.spots):
                for c, name in enumerate(HOT_COLUMNS):
                    cols[f"e{spot['element']}_{name}_MPa"] = h[:, k, c]
            write_csv(out_dir / "stress.csv", cols, header_comment="surface stress at the hot spots (MPa): sxx along "
                      "the leaf (signed), vm von Mises (H-M-H), top and bottom faces; hot spots in report.json")
            cell = dict(von_mises_peak=peak, von_mises_static=self.static, **self.mesh.cell_data)
            point = dict(displacement=self.displacement, contact_pressure=self.pressure,
                         von_mises_peak_nodal=nodal_average(self.mesh.hexes, self.mesh.n_nodes, peak))
            with VTUSeries(out_dir / "stress_peak", self.mesh.points, self.mesh.hexes) as vtu:
                vtu.write(self.times[-1] if self.times else 0.0, point, cell)
        return summary
