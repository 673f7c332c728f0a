"""The physics: anisotropic GGX, lumitexels (fast and reference renderers), training samples."""

from lumimvs.render.lumitexel import render_lumitexels, render_lumitexels_torch
from lumimvs.render.points import SurfacePoints
from lumimvs.render.reference import render_lumitexels_reference

__all__ = ["SurfacePoints", "render_lumitexels", "render_lumitexels_reference", "render_lumitexels_torch"]
