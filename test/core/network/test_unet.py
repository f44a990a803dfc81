"""The UNet's inference path for resize upsampling (four phase kernels on the coarse grid)
against the training path (nearest upsampling, then the 3x3 conv)."""

from __future__ import annotations

import pytest
import torch

from deblursr_core.network import unet
from deblursr_core.network.unet import UNet


def _unet() -> UNet:
    torch.manual_seed(0)
    net = UNet(5, 8, widths=(8, 16, 32), kernel=3, res_blocks=1, up='resize', decoder_out=8)
    return net.eval()


# channels-last batch 1: the compiled interleave (layout_cpu); otherwise torch's copies
@pytest.mark.parametrize(('channels_last', 'batch'), [(True, 1), (False, 1), (True, 2)])
@pytest.mark.parametrize('size', [(24, 40), (19, 33)])  # a multiple of 8, and padded inside
def test_the_phase_kernels_give_what_upsampling_then_the_conv_gives(
    channels_last, batch, size
) -> None:
    net = _unet()
    x = torch.randn(batch, 5, *size)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        phased = net(x)
    with torch.enable_grad():  # the training path
        plain = net(x).detach()
    assert phased.shape == plain.shape == (batch, 8, *size)
    torch.testing.assert_close(phased, plain, rtol=1e-5, atol=1e-5)


def test_the_phase_kernels_follow_new_weights() -> None:
    net = _unet()
    x = torch.randn(1, 5, 16, 16)
    with torch.no_grad():
        net(x)  # the phase kernels made from the first weights
        for up in net.decoder:
            up.conv.weight.mul_(-2.0)  # in place: the same storage, a new version
        phased = net(x)
        net.load_state_dict({k: v.clone() for k, v in net.state_dict().items()})  # copied in
        reloaded = net(x)
    with torch.enable_grad():
        plain = net(x).detach()
    torch.testing.assert_close(phased, plain, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(reloaded, plain, rtol=1e-5, atol=1e-5)


def test_a_transposed_upsampling_and_training_keep_their_own_path() -> None:
    net = UNet(5, 8, widths=(8, 16), kernel=3, res_blocks=1, up='transpose', decoder_out=8)
    x = torch.randn(2, 5, 16, 16, requires_grad=True)
    net(x).sum().backward()  # the training path has gradients
    assert x.grad is not None and all(up._phases is None for up in net.decoder)


def test_the_phase_kernels_under_bfloat16_autocast_take_torchs_copies() -> None:
    # autocast gives the convs bfloat16 outputs: the compiled interleave (float32) steps aside
    net = _unet()
    x = torch.randn(1, 5, 24, 40).contiguous(memory_format=torch.channels_last)
    with torch.no_grad(), torch.autocast('cpu', dtype=torch.bfloat16):
        phased = net(x).float()
    with torch.enable_grad(), torch.autocast('cpu', dtype=torch.bfloat16):
        plain = net(x).detach().float()
    torch.testing.assert_close(phased, plain, rtol=0.05, atol=0.05)


@pytest.mark.parametrize('channels_last', [True, False])
@pytest.mark.parametrize('transposed', [True, False])
def test_the_fused_conv_relu_is_the_conv_then_the_relu(channels_last: bool, transposed) -> None:
    torch.manual_seed(1)
    conv = (
        torch.nn.ConvTranspose2d(6, 4, 3, stride=2, padding=1, output_padding=1)
        if transposed
        else torch.nn.Conv2d(6, 4, 3, stride=2, padding=1)
    ).eval()
    x = torch.randn(1, 6, 15, 22)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        fused = unet.conv_relu(conv, x)
        plain = torch.relu(conv(x))
    assert unet._FUSED  # the CPU build has oneDNN: the fused op is what ran
    assert fused.shape == plain.shape and bool((fused >= 0).all())
    torch.testing.assert_close(fused, plain, rtol=1e-6, atol=1e-6)
    with torch.enable_grad():  # training: torch's ops, with gradients
        assert unet.conv_relu(conv, x).requires_grad


def test_a_transposed_unet_at_inference_gives_its_training_paths_output() -> None:
    torch.manual_seed(2)
    net = UNet(5, 8, widths=(8, 16, 32), kernel=3, res_blocks=1, up='transpose', decoder_out=8)
    x = torch.randn(1, 5, 19, 33).contiguous(memory_format=torch.channels_last)
    net.eval()
    with torch.no_grad():
        fused = net(x)
    with torch.enable_grad():
        plain = net(x).detach()
    torch.testing.assert_close(fused, plain, rtol=1e-5, atol=1e-5)
