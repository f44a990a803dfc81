"""A synthetic scene whose sharp video and events are exact (shared by the core tests)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from deblursr_core.events import make_events

__all__ = ['Scene', 'translating_scene']


@dataclass
class Scene:
    blurry: NDArray[np.float32]  # (H, W): the exact exposure mean of the sharp video
    events: NDArray
    exposure: tuple[int, int]
    sharp: Callable[[int], NDArray[np.float64]]  # t_ns -> (H, W) sharp frame
    c: float


def translating_scene(
    c: float = 0.3,
    height: int = 40,
    width: int = 48,
    shifts: int = 8,
    seed: int = 0,
    levels: int = 5,
    block: int = 4,
) -> Scene:
    """A block pattern whose log intensity is on a lattice of multiples of c, moving right one
    pixel at a time: every change of a pixel is an exact number of threshold crossings, so the
    events are exact and EDI with the true c recovers the video exactly."""
    rng = np.random.default_rng(seed)
    t0, duration = 1_000_000, 40_000_000
    wide = width + shifts + 1
    level = rng.integers(0, levels, size=(height // block + 1, wide // block + 1))
    level = np.kron(level, np.ones((block, block), dtype=np.int64))[:height, :wide]
    phases = [level[:, shifts - k : shifts - k + width] for k in range(shifts + 1)]
    frames = [0.08 * np.exp(c * phase) for phase in phases]
    shift_times = [t0 + (k + 1) * duration // (shifts + 1) for k in range(shifts)]
    edges = [t0, *shift_times, t0 + duration]
    blurry = sum((edges[k + 1] - edges[k]) * frames[k] for k in range(shifts + 1)) / duration
    columns: list[list[NDArray]] = [[], [], [], []]
    for k in range(shifts):
        change = phases[k + 1] - phases[k]
        yy, xx = np.nonzero(change)
        for repeat in range(int(np.abs(change).max(initial=0))):
            keep = np.abs(change[yy, xx]) > repeat
            for column, values in zip(
                columns,
                (
                    np.full(keep.sum(), shift_times[k]),
                    xx[keep],
                    yy[keep],
                    np.sign(change[yy, xx][keep]),
                ),
                strict=True,
            ):
                column.append(values)
    events = make_events(*(np.concatenate(column) for column in columns))

    def sharp(t_ns: int) -> NDArray[np.float64]:
        return frames[int(np.searchsorted(np.array(shift_times), t_ns, side='right'))]

    return Scene(blurry.astype(np.float32), events, (t0, t0 + duration), sharp, c)
