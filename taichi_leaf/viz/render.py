"""Off-screen pyvista stress maps from result files (VTU/PVD only, no solver needed).

    taichi-leaf render RUN_DIR --field von_mises --out fig.png [--step K] [--exaggeration Z]
"""

import math
from pathlib import Path

import matplotlib
import numpy as np
import pyvista as pv
from PIL import Image
from vtkmodules.vtkCommonCore import VTK_FONT_FILE, vtkLogger

from taichi_leaf.io import field_values, read_series, read_step, select_step

pv.OFF_SCREEN = True
# Without an X display VTK's X window warns "bad X server connection" on every render and draws off
# screen all the same: keep VTK's errors only.
vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)

# VTK's built-in sans font draws '[' like '('; DejaVu Sans (shipped with matplotlib, which
# pyvista requires) keeps unit brackets readable and matches the matplotlib plots.
FONT_FILE = str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf")

# field -> (label, unit shown, factor from SI): stresses and pressures are read in MPa.
DISPLAY = {
    "von_mises": ("von Mises", "MPa", 1e-6),
    "von_mises_nodal": ("von Mises (nodal)", "MPa", 1e-6),
    "contact_pressure": ("contact pressure", "MPa", 1e-6),
    # surface stresses (taichi_leaf.fe.stress): VTU steps of a run, and the peak map stress_peak/ of a road run
    **{f: (label, "MPa", 1e-6) for f, label in (
        ("von_mises_max", "von Mises (surface)"), ("von_mises_top", "von Mises (top)"),
        ("von_mises_bottom", "von Mises (bottom)"), ("von_mises_surface_nodal", "von Mises (surface, nodal)"),
        ("von_mises_peak", "peak von Mises"), ("von_mises_peak_nodal", "peak von Mises (nodal)"),
        ("von_mises_static", "static von Mises"), ("sigma_xx_top", "sigma_xx (top)"),
        ("sigma_xx_bottom", "sigma_xx (bottom)"), ("sigma_xx_surface_nodal", "sigma_xx (surface, nodal)"))},
    "displacement": ("|displacement|", "mm", 1e3),
    "velocity": ("|velocity|", "m/s", 1.0),
    "leaf_id": ("leaf", "", 1.0),
}

# camera direction (from the focal point towards the camera) and view-up per view
VIEWS = {
    "iso": ((1.0, -1.0, 1.0), (0.0, 0.0, 1.0)),
    "side": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),  # x to the right, z up
    "top": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
}


def display_values(mesh, field):
    """(values in display units, 'point' | 'cell'); vectors become their magnitude."""
    values, where = field_values(mesh, field)
    values = np.asarray(values, dtype=float)
    if values.ndim == 2 and values.shape[1] == 3:
        values = np.linalg.norm(values, axis=1)
    elif values.ndim != 1:
        raise ValueError(f"field {field!r} has {values.shape[1]} components; draw a scalar "
                         "or 3-vector field (for stress use von_mises)")
    return values * _display(field)[2], where


def _display(field):
    """(label, unit, factor); fields not in DISPLAY are shown by name, unscaled."""
    return DISPLAY.get(field, (field, "", 1.0))


def bar_title(field):
    label, unit, _ = _display(field)
    return f"{label} [{unit}]" if unit else label


def peak_step(steps, field):
    """Index of the step whose largest field value is the largest of the series."""
    peaks = [np.max(display_values(read_step(s.path), field)[0]) for s in steps]
    return int(np.argmax(peaks))


def _shape(mesh, warp, exaggeration_z):
    """Drawn points: reference + warp * displacement, z scaled about the reference centre."""
    ref = np.asarray(mesh.points, dtype=float)
    pts = ref.copy()
    if warp and "displacement" in mesh.point_data:
        pts += warp * mesh.point_data["displacement"]
    zc = 0.5 * (ref[:, 2].min() + ref[:, 2].max())
    pts[:, 2] = zc + exaggeration_z * (pts[:, 2] - zc)
    return pts


def _grid(mesh, points, values, where):
    grid = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: mesh.cells_dict["hexahedron"]}, points)
    (grid.point_data if where == "point" else grid.cell_data)["values"] = values
    return grid


def _fit_camera(plotter, points, view, window_size):
    """Parallel projection framing all points in 78 % of the width (left of the colour bar)
    and 80 % of the height."""
    direction, up = (np.asarray(v, dtype=float) for v in VIEWS[view])
    direction /= np.linalg.norm(direction)
    right = np.cross(-direction, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, -direction)
    lo, hi = points.min(axis=0), points.max(axis=0)
    centre = 0.5 * (lo + hi)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]) - centre
    width, height = np.ptp(corners @ right), np.ptp(corners @ true_up)
    aspect = window_size[0] / window_size[1]
    scale = max(height / (2 * 0.80), width / (2 * 0.78 * aspect), 1e-12)
    # centre the shape at 45 % of the width: the colour bar sits at 90 %
    focal = centre + right * 0.05 * (2 * scale * aspect)
    distance = 4.0 * max(np.linalg.norm(hi - lo), 1e-12)
    cam = plotter.camera
    cam.SetParallelProjection(True)
    cam.focal_point = focal
    cam.position = focal + distance * direction
    cam.up = true_up
    cam.parallel_scale = scale
    plotter.reset_camera_clipping_range()


