"""Figures rebuilt from result files: off-screen pyvista stress maps (viz.render) and
matplotlib plots of CSV histories (viz.plots). Reads only VTU/PVD/CSV; never imports taichi.
"""
