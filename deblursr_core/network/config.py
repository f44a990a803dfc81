"""ModelConfig: every size and switch of the DeblurSR network, with presets.

The same dictionary feeds the checkpoint (``to_dict``/``from_dict``), the training CLI and the ROS
parameters; unknown keys are an error.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from deblursr_core.errors import ConfigError

__all__ = ['PRESETS', 'ModelConfig']

_CHOICES = {
    'representation': ('spike', 'poly', 'esl'),
    'voxel_mode': ('count', 'bilinear'),
    'unet_norm': ('batch', 'none'),
    'unet_up': ('transpose', 'resize'),
    'keypoints': ('auto', 'heuristic'),
    'normalization': ('exact', 'discrete', 'none'),
    'head_grid': ('output', 'subpixel'),
}
# Switches that were measured and lost, and are gone: the one value every checkpoint that still
# loads has. A config that sets another value names the design it asked for.
_RETIRED: dict[str, Any] = {
    'event_transform': 'log1p',  # 'none' fed raw counts (hot pixels dominate the input)
    'integral_thresholds': (),  # EDI latent frames as extra input channels: -0.04 dB on `fast`
    'coords': 'local',  # 'global' image positions: the coordinate embedding is size-agnostic
}


@dataclass(frozen=True)
class ModelConfig:
    """Sizes and switches of DeblurSRNet; defaults are the paper's model (with our corrections)."""

    representation: str = 'spike'  # 'spike' (DeblurSR), 'poly' (E-CIR-style polynomial head) or
    #                                'esl' (the eSL-Net baseline, network/esl.py: no backbone or head)
    n_segments: int = 10  # n: linear segments per pixel (spike)
    kernel_size: int = 3  # k: k x k spatial kernel per pixel and time (KS); 1 = the ablation
    poly_degree: int = 10  # degree of the polynomial head (poly)
    bins: int = 13  # m: event time bins; the network sees 2m event channels
    voxel_mode: str = 'count'  # 'count' (the paper's) or 'bilinear' in time
    feature_dim: int = 256  # d: per-pixel embedding size
    unet_widths: tuple[int, ...] = (64, 128, 256, 512)  # encoder widths, one stride-2 level each
    unet_kernel: int = 5  # encoder/decoder convolution size (the authors' 5x5)
    unet_res_blocks: int = 2  # residual blocks in the bottleneck
    unet_norm: str = 'batch'  # BatchNorm in the bottleneck blocks, or none
    unet_up: str = 'transpose'  # decoder upsampling: transposed conv or resize + conv
    decoder_out: int = 32  # channels of the last decoder level, before the 1x1 to d
    head_depth: int = 5  # residual blocks of the per-pixel MLP
    keypoints: str = 'auto'  # 'auto' (AK, predicted widths) or 'heuristic' (from event times)
    normalization: str = 'exact'  # IN: 'exact' analytic integral, 'discrete' (authors'), 'none'
    keypoint_softness: float = 0.05  # training only: keypoints also get the gradient of a soft
    #                                  segment assignment this wide in tau (frames stay hard);
    #                                  0 = the authors' (keypoints learn through c alone)
    backbone_scale: int = 1  # the backbone runs on a grid this many times coarser than the input
    head_grid: str = 'output'  # 'output': features upsampled, head per output pixel (the paper's
    #                            super-resolution); 'subpixel': head on the backbone grid, each
    #                            pixel predicting its s x s input pixels from its features and
    #                            their full-resolution input (network/subpixel.py; for real time)
    head_hidden: int = 0  # hidden width of the 'subpixel' head (0: feature_dim)
    sr_scale: int = 1  # > 1 ('subpixel' head only): a super-resolution model for this one scale.
    #                    Each backbone pixel also predicts a residual for every parameter of its
    #                    (backbone_scale x sr_scale)^2 output pixels, added to the input grid's
    #                    parameters interpolated there, and a residual on the bicubic blurry
    #                    frame (the normalization target), which bicubic interpolation of the
    #                    frame does not restore (network/subpixel.py)
    input_skip: bool = False  # add a 1x1 projection of the full-resolution input (blurry frame +
    #                           event channels) to the upsampled features before the head: with a
    #                           coarse backbone, per-pixel parameters still see pixel-exact events
    esl_channels: int = 40  # eSL-Net: image-domain channels (the dictionary's atoms' space)
    esl_atoms: int = 128  # eSL-Net: sparse-code channels
    esl_iterations: int = 25  # eSL-Net: unrolled shrinkage iterations (weights shared)
    esl_upsample: int = 1  # eSL-Net: the pixel-shuffle factor it is built for (1, 2 or 4)
    threshold_reference: float = 0.0  # > 0: the network sees each polarity's counts times
    #                    c / threshold_reference, c the sensor's (ON, OFF) contrast threshold
    #                    (contrast.py): log-intensity change, correct on any sensor; 0 = raw
    #                    counts (the paper's: right for one sensor only)

    def __post_init__(self) -> None:
        for name, choices in _CHOICES.items():
            value = getattr(self, name)
            if value not in choices:
                raise ConfigError(f'{name} must be one of {choices}, got {value!r}')
        positive = (
            'n_segments',
            'poly_degree',
            'bins',
            'feature_dim',
            'decoder_out',
            'esl_channels',
            'esl_atoms',
            'esl_iterations',
        )
        for name in (*positive, 'backbone_scale', 'unet_kernel', 'kernel_size', 'sr_scale'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ConfigError(f'{name} must be a positive integer, got {value!r}')
        for name in ('kernel_size', 'unet_kernel'):
            if getattr(self, name) % 2 != 1:
                raise ConfigError(f'{name} must be odd, got {getattr(self, name)}')
        for name in ('unet_res_blocks', 'head_depth'):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 0:
                raise ConfigError(f'{name} must be a non-negative integer, got {value!r}')
        softness = self.keypoint_softness
        if isinstance(softness, bool) or not isinstance(softness, (int, float)) or softness < 0:
            raise ConfigError(f'keypoint_softness must be a number >= 0, got {softness!r}')
        object.__setattr__(self, 'keypoint_softness', float(softness))
        reference = self.threshold_reference
        if (
            isinstance(reference, bool)
            or not isinstance(reference, (int, float))
            or not (reference == 0 or 0 < reference < 5)
        ):
            raise ConfigError(
                f'threshold_reference must be 0 (raw counts) or a contrast threshold in (0, 5), '
                f'got {reference!r}'
            )
        object.__setattr__(self, 'threshold_reference', float(reference))
        widths = tuple(self.unet_widths)
        if not widths or any(not isinstance(w, int) or w < 1 for w in widths):
            raise ConfigError(f'unet_widths must be positive integers, got {self.unet_widths!r}')
        object.__setattr__(self, 'unet_widths', widths)
        if not isinstance(self.input_skip, bool):
            raise ConfigError(f'input_skip must be true or false, got {self.input_skip!r}')
        if (
            isinstance(self.head_hidden, bool)
            or not isinstance(self.head_hidden, int)
            or (self.head_hidden < 0)
        ):
            raise ConfigError(f'head_hidden must be an integer >= 0, got {self.head_hidden!r}')
        if self.input_skip and self.head_grid != 'output':
            raise ConfigError(
                "input_skip=True needs head_grid='output' (the head per output pixel)"
            )
        if self.sr_scale > 1 and self.head_grid != 'subpixel':
            raise ConfigError(
                f"sr_scale={self.sr_scale} needs head_grid='subpixel' (the 'output' head "
                'super-resolves through its coordinate embedding at any scale)'
            )
        if self.representation != 'spike' and self.keypoints != 'auto':
            raise ConfigError("keypoints='heuristic' only applies to representation='spike'")
        if self.esl_upsample not in (1, 2, 4) or isinstance(self.esl_upsample, bool):
            raise ConfigError(f'esl_upsample must be 1, 2 or 4, got {self.esl_upsample!r}')

    @property
    def event_channels(self) -> int:
        """2m: positive and negative counts per time bin."""
        return 2 * self.bins

    @property
    def input_channels(self) -> int:
        """The blurry frame and the 2m event channels."""
        return 1 + self.event_channels

    @property
    def unet_levels(self) -> int:
        return len(self.unet_widths)

    def to_dict(self) -> dict[str, Any]:
        """Plain types only (tuples become lists): safe for torch.load(weights_only=True)."""
        out = dataclasses.asdict(self)
        out['unet_widths'] = list(self.unet_widths)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ModelConfig:
        """The config of a dict (a checkpoint's). A retired switch at its one remaining value is
        dropped (older checkpoints record it); at any other value it is an error."""
        values = dict(data)
        for key, kept in _RETIRED.items():
            if key not in values:
                continue
            value = values.pop(key)
            if (tuple(value) if isinstance(value, list) else value) != kept:
                raise ConfigError(
                    f'ModelConfig.{key}={value!r} is a design this version no longer has (it '
                    f'was measured and lost); only {kept!r} loads: retrain without it'
                )
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(
                f'unknown ModelConfig keys {unknown}: the checkpoint or file was written by '
                f'another version; known keys are {sorted(known)}'
            )
        if 'unet_widths' in values:
            values['unet_widths'] = tuple(values['unet_widths'])
        return cls(**values)

    def replace(self, **changes: Any) -> ModelConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def preset(cls, name: str, **changes: Any) -> ModelConfig:
        """'paper' (the paper's sizes, ~20 M parameters), 'base' (the shipped default, 3.3 M),
        'mid' (0.53 M), 'fast' (the shipped real-time model, 0.15 M), 'esl' (the eSL-Net
        baseline, small enough to train on a CPU)."""
        if name not in PRESETS:
            raise ConfigError(f'unknown preset {name!r}: choose one of {sorted(PRESETS)}')
        return cls(**{**PRESETS[name], **changes})


PRESETS: dict[str, dict[str, Any]] = {
    # Section 4 of the paper / the authors' code: d = 256, n = 10, k = 3, m = 13.
    'paper': {},
    # The shipped default (deblursr_core/models/default.pt): the full representation (n = 10,
    # k = 3) on a 4x narrower backbone, 3.3 M parameters, with bilinear voxels (docs/RESULTS.md).
    'base': {
        'voxel_mode': 'bilinear',
        'feature_dim': 64,
        'unet_widths': (32, 64, 128, 256),
        'unet_kernel': 3,
        'decoder_out': 32,
        'head_depth': 3,
    },
    # The paper's representation (n = 10, k = 3) with a full-resolution head on a narrow
    # full-resolution backbone; 0.53 M parameters (the previous shipped default, count voxels).
    'mid': {
        'feature_dim': 32,
        'unet_widths': (32, 64, 128),
        'unet_kernel': 3,
        'unet_res_blocks': 1,
        'unet_up': 'resize',
        'decoder_out': 16,
        'head_depth': 2,
    },
    # Real time on a CPU: the backbone on a 2x coarser grid and the sub-pixel head on that grid,
    # each backbone pixel predicting its 2 x 2 output pixels from its features and their
    # full-resolution input (network/subpixel.py): pixel-exact events, no full-resolution
    # feature map. (Parameters predicted on the coarse grid and upsampled cost 0.9 dB on the test
    # split: docs/RESULTS.md.) Bilinear voxels: each event split between its two nearest time bins
    # keeps its sub-bin timing (+0.21 dB at 3000 steps, +0.25 dB fine-tuned; docs/RESULTS.md).
    'fast': {
        'voxel_mode': 'bilinear',
        'n_segments': 6,
        'kernel_size': 1,  # a 3x3 kernel costs 9x the full-resolution parameter traffic
        'feature_dim': 24,
        'unet_widths': (16, 32, 64),
        'unet_kernel': 3,
        'unet_res_blocks': 1,
        'unet_up': 'resize',
        'decoder_out': 16,
        'head_depth': 1,
        'backbone_scale': 2,
        'head_grid': 'subpixel',
        'head_hidden': 48,
    },
    # The eSL-Net baseline (network/esl.py) at CPU size: 16 image channels, 32 code channels, 8
    # unrolled iterations (the released network: 40, 128, 25). Count voxels: its event input is
    # the signed event count from each output time to each bin edge, exact at the edges.
    # Threshold-aware from the start (contrast.py): trained on the 0.27 splits, told c elsewhere.
    'esl': {
        'representation': 'esl',
        'bins': 16,
        'esl_channels': 16,
        'esl_atoms': 32,
        'esl_iterations': 8,
        'threshold_reference': 0.27,
    },
}