def _plotter(grid, field, clim, cmap, window_size):
    p = pv.Plotter(off_screen=True, window_size=list(window_size))
    p.set_background("white")
    actor = p.add_mesh(grid, scalars="values", clim=clim, cmap=cmap, show_scalar_bar=True,
                       scalar_bar_args=dict(title=bar_title(field), vertical=True,
                                            position_x=0.9, position_y=0.1, height=0.8,
                                            width=0.05, color="black", fmt="%.4g"))
    bar = p.scalar_bars[bar_title(field)]
    for prop in (bar.GetTitleTextProperty(), bar.GetLabelTextProperty()):
        prop.SetFontFamily(VTK_FONT_FILE)
        prop.SetFontFile(FONT_FILE)
    return p, actor


def _add_title(plotter, text):
    return plotter.add_text(text, position="upper_left", font_size=12, color="black",
                            font_file=FONT_FILE)


def _title(field, step, warp, exaggeration_z):
    parts = [bar_title(field), f"step {step.index}"]
    if not math.isnan(step.time):
        parts.append(f"t = {step.time:.6g} s")
    if warp != 1.0:
        parts.append(f"displacement x{warp:g}")
    if exaggeration_z != 1.0:
        parts.append(f"z scale x{exaggeration_z:g}")
    return ",  ".join(parts)


def render(run_dir_or_vtu, field="von_mises", out="fig.png", step=None, exaggeration_z=1.0,
           warp=1.0, window_size=(1600, 700), cmap="turbo", clim=None, view="iso"):
    """Draw one step of a field off-screen to a PNG; returns what was drawn.

    step=None picks the step where the field's largest value peaks over the series. The
    returned dict has field, step, time, unit, data_range (min, max of the step's values)
    and clim (the colour range the mapper used), both in display units (MPa for stresses).
    """
    if view not in VIEWS:
        raise ValueError(f"view {view!r}: choose one of {', '.join(VIEWS)}")
    if not (math.isfinite(warp) and math.isfinite(exaggeration_z) and exaggeration_z > 0):
        raise ValueError(f"warp={warp!r}, exaggeration_z={exaggeration_z!r}: must be finite, exaggeration > 0")
    steps = read_series(run_dir_or_vtu)
    if step is None:
        step = peak_step(steps, field) if len(steps) > 1 else 0
    chosen = select_step(steps, step)
    mesh = read_step(chosen.path)
    values, where = display_values(mesh, field)
    data_range = (float(values.min()), float(values.max()))
    points = _shape(mesh, warp, exaggeration_z)
    p, actor = _plotter(_grid(mesh, points, values, where), field,
                        data_range if clim is None else clim, cmap, window_size)
    _add_title(p, _title(field, chosen, warp, exaggeration_z))
    _fit_camera(p, points, view, window_size)
    p.screenshot(str(out))
    drawn = dict(field=field, step=chosen.index, time=chosen.time, where=where,
                 unit=_display(field)[1], data_range=data_range,
                 clim=tuple(float(c) for c in actor.mapper.scalar_range), out=str(out))
    p.close()
    return drawn


def animate(run_dir, field="von_mises", out="anim.gif", exaggeration_z=1.0, warp=1.0,
            window_size=(1200, 525), cmap="turbo", view="iso", fps=10):
    """GIF over the series with one colour range (the series' min..max) and a fixed camera."""
    steps = read_series(run_dir)
    meshes = [read_step(s.path) for s in steps]
    frames = [(_shape(m, warp, exaggeration_z), *display_values(m, field)) for m in meshes]
    clim = (min(v.min() for _, v, _ in frames), max(v.max() for _, v, _ in frames))
    grid = _grid(meshes[0], *frames[0])
    p, _ = _plotter(grid, field, clim, cmap, window_size)
    text = _add_title(p, "")
    _fit_camera(p, np.concatenate([pts for pts, _, _ in frames]), view, window_size)
    images = []
    for s, (pts, values, _) in zip(steps, frames):
        grid.points = pts
        grid["values"][:] = values
        text.set_text("upper_left", _title(field, s, warp, exaggeration_z))
        p.render()
        images.append(Image.fromarray(p.screenshot(return_img=True)))
    p.close()
    # Pillow (a matplotlib dependency) writes the GIF, so imageio is not needed.
    images[0].save(out, save_all=True, append_images=images[1:], duration=1000 / fps, loop=0)
    return str(out)
