"""The pinhole camera shared by renderers' sensors, GL matrices and reports."""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ibr.errors import InputError
from ibr.tolerances import tol

Vec3 = tuple[float, float, float]


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not math.isfinite(n) or n < tol.unit:
        raise InputError(f"{what} must be a finite non-zero vector, got {tuple(v.tolist())}; give a direction")
    return v / n


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: image right = forward x up, image top = up (the usual look_at convention)."""

    eye: Vec3
    """Centre of projection in world units (float64)."""
    forward: Vec3
    """Viewing direction (need not be unit length)."""
    up: Vec3
    """Approximate up direction; orthogonalised against ``forward``."""
    fov: float
    """Horizontal field of view in degrees, in (0, 180)."""
    width: int
    """Image width in pixels."""
    height: int
    """Image height in pixels."""

    def __post_init__(self) -> None:
        for name in ("eye", "forward", "up"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"camera {name} must be 3 finite numbers, got {v.tolist()}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (0.0 < float(self.fov) < 180.0):
            raise InputError(f"camera fov must be in (0, 180) degrees, got {self.fov}")
        if int(self.width) < 1 or int(self.height) < 1:
            raise InputError(f"camera resolution must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "fov", float(self.fov))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        f = _unit(np.asarray(self.forward), "camera forward")
        if np.linalg.norm(np.cross(f, np.asarray(self.up))) < 1e-9 * max(1.0, np.linalg.norm(self.up)):
            raise InputError(f"camera up {self.up} is parallel to forward {self.forward}; pick another up")

    @classmethod
    def look_at(cls, eye, target, up=(0.0, 1.0, 0.0), *, fov: float = 60.0,
                width: int = 128, height: int = 128) -> "Camera":
        """Camera at ``eye`` looking at ``target``."""
        e = np.asarray(eye, dtype=np.float64)
        return cls(tuple(e), tuple(np.asarray(target, dtype=np.float64) - e), tuple(up), fov, width, height)

    def supersampled(self, k: int) -> "Camera":
        """This camera with ``k`` times the pixels on each side: each of its k x k blocks tiles one of this
        camera's pixels exactly (same pose and field of view)."""
        return replace(self, width=self.width * k, height=self.height * k)

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal (right, up, forward) in world coordinates, float64."""
        f = _unit(np.asarray(self.forward), "camera forward")
        r = _unit(np.cross(f, np.asarray(self.up)), "camera right")
        u = np.cross(r, f)
        return r, u, f

    @property
    def tan_half(self) -> tuple[float, float]:
        """Tangents of the horizontal and vertical half-angles."""
        tx = math.tan(math.radians(self.fov) / 2.0)
        return tx, tx * self.height / self.width

    def pixel_directions(self) -> np.ndarray:
        """World-space directions (not unit) through pixel centres, HxWx3 top-down, forward component 1."""
        tx, ty = self.tan_half
        x = ((np.arange(self.width) + 0.5) / self.width * 2.0 - 1.0) * tx
        y = (1.0 - (np.arange(self.height) + 0.5) / self.height * 2.0) * ty
        r, u, f = self.basis()
        return f + x[None, :, None] * r + y[:, None, None] * u

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (x right, y down, continuous, pixel centre at +0.5) and depth along forward."""
        r, u, f = self.basis()
        d = np.asarray(points, dtype=np.float64) - np.asarray(self.eye)
        z = d @ f
        tx, ty = self.tan_half
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (d @ r / z / tx + 1.0) * 0.5 * self.width
            y = (1.0 - d @ u / z / ty) * 0.5 * self.height
        return np.stack([x, y], axis=-1), z

    def view_matrix(self, origin=None) -> np.ndarray:
        """World-to-GL-eye 4x4 (float64) for points given relative to ``origin`` (default the eye)."""
        r, u, f = self.basis()
        o = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
        t = o - np.asarray(self.eye)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = r, u, -f
        m[:3, 3] = [r @ t, u @ t, -f @ t]
        return m

    def projection_matrix(self, near: float, far: float) -> np.ndarray:
        """OpenGL perspective 4x4 (float64) for this camera's field of view."""
        if not (0.0 < near < far) or not math.isfinite(far):
            raise InputError(f"need 0 < near < far < inf, got near={near}, far={far}")
        tx, ty = self.tan_half
        p = np.zeros((4, 4))
        p[0, 0], p[1, 1] = 1.0 / tx, 1.0 / ty
        p[2, 2] = -(far + near) / (far - near)
        p[2, 3] = -2.0 * far * near / (far - near)
        p[3, 2] = -1.0
        return p
