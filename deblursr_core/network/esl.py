"""eSL-Net (Wang et al., "Event Enhanced High-Quality Image Recovery", ECCV 2020): the
event-enhanced sparse-coding baseline of the paper's Tables 1 and 3, written from that paper.

The model. eSL-Net takes EDI's relation between the blurry frame and the latent frame at time f,
B = L(f) * (1/T) integral of exp(E(f -> t)) dt, with E(f -> t) the events' log-intensity change
from f to t, and codes the latent frame sparsely over a learned convolutional dictionary:
L = D_x a. With the events' weighting written as a per-pixel map e(f) (the integral above,
learned), the observation is y = e(f) * D a + noise, and the sparse code minimizes
||y - e(f) * D a||^2 + lambda |a|_1. ISTA on it,

    a_{k+1} = shrink(a_k - S2(e(f)^2 * S1(a_k)) + W(e(f) * y)),

is unrolled for a fixed number of iterations with learned convolutions (LISTA): S1 the
dictionary D, S2 its adjoint, W the encoder D^T, all shared across iterations. The latent frame
is decoded from the final code by a convolution (D_x), after pixel-shuffle stages for
super-resolution: the code is computed at the input resolution and only the decoding runs at
the output resolution, which is how eSL-Net joins deblurring and super-resolution.

One pass of the unrolled network per output timestamp: ``predict`` encodes what does not
depend on time (the frame's projection y, the events' cumulative sums) once, ``render`` runs the
iterations for each timestamp. It has the same call as DeblurSRNet (``predict`` / ``render`` /
``forward``), so the trainer, the checkpoints, ``Deblurrer`` and ``deblursr evaluate`` take it
unchanged.

Details the paper leaves open, and what this implementation chooses:

* The event input for time f (eSL-Net stacks the exposure's event frames relative to the latent
  frame's time): the signed event count from f to each of the m + 1 bin edges of the event
  tensor, S(edge_j) - S(f), S the cumulative signed count, linear inside f's bin (exact at the
  edges with count voxels). It is in units of the threshold reference when the model is
  threshold-aware (``threshold_reference`` > 0: the event tensor it is given is scaled by
  c / reference, contrast.py), so the input is log-intensity change, correct on any sensor, as
  for the shipped models. These m + 1 channels become the weighting e(f) through two 1x1
  convolutions, each followed by a sigmoid (e(f) in (0, 1) per image channel).
* The shrinkage: a non-negative soft threshold relu(x - theta) with theta learned per code
  channel (LISTA's learned thresholds; the released network's ReLU is theta = 0).
* The frame's projection y: one 1x1 convolution of the blurry frame into the image channels.
* Sizes (``ModelConfig.esl_*``): the preset 'esl' is 16 image channels, 32 code channels and 8
  iterations, small enough for a CPU to train (the authors' network: 40, 128 and 25).
* Scales: the network is built for one pixel-shuffle factor U (``esl_upsample``, 1, 2 or 4;
  each stage a 3x3 convolution to 4x the code channels and a x2 pixel shuffle), and always has
  the decoder at the input resolution (scale 1, trained by the low-resolution loss). Scale 1
  decodes the code directly; any other scale decodes through the U stages and, where the asked
  scale differs from U, resizes bicubically (U = 1: a deblurred frame upsampled, as E-CIR's).
* The output is the decoded frame itself (no residual on the blurry frame, no integral
  normalization): eSL-Net reconstructs the latent frame from its code. ``Deblurrer``'s
  ``frame_noise`` (the normalization target's filter) has no effect on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from deblursr_core.errors import InputError
from deblursr_core.network.config import ModelConfig
from deblursr_core.network.model import NetworkBase, check_network_inputs

__all__ = ['ESLNet', 'SparseCodingInput', 'relative_event_sums']

_RENDER_CHUNK_VALUES = 1 << 25  # frames x pixels x code channels per pass at inference


@dataclass
class SparseCodingInput:
    """What ``ESLNet.render`` needs for any timestamps: the time-independent encodings."""

    blurry: torch.Tensor  # (B, 1, Ho, Wo): the blurry frame on the output grid (informative)
    projection: torch.Tensor  # (B, C, H, W): y, the blurry frame in the image channels
    edges: torch.Tensor  # (B, m + 1, H, W): cumulative signed event count at the bin edges
    signed: torch.Tensor  # (B, m, H, W): signed event count per bin
    scale: int  # the output scale
    detail: torch.Tensor | None = None  # as Representation's: no residual on the frame here


def relative_event_sums(
    edges: torch.Tensor, signed: torch.Tensor, tau: torch.Tensor
) -> torch.Tensor:
    """The signed event count from each time tau to each bin edge: (B, N, m + 1, H, W) from
    edges (B, m + 1, H, W), signed (B, m, H, W) and tau (B, N) in [-1, 1], the count at tau
    interpolated linearly inside its bin."""
    m = signed.shape[1]
    position = (tau.to(edges.dtype) + 1.0) * (0.5 * m)  # (B, N) in [0, m]
    index = position.floor().clamp(0, m - 1)
    fraction = (position - index).view(*tau.shape, 1, 1)
    index = index.long()
    batch = torch.arange(tau.shape[0], device=tau.device)[:, None]
    at_tau = edges[batch, index] + fraction * signed[batch, index]  # (B, N, H, W)
    return edges[:, None] - at_tau[:, :, None]


class ESLNet(NetworkBase):
    """eSL-Net for any input size; see the module docstring for the model and its choices."""

    def __init__(self, cfg: ModelConfig) -> None:
        if cfg.representation != 'esl':
            raise InputError(f"ESLNet needs representation='esl', got {cfg.representation!r}")
        super().__init__(cfg)
        channels, atoms = cfg.esl_channels, cfg.esl_atoms
        self.project = nn.Conv2d(1, channels, 1, bias=False)
        self.event_weight = nn.Sequential(
            nn.Conv2d(cfg.bins + 1, channels, 1),
            nn.Sigmoid(),
            nn.Conv2d(channels, channels, 1),
            nn.Sigmoid(),
        )
        self.encode = nn.Conv2d(channels, atoms, 3, padding=1, bias=False)  # W = D^T
        self.dictionary = nn.Conv2d(atoms, channels, 3, padding=1, bias=False)  # S1 = D
        self.adjoint = nn.Conv2d(channels, atoms, 3, padding=1, bias=False)  # S2 = D^T
        self.threshold = nn.Parameter(torch.zeros(atoms))
        stages = {1: 0, 2: 1, 4: 2}[cfg.esl_upsample]
        self.upsample = nn.ModuleList(
            nn.Sequential(nn.Conv2d(atoms, 4 * atoms, 3, padding=1), nn.PixelShuffle(2))
            for _ in range(stages)
        )
        self.decode = nn.Conv2d(atoms, 1, 3, padding=1)
        # A small step for the unrolled iteration: with S2 S1 near 0 the first iterations are
        # close to a = shrink(W(e y)), so a fresh network does not blow up through 8-25 shared
        # applications of the same operator.
        for conv in (self.dictionary, self.adjoint):
            nn.init.normal_(conv.weight, std=0.3 / (conv.in_channels * 9) ** 0.5)
        self.to(memory_format=torch.channels_last)

    def predict(
        self,
        blurry: torch.Tensor,
        voxel: torch.Tensor,
        scale: int = 1,
        keypoints: torch.Tensor | None = None,
    ) -> SparseCodingInput:
        """The time-independent part: the frame's projection and the events' cumulative sums."""
        check_network_inputs(self.cfg, blurry, voxel, scale)
        if keypoints is not None:
            raise InputError('eSL-Net takes no keypoints (they belong to the spiking model)')
        signed = voxel[:, 0::2] - voxel[:, 1::2]  # ON minus OFF per bin (B, m, H, W)
        edges = F.pad(signed.cumsum(1), (0, 0, 0, 0, 1, 0))  # (B, m + 1, H, W), 0 at t0
        with self._autocast(blurry.device):
            projection = self.project(blurry)
        return SparseCodingInput(
            blurry=self.output_frame(blurry, scale),
            projection=projection,
            edges=edges,
            signed=signed,
            scale=scale,
        )

    def render(self, rep: SparseCodingInput, tau: torch.Tensor) -> torch.Tensor:
        """Frames (B, N, H*scale, W*scale) at normalized times tau (B, N) or (N,); unclipped."""
        batch, _, h, w = rep.projection.shape
        if tau.dim() == 1:
            tau = tau.unsqueeze(0).expand(batch, -1)
        if tau.dim() != 2 or tau.shape[0] != batch:
            raise InputError(f'tau must be (N,) or (B={batch}, N), got shape {tuple(tau.shape)}')
        n = tau.shape[1]
        chunk = n
        if not torch.is_grad_enabled():  # inference: bound the memory of the code maps
            per_frame = batch * h * w * self.cfg.esl_atoms * rep.scale * rep.scale
            chunk = max(1, min(n, _RENDER_CHUNK_VALUES // max(per_frame, 1)))
        parts = [self._frames(rep, tau[:, i : i + chunk]) for i in range(0, n, chunk)]
        return parts[0] if len(parts) == 1 else torch.cat(parts, 1)

    def _frames(self, rep: SparseCodingInput, tau: torch.Tensor) -> torch.Tensor:
        batch, n = tau.shape
        h, w = rep.projection.shape[-2:]
        relative = relative_event_sums(rep.edges, rep.signed, tau)  # (B, N, m + 1, H, W)
        # channels_last: the small-channel 3x3 convolutions ran 1.4x faster so on one CPU thread
        relative = relative.flatten(0, 1).contiguous(memory_format=torch.channels_last)
        with self._autocast(rep.projection.device):
            weight = self.event_weight(relative)  # e(f): (B*N, C, H, W)
            y = rep.projection.repeat_interleave(n, 0)
            z = self.encode(weight * y)
            theta = self.threshold.view(1, -1, 1, 1)
            code = F.relu(z - theta)
            for _ in range(self.cfg.esl_iterations - 1):
                residual = self.adjoint(weight.square() * self.dictionary(code))
                code = F.relu(code - residual + z - theta)
            frames = self._decode(code, rep.scale, (h, w))
        return frames.to(rep.projection.dtype).view(batch, n, *frames.shape[-2:])

    def _decode(self, code: torch.Tensor, scale: int, hw: tuple[int, int]) -> torch.Tensor:
        if scale == 1:
            return self.decode(code)
        for stage in self.upsample:
            code = stage(code)
        frames = self.decode(code)
        out_hw = (hw[0] * scale, hw[1] * scale)
        if tuple(frames.shape[-2:]) != out_hw:
            frames = F.interpolate(frames, out_hw, mode='bicubic', align_corners=False)
        return frames

    def forward(
        self,
        blurry: torch.Tensor,
        voxel: torch.Tensor,
        tau: torch.Tensor,
        scale: int = 1,
        keypoints: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """blurry (B, 1, H, W) in [0, 1]; voxel (B, 2m, H, W) counts (scaled by c / reference
        for a threshold-aware model); tau (B, N) or (N,) in [-1, 1].
        Returns (B, N, H*scale, W*scale), NOT clipped."""
        return self.render(self.predict(blurry, voxel, scale, keypoints), tau)
