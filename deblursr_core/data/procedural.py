"""Procedural source images: dead-leaves scenes, a stand-in for natural image statistics.

The dead-leaves model (Matheron; Lee, Mumford and Huang, IJCV 2001) stacks occluding shapes whose
sizes follow a power law, so the image has edges at every scale and occlusions everywhere, as
photographs do. Each leaf here is a disk, a rectangle or a polygon with a flat grey level, a
linear shading ramp or a stripe texture. An image is a pure function of its seed: source names
``deadleaves:<seed>`` (``sources.load_source``) make an unlimited, reproducible supply of training
scenes that no photograph licence limits.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from deblursr_core.errors import InputError

__all__ = ['DEAD_LEAVES_PREFIX', 'dead_leaves', 'is_procedural']

DEAD_LEAVES_PREFIX = 'deadleaves:'
SIZE = 512  # pixels; scenes zoom into it like into a photograph
MIN_RADIUS, MAX_RADIUS = 3.0, 160.0  # pixels
POWER = 3.0  # radius density ~ r^-POWER: scale invariance (Lee, Mumford and Huang)


def is_procedural(name: str) -> bool:
    return name.startswith(DEAD_LEAVES_PREFIX)


def _radius(rng: np.random.Generator) -> float:
    """Inverse-CDF draw from r^-POWER on [MIN_RADIUS, MAX_RADIUS]."""
    a, b, k = MIN_RADIUS, MAX_RADIUS, 1.0 - POWER
    return float((a**k + rng.random() * (b**k - a**k)) ** (1.0 / k))


def _leaf_texture(
    rng: np.random.Generator, size: int, box: tuple[int, int, int, int], level: float
) -> NDArray[np.float32]:
    """A leaf's intensity over its bounding box (x, y, w, h): flat, a shading ramp or stripes."""
    x, y, w, h = box
    kind = rng.random()
    if kind < 0.6:
        return np.full((h, w), level, np.float32)
    yy, xx = np.mgrid[y : y + h, x : x + w].astype(np.float32) / size
    angle = rng.uniform(0, np.pi)
    along = np.cos(angle) * xx + np.sin(angle) * yy
    if kind < 0.85:
        ramp = rng.uniform(-0.4, 0.4)
        return (level + ramp * (along - 0.5)).astype(np.float32)
    period = rng.uniform(0.01, 0.08)
    amplitude = rng.uniform(0.05, 0.3)
    return (level + amplitude * np.sin(2 * np.pi * along / period)).astype(np.float32)


def dead_leaves(seed: int, size: int = SIZE, leaves: int = 6000) -> NDArray[np.float32]:
    """A (size, size) float32 image in [0, 1]; the same seed gives the same image everywhere
    (OpenCV rasterizes integer coordinates, no CPU-dispatched float arithmetic)."""
    if size < 16 or leaves < 1:
        raise InputError(f'dead_leaves needs size >= 16 and leaves >= 1, got {size}, {leaves}')
    rng = np.random.default_rng([0x1EAF, int(seed)])
    canvas = np.full((size, size), rng.uniform(0.2, 0.8), np.float32)
    covered = np.zeros((size, size), bool)
    # Painted front to back: a leaf fills only what the leaves before it left uncovered, so the
    # image is the limit of infinitely many leaves once it is covered (Lee, Mumford and Huang).
    for index in range(leaves):
        cx, cy = (int(v) for v in rng.integers(-16, size + 16, 2))
        r = _radius(rng)
        reach = int(np.ceil(1.8 * r)) + 2  # every shape below fits in this square
        x0, y0 = max(cx - reach, 0), max(cy - reach, 0)
        x1, y1 = min(cx + reach + 1, size), min(cy + reach + 1, size)
        if x1 <= x0 or y1 <= y0:
            continue
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)  # the leaf's box, origin (x0, y0)
        lx, ly = cx - x0, cy - y0
        shape = rng.random()
        if shape < 0.5:
            cv2.circle(mask, (lx, ly), max(round(r), 1), 1, -1, cv2.LINE_8)
        elif shape < 0.75:
            w, h = r * rng.uniform(0.5, 1.5), r * rng.uniform(0.5, 1.5)
            box = ((float(lx), float(ly)), (2 * w, 2 * h), float(rng.uniform(0, 180)))
            corners = np.round(cv2.boxPoints(box)).astype(np.int32)
            cv2.fillPoly(mask, [corners], 1, cv2.LINE_8)
        else:
            k = int(rng.integers(3, 8))
            angles = np.sort(rng.uniform(0, 2 * np.pi, k))
            radii = r * rng.uniform(0.4, 1.2, k)
            pts = np.stack([lx + radii * np.cos(angles), ly + radii * np.sin(angles)], 1)
            cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 1, cv2.LINE_8)
        free = ~covered[y0:y1, x0:x1]
        inside = mask.astype(bool) & free
        level = float(rng.beta(1.2, 1.2))
        if not inside.any():
            continue
        texture = _leaf_texture(rng, size, (x0, y0, x1 - x0, y1 - y0), level)
        canvas[y0:y1, x0:x1][inside] = texture[inside]
        covered[y0:y1, x0:x1] |= inside
        if index % 256 == 255 and covered.mean() > 0.998:
            break  # the rest is the ground the leaves fall on
    return np.clip(canvas, 0.0, 1.0)


def procedural_seed(name: str) -> int:
    try:
        return int(name[len(DEAD_LEAVES_PREFIX) :])
    except ValueError as error:
        raise InputError(
            f'procedural source {name!r}: expected {DEAD_LEAVES_PREFIX}<integer seed>'
        ) from error
