"""Spikes versus polynomials on the same backbone and budget (the paper's comparison, in small):
scenes whose pixels jump at event times, the paper's L1 loss, the same optimizer and steps."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from core_scenes import translating_scene

from deblursr_core.events import normalized_time
from deblursr_core.metrics import psnr
from deblursr_core.network import DeblurSRNet, ModelConfig
from deblursr_core.voxel import voxelize_events


def _samples(seeds: range) -> list[tuple[torch.Tensor, ...]]:
    out = []
    for seed in seeds:
        scene = translating_scene(c=0.25, seed=seed, shifts=10)
        ts = np.linspace(*scene.exposure, 14).astype(np.int64)
        out.append(
            (
                torch.from_numpy(scene.blurry)[None, None],
                torch.from_numpy(voxelize_events(scene.events, *scene.exposure, 40, 48))[None],
                torch.from_numpy(normalized_time(ts, *scene.exposure)).float(),
                torch.from_numpy(np.stack([scene.sharp(int(t)) for t in ts])).float()[None],
            )
        )
    return out


def _fit_psnr(cfg: ModelConfig, train, test, steps: int) -> float:
    torch.manual_seed(0)
    net = DeblurSRNet(cfg)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    for step in range(steps):
        blurry, voxel, tau, sharp = train[step % len(train)]
        loss = (net(blurry, voxel, tau) - sharp).abs().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    net.eval()
    scores = []
    with torch.no_grad():
        for blurry, voxel, tau, sharp in test:
            video = net(blurry, voxel, tau).clamp(0, 1)[0].numpy()
            scores += [psnr(g, p) for g, p in zip(sharp[0].numpy(), video, strict=True)]
    return float(np.mean(scores))


@pytest.mark.slow
def test_spikes_fit_jumps_better_than_polynomials_and_soft_keypoints_help() -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train, test = _samples(range(3)), _samples(range(3, 5))
        base = ModelConfig.preset('base')
        spikes = _fit_psnr(base, train, test, 200)
        hard_keypoints = _fit_psnr(base.replace(keypoint_softness=0.0), train, test, 200)
        polynomials = _fit_psnr(base.replace(representation='poly'), train, test, 200)
    finally:
        torch.set_num_threads(threads)
    assert spikes > polynomials + 1.0, (spikes, polynomials)
    assert spikes > hard_keypoints, (spikes, hard_keypoints)
