from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from deblursr_core.errors import InputError
from deblursr_core.events import make_events
from deblursr_core.spiking import (
    blurry_neighbourhood,
    heuristic_keypoints,
    keypoints_from_logits,
    render_spikes,
    render_spikes_reference,
    segment_coefficients,
    segment_index,
)


def _random_params(b=2, n=5, k=3, h=6, w=7, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(b, n, h, w, generator=g, dtype=dtype) * 1.5
    slopes = torch.randn(b, n, k * k, h, w, generator=g, dtype=dtype) * 0.3
    intercepts = torch.randn(b, n, k * k, h, w, generator=g, dtype=dtype) * 0.3
    blurry = torch.rand(b, 1, h, w, generator=g, dtype=dtype)
    return logits, slopes, intercepts, blurry


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-30, 30), min_size=1, max_size=12))
def test_keypoints_are_monotone_and_span_the_exposure_exactly(logits: list[float]) -> None:
    x = torch.tensor(logits, dtype=torch.float32).view(1, -1, 1, 1)
    kp = keypoints_from_logits(x)[0, :, 0, 0]
    assert kp.shape[0] == len(logits) + 1
    assert kp[0].item() == -1.0 and kp[-1].item() == 1.0
    assert torch.all(kp[1:] >= kp[:-1])


def test_equal_logits_give_equal_segments() -> None:
    kp = keypoints_from_logits(torch.zeros(1, 4, 1, 1))[0, :, 0, 0]
    torch.testing.assert_close(kp, torch.tensor([-1.0, -0.5, 0.0, 0.5, 1.0]))


@pytest.mark.parametrize('k', [1, 3])
def test_rendered_mean_over_the_exposure_equals_the_blurry_frame(k: int) -> None:
    logits, slopes, intercepts, blurry = _random_params(k=k)
    kp = keypoints_from_logits(logits)
    samples = 20000  # midpoint rule over thousands of timestamps
    tau = -1.0 + (torch.arange(samples, dtype=torch.float64) + 0.5) * (2.0 / samples)
    video = render_spikes(kp, slopes, intercepts, blurry, tau)
    # The error of the midpoint rule is at most one jump x one step per discontinuity.
    torch.testing.assert_close(video.mean(1, keepdim=True), blurry, atol=5e-4, rtol=0)


def test_exact_normalization_does_not_depend_on_which_timestamps_are_rendered() -> None:
    logits, slopes, intercepts, blurry = _random_params()
    kp = keypoints_from_logits(logits)
    tau = torch.linspace(-1, 1, 9, dtype=torch.float64)
    together = render_spikes(kp, slopes, intercepts, blurry, tau)
    alone = torch.cat([render_spikes(kp, slopes, intercepts, blurry, t[None]) for t in tau], 1)
    torch.testing.assert_close(together, alone)
    discrete = render_spikes(kp, slopes, intercepts, blurry, tau, 'discrete')
    torch.testing.assert_close(discrete.mean(1, keepdim=True), blurry)  # the authors' variant
    first_half = render_spikes(kp, slopes, intercepts, blurry, tau[:4], 'discrete')
    assert not torch.allclose(first_half, discrete[:, :4])  # ...depends on the rendered set


def test_fast_renderer_equals_the_reference_including_both_ends_and_keypoint_times() -> None:
    logits, slopes, intercepts, blurry = _random_params(b=2, n=6, k=3)
    kp = keypoints_from_logits(logits)
    tau = torch.cat(
        [
            torch.tensor([-1.0, 1.0], dtype=torch.float64),
            torch.rand(20, dtype=torch.float64) * 2 - 1,
            kp[0, 2:4, 1, 1],  # exactly on a keypoint of one pixel: it opens the next segment
        ]
    )
    for normalization in ('exact', 'discrete', 'none'):
        fast = render_spikes(kp, slopes, intercepts, blurry, tau, normalization)
        reference = render_spikes_reference(kp, slopes, intercepts, blurry, tau, normalization)
        torch.testing.assert_close(fast, reference, atol=1e-12, rtol=0)


