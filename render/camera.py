"""Perspective pinhole camera with a look-at frame (numpy only).

Conventions: world units are whatever the mesh uses (cm in tacrack). Image
pixel (i, j) = (column, row) covers [i, i+1] x [j, j+1]; its centre is at
(i + 0.5, j + 0.5); rows grow downwards. Depth is the view-space distance
along the viewing axis (not the Euclidean distance to the eye).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking from ``eye`` at ``target``."""

    eye: tuple[float, float, float]
    """camera centre, world coordinates"""
    target: tuple[float, float, float]
    """point the optical axis passes through"""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """world direction that appears upwards in the image (z up in tacrack)"""
    fov_deg: float = 35.0
    """vertical field of view [degrees]"""
    width: int = 1280
    """image width [pixels]"""
    height: int = 720
    """image height [pixels]"""
    near: float = 1e-3
    """triangles with a vertex closer than this depth are dropped (no clipping)"""

    def __post_init__(self):
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be positive, got {self.width}x{self.height}")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"vertical fov must be in (0, 180) degrees, got {self.fov_deg}")
        f = np.asarray(self.target, float) - np.asarray(self.eye, float)
        if np.linalg.norm(f) == 0.0:
            raise ValueError("eye and target coincide")
        if np.linalg.norm(np.cross(f, np.asarray(self.up, float))) < 1e-12 * np.linalg.norm(f):
            raise ValueError("up is parallel to the viewing direction")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward): orthonormal camera axes in world coordinates."""
        forward = np.asarray(self.target, float) - np.asarray(self.eye, float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(self.up, float))
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return right, up, forward

    def focal_px(self, scale: float = 1.0) -> float:
        """Focal length [pixels] of an image ``scale`` times the nominal size."""
        return scale * 0.5 * self.height / np.tan(0.5 * np.radians(self.fov_deg))

    def project(self, points, *, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) as (x right, y down) and depth (N,) of world points (N, 3).

        Closed form: x = W/2 + f X/Z, y = H/2 - f Y/Z with (X, Y, Z) the point in
        camera axes (right, up, forward) and f = (H/2) / tan(fov/2). ``scale``
        gives the coordinates on a supersampled image (W, H and f times scale).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.asarray(self.eye, float)
        right, up, forward = self.basis()
        x, y, z = p @ right, p @ up, p @ forward
        f = self.focal_px(scale)
        with np.errstate(divide="ignore", invalid="ignore"):
            px = 0.5 * self.width * scale + f * x / z
            py = 0.5 * self.height * scale - f * y / z
        return np.stack([px, py], axis=1), z

    def with_size(self, width: int, height: int) -> "Camera":
        """The same view at another image size."""
        return Camera(self.eye, self.target, self.up, self.fov_deg, int(width), int(height), self.near)

    @classmethod
    def framing(cls, bounds_min, bounds_max, *, width: int = 1280, height: int = 720,
                azimuth_deg: float = -55.0, elevation_deg: float = 28.0, fov_deg: float = 30.0,
                margin: float = 1.15, target=None) -> "Camera":
        """A camera that sees the whole box [bounds_min, bounds_max].

        The eye sits on a sphere around the box centre (azimuth measured from +x
        towards +y, elevation above the xy plane) at the distance where the box's
        bounding sphere, times ``margin``, fits both the vertical and the
        horizontal field of view.
        """
        lo = np.asarray(bounds_min, float)
        hi = np.asarray(bounds_max, float)
        centre = 0.5 * (lo + hi) if target is None else np.asarray(target, float)
        radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-9) * margin
        half_v = 0.5 * np.radians(fov_deg)
        half_h = np.arctan(np.tan(half_v) * width / height)
        dist = radius / np.sin(min(half_v, half_h))
        az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
        direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        eye = centre + dist * direction
        return cls(tuple(eye), tuple(centre), (0.0, 0.0, 1.0), float(fov_deg), int(width),
                   int(height), near=1e-3 * dist)
