"""Pixel-last matrix products for the per-pixel heads: a 1x1 convolution is one GEMM over
(pixels, channels), with the bias, the ReLU or a residual add fused into it where the CPU build
has oneDNN's fused linear (inference only; the same numbers as the plain ops, which training and
CUDA use).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ['linear_last', 'matmul_last', 'mkldnn_has']


def mkldnn_has(*ops: str) -> bool:
    """Whether this torch build has oneDNN and its fused inference ops ``ops``
    (``torch.ops.mkldnn``)."""
    try:
        mkldnn = torch.ops.mkldnn
        return torch.backends.mkldnn.is_available() and all(hasattr(mkldnn, op) for op in ops)
    except (AttributeError, RuntimeError):
        return False


_FUSED = mkldnn_has('_linear_pointwise')


def linear_last(
    x_last: torch.Tensor,
    layer: nn.Conv2d | nn.Linear,
    relu: bool = False,
    add: torch.Tensor | None = None,
) -> torch.Tensor:
    """``layer`` (a 1x1 conv or a linear layer) on a pixel-last (..., C_in) tensor: (..., C_out).

    ``add`` (same shape as the output) is added before the optional ReLU: out = relu(Wx + b + add).
    """
    return matmul_last(x_last, layer.weight.flatten(1), layer.bias, relu, add)


def matmul_last(
    x_last: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None = None,
    relu: bool = False,
    add: torch.Tensor | None = None,
    in_place: bool = False,
) -> torch.Tensor:
    """relu?(x_last @ weight.T + bias + add) for a (C_out, C_in) weight; see ``linear_last``.

    ``in_place`` (with ``add`` and no ``bias``): at inference on a CPU the product is added into
    ``add`` itself, which is returned (one GEMM that reads and writes it, without the fused
    binary op's separate output: 0.17 against 0.6 ms for a K = 4 product over 22 k pixels);
    elsewhere a new tensor, as without it."""
    fused = (
        _FUSED
        and x_last.device.type == 'cpu'
        and x_last.dtype == torch.float32
        and (add is None or add.dtype == torch.float32)
        and not torch.is_autocast_enabled('cpu')  # the fused op knows no autocast: F.linear does
        and not (torch.is_grad_enabled() and (weight.requires_grad or x_last.requires_grad))
    )
    if (
        fused
        and in_place
        and add is not None
        and bias is None
        and add.is_contiguous()
        and add.dtype == torch.float32
    ):
        flat = add.view(-1, add.shape[-1])
        flat.addmm_(x_last.reshape(-1, x_last.shape[-1]), weight.t())
        return add.relu_() if relu else add
    if fused:
        if bias is None:
            bias = torch.zeros(weight.shape[0], dtype=weight.dtype, device=weight.device)
        flat = x_last.reshape(-1, x_last.shape[-1])
        if add is None:
            attr = 'relu' if relu else 'none'
            out = torch.ops.mkldnn._linear_pointwise(flat, weight, bias, attr, [], '')
        else:
            other = add.reshape(-1, add.shape[-1])
            out = torch.ops.mkldnn._linear_pointwise.binary(flat, other, weight, bias, 'add')
            if relu:
                out = out.relu_()
        return out.view(*x_last.shape[:-1], out.shape[-1])
    out = F.linear(x_last, weight, bias)
    if add is not None:
        out = out + add
    return out.relu_() if relu else out