def test_the_exposure_end_belongs_to_the_last_segment() -> None:
    kp = keypoints_from_logits(torch.zeros(1, 3, 1, 1))
    index = segment_index(kp, torch.tensor([-1.0, -0.3, 0.999, 1.0]))
    assert index[0, :, 0, 0].tolist() == [0, 1, 2, 2]
    slopes = torch.tensor([0.0, 0.0, 2.0]).view(1, 3, 1, 1, 1)
    intercepts = torch.tensor([1.0, 1.0, 1.0]).view(1, 3, 1, 1, 1)
    blurry = torch.ones(1, 1, 1, 1)
    end = render_spikes(kp, slopes, intercepts, blurry, torch.tensor([1.0]), 'none')
    assert end.item() == pytest.approx(3.0)  # 2 * (+1) + 1 on the last segment, not c alone


def test_a_step_edge_is_represented_exactly_by_a_gap() -> None:
    # A pixel at 0.2 until tau = 0.25, then 0.9: two segments, keypoint at the edge time.
    edge, before, after = 0.25, 0.2, 0.9
    fraction = (edge + 1.0) / 2.0
    logits = torch.log(torch.tensor([fraction, 1.0 - fraction], dtype=torch.float64))
    kp = keypoints_from_logits(logits.view(1, 2, 1, 1))
    assert kp[0, 1, 0, 0].item() == pytest.approx(edge, abs=1e-12)
    blurry = torch.full(
        (1, 1, 1, 1), fraction * before + (1 - fraction) * after, dtype=torch.float64
    )
    slopes = torch.zeros(1, 2, 1, 1, 1, dtype=torch.float64)
    intercepts = torch.tensor([before, after], dtype=torch.float64).view(1, 2, 1, 1, 1) / blurry
    tau = torch.linspace(-1, 1, 4001, dtype=torch.float64)
    video = render_spikes(kp, slopes, intercepts, blurry, tau)[0, :, 0, 0]
    levels = torch.tensor([before, after], dtype=torch.float64)
    expected = levels[(tau >= kp[0, 1, 0, 0]).long()]
    torch.testing.assert_close(video, expected, atol=1e-12, rtol=0)


