"""Synthetic dynamic scenes: a photograph moved by a smooth camera homography, with independently
moving
foreground objects with hard edges (cut from other photographs) on top of it.

Geometry lives in canonical pixel coordinates of an ``H x W`` view; ``render(u, factor)`` draws
the scene
at ``factor`` times that resolution at normalized time ``u`` (0 = exposure start, 1 = exposure
end),
supersampled and area-averaged, so any output size and any frame rate comes from one description.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from deblursr_core.data.sources import load_source

__all__ = ['Layer', 'Scene', 'random_scene']


@dataclass(frozen=True)
class Layer:
    """One moving textured layer. Motion is quadratic in u: x(u) = x0 + v u + a u^2 / 2 (canonical
    px).

    ``zoom`` is source pixels per canonical pixel; ``tex_center`` the source point at the layer's
    centre.
    ``polygon`` (K, 2) in canonical px about the centre gives the hard-edged mask (None: full
    frame).
    """

    source: str
    tex_center: tuple[float, float]  # (x, y) in source pixels
    zoom: float
    center: tuple[float, float]  # (x, y) canonical px at u = 0
    velocity: tuple[float, float]  # canonical px per exposure
    accel: tuple[float, float]
    angle: float  # rad at u = 0
    spin: float  # rad per exposure
    log_scale_rate: float  # d log(scale) / du
    perspective: tuple[float, float]  # per-exposure rate of the projective terms (background only)
    gain: float  # intensity gain
    offset: float  # intensity offset
    polygon: tuple[tuple[float, float], ...] | None = None

    def inverse_map(self, u: float, view_to_canonical: NDArray[np.float64]) -> NDArray[np.float64]:
        """3x3 map from output pixels to source pixels at time u (for cv2 WARP_INVERSE_MAP)."""
        cx = self.center[0] + self.velocity[0] * u + 0.5 * self.accel[0] * u * u
        cy = self.center[1] + self.velocity[1] * u + 0.5 * self.accel[1] * u * u
        angle = self.angle + self.spin * u
        scale = float(np.exp(self.log_scale_rate * u))
        cos, sin = np.cos(angle), np.sin(angle)
        # canonical -> layer-local (undo translation, rotation, scale), then local -> source.
        to_local = np.array([[cos, sin, 0.0], [-sin, cos, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
            [[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]]
        )
        to_local[:2] /= scale
        px, py = self.perspective
        projective = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [px * u, py * u, 1.0]])
        to_source = np.array(
            [
                [self.zoom, 0.0, self.tex_center[0]],
                [0.0, self.zoom, self.tex_center[1]],
                [0.0, 0.0, 1.0],
            ]
        )
        return to_source @ projective @ to_local @ view_to_canonical


@dataclass(frozen=True)
class Scene:
    height: int
    width: int
    background: Layer
    objects: tuple[Layer, ...]

    def render(self, u: float, factor: int = 1, supersample: int = 2) -> NDArray[np.float32]:
        """The sharp frame at time u, (H*factor, W*factor) float32 in [0, 1]."""
        f = factor * supersample
        out_w, out_h = self.width * f, self.height * f
        # Output pixel centre (x + 0.5) / f - 0.5 in canonical pixels.
        view = np.array(
            [[1.0 / f, 0.0, 0.5 / f - 0.5], [0.0, 1.0 / f, 0.5 / f - 0.5], [0.0, 0.0, 1.0]]
        )
        frame = self._draw(self.background, u, view, out_w, out_h, f)
        for layer in self.objects:
            texture = self._draw(layer, u, view, out_w, out_h, f)
            mask = self._mask(layer, u, view, out_w, out_h, f)
            frame = mask * texture + (1.0 - mask) * frame
        if supersample > 1:
            frame = cv2.resize(
                frame, (self.width * factor, self.height * factor), interpolation=cv2.INTER_AREA
            )
        return np.clip(frame, 0.0, 1.0).astype(np.float32)

    @staticmethod
    def _draw(layer: Layer, u: float, view, out_w: int, out_h: int, f: int) -> NDArray[np.float32]:
        source = _prefiltered(layer.source, layer.zoom / f)
        m = layer.inverse_map(u, view)
        warped = cv2.warpPerspective(
            source,
            m,
            (out_w, out_h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REFLECT_101,
        )
        return layer.gain * warped + layer.offset

    @staticmethod
    def _mask(layer: Layer, u: float, view, out_w: int, out_h: int, f: int) -> NDArray[np.float32]:
        assert layer.polygon is not None
        poly = np.asarray(layer.polygon, dtype=np.float64)
        # Rasterize the polygon in a local frame (8 local px per canonical px), then warp it like
        # the texture.
        res = 8.0
        half = float(np.abs(poly).max()) + 1.0
        size = int(np.ceil(2 * half * res))
        local = np.zeros((size, size), dtype=np.float32)
        pts = np.round((poly + half) * res * 16).astype(np.int32)  # 4 fractional bits
        cv2.fillPoly(local, [pts], 1.0, lineType=cv2.LINE_8, shift=4)
        to_mask = np.array([[res, 0.0, half * res], [0.0, res, half * res], [0.0, 0.0, 1.0]])
        no_tex = Layer(**{**layer.__dict__, 'zoom': 1.0, 'tex_center': (0.0, 0.0)})
        m = to_mask @ no_tex.inverse_map(u, view)
        return cv2.warpPerspective(
            local,
            m,
            (out_w, out_h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )


_PREFILTER_CACHE: dict[tuple[str, float], NDArray[np.float32]] = {}


def _prefiltered(name: str, src_per_out: float) -> NDArray[np.float32]:
    """The source blurred against aliasing when one output pixel spans more than one source
    pixel."""
    key = (name, round(src_per_out, 1))
    if key not in _PREFILTER_CACHE:
        image = load_source(name)
        sigma = 0.5 * np.sqrt(max(key[1] ** 2 - 1.0, 0.0))
        _PREFILTER_CACHE[key] = (
            cv2.GaussianBlur(image, (0, 0), sigma) if sigma > 0.05 else np.ascontiguousarray(image)
        )
        if len(_PREFILTER_CACHE) > 64:
            _PREFILTER_CACHE.pop(next(iter(_PREFILTER_CACHE)))
    return _PREFILTER_CACHE[key]


def _random_polygon(rng: np.random.Generator, radius: float) -> tuple[tuple[float, float], ...]:
    """A star-shaped polygon (hard edges, some concave corners) or a rectangle, about the
    origin."""
    if rng.random() < 0.3:
        w, h = radius * rng.uniform(0.6, 1.0), radius * rng.uniform(0.4, 1.0)
        return ((-w, -h), (w, -h), (w, h), (-w, h))
    k = int(rng.integers(5, 10))
    angles = np.sort(rng.uniform(0, 2 * np.pi, k))
    radii = radius * rng.uniform(0.5, 1.0, k)
    return tuple(
        (float(r * np.cos(a)), float(r * np.sin(a))) for r, a in zip(radii, angles, strict=True)
    )


def random_scene(
    rng: np.random.Generator,
    height: int,
    width: int,
    background: str,
    object_sources: tuple[str, ...],
    max_objects: int = 3,
    camera_speed: tuple[float, float] = (4.0, 24.0),
    object_speed: tuple[float, float] = (8.0, 40.0),
) -> Scene:
    """A random scene: speeds are canonical pixels per exposure (the blur length)."""
    size = max(height, width)

    def layer(source: str, zoom_extent: float, speed: tuple[float, float], is_bg: bool) -> Layer:
        src_h, src_w = load_source(source).shape
        zoom = min(src_h, src_w) / (zoom_extent * size) * rng.uniform(0.7, 1.0)
        margin = 0.3 * min(src_h, src_w)
        tex = (
            float(rng.uniform(margin, src_w - margin)),
            float(rng.uniform(margin, src_h - margin)),
        )
        direction = rng.uniform(0, 2 * np.pi)
        v = rng.uniform(*speed)
        velocity = (float(v * np.cos(direction)), float(v * np.sin(direction)))
        accel = tuple(float(a) for a in rng.normal(0.0, 0.4 * v, 2))
        lo, hi = rng.uniform(0.0, 0.15), rng.uniform(0.75, 1.0)
        if is_bg:
            center = (width / 2 - 0.5, height / 2 - 0.5)
            spin = float(rng.normal(0.0, 0.05))
            persp = tuple(float(p) for p in rng.normal(0.0, 2e-4, 2))
            scale_rate = float(rng.normal(0.0, 0.04))
            polygon = None
        else:
            center = (
                float(rng.uniform(0.15, 0.85) * width),
                float(rng.uniform(0.15, 0.85) * height),
            )
            spin = float(rng.normal(0.0, 0.3))
            persp = (0.0, 0.0)
            scale_rate = float(rng.normal(0.0, 0.05))
            polygon = _random_polygon(rng, rng.uniform(0.12, 0.3) * min(height, width))
        return Layer(
            source=source,
            tex_center=tex,
            zoom=float(zoom),
            center=center,
            velocity=velocity,
            accel=accel,
            angle=float(rng.uniform(-0.3, 0.3)) if is_bg else float(rng.uniform(0, 6.3)),
            spin=spin,
            log_scale_rate=scale_rate,
            perspective=persp,
            gain=float(hi - lo),
            offset=float(lo),
            polygon=polygon,
        )

    bg = layer(background, 1.6, camera_speed, True)
    n_obj = int(rng.integers(1, max_objects + 1)) if max_objects > 0 else 0
    objects = tuple(
        layer(object_sources[int(rng.integers(len(object_sources)))], 1.2, object_speed, False)
        for _ in range(n_obj)
    )
    return Scene(height, width, bg, objects)
