"""Headless rendering: a Taichi rasteriser for triangle meshes, PNG/MP4 output.

Knows nothing of springs or lattices: it takes vertices, triangles and one colour
per triangle. Taichi must be initialised by the caller (``ti.init``).
"""
from .camera import Camera
from .io import FFmpegUnavailable, Mp4Writer, draw_label, ffmpeg_available, write_mp4, write_png
from .raster import Ground, render_mesh, visibility

__all__ = ["Camera", "Ground", "render_mesh", "visibility", "write_png", "write_mp4", "draw_label",
           "ffmpeg_available", "FFmpegUnavailable", "Mp4Writer"]