def test_identity_kernel_and_zero_slopes_render_the_blurry_frame_at_every_time() -> None:
    _, _, _, blurry = _random_params(b=1, h=5, w=4)
    n, k = 4, 3
    slopes = torch.zeros(1, n, k * k, 5, 4, dtype=torch.float64)
    intercepts = torch.zeros_like(slopes)
    intercepts[:, :, k * k // 2] = 1.0
    kp = keypoints_from_logits(torch.randn(1, n, 5, 4, dtype=torch.float64))
    video = render_spikes(kp, slopes, intercepts, blurry, torch.linspace(-1, 1, 7))
    torch.testing.assert_close(video, blurry.expand(-1, 7, -1, -1))


def test_kernel_taps_read_the_replicate_padded_neighbourhood_in_row_major_order() -> None:
    blurry = torch.arange(12.0).view(1, 1, 3, 4)
    taps = blurry_neighbourhood(blurry, 3)
    assert taps.shape == (1, 9, 3, 4)
    torch.testing.assert_close(taps[:, 4:5], blurry)  # the centre tap
    assert taps[0, 5, 1, 1].item() == blurry[0, 0, 1, 2].item()  # right neighbour
    assert taps[0, 0, 0, 0].item() == blurry[0, 0, 0, 0].item()  # replicate at the corner
    with pytest.raises(InputError, match='kernel_size must be odd, got 2'):
        blurry_neighbourhood(blurry, 2)


def test_gradients_reach_every_spiking_parameter() -> None:
    logits, slopes, intercepts, blurry = _random_params(b=1, n=3, k=3, h=2, w=3)
    tau = torch.tensor([-1.0, -0.37, 0.11, 0.52, 1.0], dtype=torch.float64)

    def render(lg, sl, ic):
        return render_spikes(keypoints_from_logits(lg), sl, ic, blurry, tau)

    inputs = tuple(x.clone().requires_grad_() for x in (logits, slopes, intercepts))
    assert torch.autograd.gradcheck(render, inputs)
    render(*inputs).square().sum().backward()
    for x in inputs:
        assert torch.all(x.grad != 0), 'every parameter gets a gradient'


def test_training_and_inference_contract_the_taps_alike_and_match_the_reference_gradient() -> None:
    # segment_coefficients has two forms: a tap loop when no gradient is wanted, one product and
    # sum when one is (the loop's slices cost a zero-filled full gradient each). Both must give
    # the same coefficients, and the gradient of the whole render the reference loop's.
    logits, slopes, intercepts, blurry = _random_params(b=2, n=4, k=3, h=5, w=6)
    neighbourhood = blurry_neighbourhood(blurry, 3)
    with torch.no_grad():
        loop = segment_coefficients(slopes, intercepts, neighbourhood)
    grad_slopes = slopes.clone().requires_grad_()
    product = segment_coefficients(grad_slopes, intercepts, neighbourhood)
    for a, b in zip(loop, product, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    tau = torch.linspace(-1.0, 1.0, 9, dtype=torch.float64)
    grads = []
    for renderer in (render_spikes, render_spikes_reference):
        inputs = tuple(x.clone().requires_grad_() for x in (logits, slopes, intercepts))
        video = renderer(keypoints_from_logits(inputs[0]), inputs[1], inputs[2], blurry, tau)
        (video * torch.linspace(0.5, 2.0, 9, dtype=torch.float64)[:, None, None]).sum().backward()
        grads.append([x.grad for x in inputs])
    for fast, reference in zip(*grads, strict=True):
        torch.testing.assert_close(fast, reference, rtol=1e-10, atol=1e-12)


def test_heuristic_keypoints_snap_to_the_nearest_event_in_each_window() -> None:
    t0, t1, n = 0, 1000, 4  # pivots at tau -1, -0.5, 0, 0.5, 1 = t 0, 250, 500, 750, 1000
    events = make_events([240, 300, 480, 505, 990], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0], [1] * 5)
    kp = heuristic_keypoints(events, t0, t1, 1, 2, n)
    assert kp.shape == (5, 1, 2) and kp.dtype == np.float32
    np.testing.assert_allclose(kp[:, 0, 0], [-1.0, -0.52, 0.01, 0.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(kp[:, 0, 1], [-1.0, -0.5, 0.0, 0.5, 1.0])  # no events: pivots


def test_heuristic_keypoints_are_monotone_on_random_events() -> None:
    rng = np.random.default_rng(1)
    events = make_events(
        rng.integers(0, 10_000, 3000),
        rng.integers(0, 8, 3000),
        rng.integers(0, 6, 3000),
        rng.choice([-1, 1], 3000),
    )
    kp = heuristic_keypoints(events, 0, 10_000, 6, 8, 10)
    assert np.all(np.diff(kp, axis=0) >= 0)
    assert np.all(kp[0] == -1) and np.all(kp[-1] == 1)


def test_soft_keypoint_gradient_keeps_the_hard_frames_and_moves_keypoints_toward_an_edge() -> None:
    # A pixel with an edge at tau = 0.3 (0.2 -> 0.9), modelled with 2 segments whose keypoint
    # starts at 0: only a soft assignment tells the keypoint which way to move.
    logits = torch.zeros(1, 2, 1, 1, dtype=torch.float64, requires_grad=True)
    slopes = torch.zeros(1, 2, 1, 1, 1, dtype=torch.float64)
    intercepts = torch.tensor([0.2, 0.9], dtype=torch.float64).view(1, 2, 1, 1, 1)
    blurry = torch.ones(1, 1, 1, 1, dtype=torch.float64)
    tau = torch.linspace(-1, 1, 41, dtype=torch.float64)
    levels = torch.tensor([0.2, 0.9], dtype=torch.float64)
    target = levels[(tau >= 0.3).long()].view(1, -1, 1, 1)
    kp = keypoints_from_logits(logits)
    hard = render_spikes(kp, slopes, intercepts, blurry, tau, 'none')
    soft = render_spikes(kp, slopes, intercepts, blurry, tau, 'none', keypoint_softness=0.05)
    torch.testing.assert_close(soft, hard, atol=0, rtol=0)
    (soft - target).abs().mean().backward()
    # Growing the first segment (logit 0 up) moves the keypoint toward the edge at 0.3.
    assert logits.grad[0, 0, 0, 0] < 0 < logits.grad[0, 1, 0, 0]
