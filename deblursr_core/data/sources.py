"""The photographs the synthetic data set is made from: images that scikit-image ships in its wheel
(no download), each with its origin and licence, split into train and test BY SOURCE IMAGE."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from deblursr_core.data.procedural import dead_leaves, is_procedural, procedural_seed
from deblursr_core.errors import InputError

__all__ = [
    'LUMA_WEIGHTS',
    'SOURCES',
    'SPLITS',
    'SourceImage',
    'load_source',
    'rgb_to_luma',
    'sources_for_split',
]


@dataclass(frozen=True)
class SourceImage:
    name: str  # file name inside skimage/data
    split: str  # 'train' or 'test'
    origin: str  # who made it / where skimage took it from
    licence: str
    randomized_only: bool = False  # used by randomized splits only, so that the plain split's
    #                                samples stay as they were made before it was added


SOURCES: tuple[SourceImage, ...] = (
    SourceImage(
        'astronaut.png', 'train', 'NASA photograph of Eileen Collins', 'public domain (NASA)'
    ),
    SourceImage('camera.png', 'train', 'photograph by Lav Varshney', 'CC0'),
    SourceImage('chelsea.png', 'train', 'photograph by Stefan van der Walt', 'CC0'),
    SourceImage('grass.png', 'train', 'DeviantArt linolafett "Grass 01", cropped to grey', 'CC0'),
    SourceImage('gravel.png', 'train', 'CC0Textures Gravel04, rescaled and cropped', 'CC0'),
    SourceImage(
        'coins.png', 'train', 'Brooklyn Museum collection', 'no known copyright restrictions'
    ),
    SourceImage(
        'hubble_deep_field.jpg',
        'train',
        'NASA / HubbleSite release 2012-37',
        'public domain (NASA)',
    ),
    SourceImage('retina.jpg', 'train', 'Wikimedia Commons fundus photograph', 'CC0 1.0'),
    SourceImage('text.png', 'train', 'Wikipedia File:Corner.png', 'public domain'),
    SourceImage(
        'horse.png',
        'train',
        'openclipart "horse" by Andreas Preuss (marauder)',
        'CC0',
        randomized_only=True,
    ),
    SourceImage(
        'cell.png',
        'train',
        'Allen Institute for Cell Science, qpformat',
        'CC0',
        randomized_only=True,
    ),
    SourceImage(
        'ihc.png',
        'train',
        'Center for Microscopy And Molecular Imaging (CMMI)',
        'no known copyright restrictions',
        randomized_only=True,
    ),
    SourceImage(
        'microaneurysms.png',
        'train',
        'HRF Image Database, Andreas Maier',
        'CC0',
        randomized_only=True,
    ),
    SourceImage('coffee.png', 'test', 'photograph by Rachel Michetti', 'CC0'),
    SourceImage(
        'rocket.jpg', 'test', 'SpaceX photograph (Flickr spacexphotos)', 'public domain (SpaceX)'
    ),
    SourceImage('brick.png', 'test', 'CC0Textures Bricks25, perspective-corrected', 'CC0'),
    # The robustness grid (evaluate --grid): matplotlib's sample data, never trained on, and the
    # test split's photographs.
    SourceImage(
        'mpl:grace_hopper.jpg',
        'eval',
        'matplotlib sample data: US Navy portrait of Grace Hopper',
        'public domain (US Navy)',
    ),
    SourceImage(
        'mpl:jacksboro_fault_dem.npz',
        'eval',
        'matplotlib sample data: USGS elevation model of the Jacksboro fault, hill-shaded',
        'public domain (USGS)',
    ),
    SourceImage('coffee.png', 'eval', 'photograph by Rachel Michetti', 'CC0'),
    SourceImage(
        'rocket.jpg', 'eval', 'SpaceX photograph (Flickr spacexphotos)', 'public domain (SpaceX)'
    ),
    SourceImage('brick.png', 'eval', 'CC0Textures Bricks25, perspective-corrected', 'CC0'),
)
SPLITS = ('train', 'test', 'eval')
MATPLOTLIB_PREFIX = 'mpl:'  # a file of matplotlib's sample data (mpl-data/sample_data)
LUMA_WEIGHTS = (0.299, 0.587, 0.114)  # R, G, B (ITU-R BT.601, as OpenCV's RGB2GRAY)


def rgb_to_luma(rgb: NDArray[np.floating]) -> NDArray[np.float32]:
    """(..., 3 or 4) RGB(A) -> (...) float32 BT.601 luma, alpha dropped.

    Written as separate float32 multiplies and adds, each rounded by IEEE rules, so every CPU
    gives the same bits. A matrix product (``rgb @ weights``) goes through the BLAS, whose kernel
    is picked at run time per CPU and may fuse the multiply-adds: the last bit then depends on
    the machine, and so would every synthetic sample and bag made from these images.
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    r, g, b = (np.float32(w) for w in LUMA_WEIGHTS)
    return r * rgb[..., 0] + g * rgb[..., 1] + b * rgb[..., 2]


def sources_for_split(split: str, randomized: bool = False) -> tuple[SourceImage, ...]:
    """The split's source images; ``randomized`` includes those only randomized splits use."""
    if split not in SPLITS:
        raise InputError(f'split must be one of {SPLITS}, got {split!r}')
    return tuple(s for s in SOURCES if s.split == split and (randomized or not s.randomized_only))


def _matplotlib_sample(name: str) -> NDArray[np.float32]:
    """A matplotlib sample-data image as grey [0, 1]; an elevation model is hill-shaded (light
    from the north-west), which gives it the edges and texture a photograph has."""
    import matplotlib.cbook

    try:
        path = Path(matplotlib.cbook.get_sample_data(name, asfileobj=False))
    except (OSError, ValueError) as error:
        raise InputError(
            f'matplotlib sample data {name!r} not found: is matplotlib installed?'
        ) from error
    if path.suffix == '.npz':
        with np.load(path) as z:
            elevation = z['elevation'].astype(np.float64)
        gy, gx = np.gradient(elevation)
        shade = (-gx - gy) / np.sqrt(2.0)
        low, high = np.percentile(shade, [1, 99])
        return np.clip((shade - low) / max(high - low, 1e-9), 0.0, 1.0).astype(np.float32)
    import skimage.io

    image = np.asarray(skimage.io.imread(path)).astype(np.float32) / 255.0
    if image.ndim == 3:
        image = rgb_to_luma(image)
    return image


def _skimage_data_dir() -> Path:
    import skimage.data

    return Path(skimage.data.__file__).parent


@cache
def load_source(name: str) -> NDArray[np.float32]:
    """The image as grey (H, W) float32 in [0, 1] (Rec. 601 luma of RGB; alpha dropped).

    ``deadleaves:<seed>`` names a procedural image (data/procedural.py) instead of a file."""
    if is_procedural(name):
        image = dead_leaves(procedural_seed(name))
        image.setflags(write=False)
        return image
    if name.startswith(MATPLOTLIB_PREFIX):
        image = _matplotlib_sample(name[len(MATPLOTLIB_PREFIX) :])
        image.setflags(write=False)
        return image
    import skimage.io

    path = _skimage_data_dir() / name
    if not path.exists():
        raise InputError(f'source image {name!r} not found at {path}: is scikit-image installed?')
    image = np.asarray(skimage.io.imread(path)).astype(np.float32) / 255.0
    if image.ndim == 3:
        image = rgb_to_luma(image)
    image.setflags(write=False)
    return image
