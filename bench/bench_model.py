"""Model benchmark: parameters and milliseconds per frame for each preset and resolution.

    tools/run.sh .venv/bin/python bench/bench_model.py [--device cuda] [--threads 2]

Prints a table (preset x resolution: params, backbone+head ms, render ms for N=14 and N=120, the
full ``Deblurrer.deblur`` call with 14 frames, median and min) and the reference-renderer
comparison, and writes bench/results/model.json. Timings are medians over ``--repeats`` runs after
a warm-up (the paper preset: 2 runs on a CPU); the load average is recorded next to them, since
on a shared machine the median mostly measures the other jobs.
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import json
import os
import platform
import re
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from deblursr_core import render_cpu
from deblursr_core.deblurrer import Deblurrer
from deblursr_core.events import make_events
from deblursr_core.network import DeblurSRNet, ModelConfig
from deblursr_core.spiking import keypoints_from_logits, render_spikes, render_spikes_reference
from deblursr_core.voxel import voxelize_events

RESOLUTIONS = ((180, 240), (260, 346))
COLUMNS = (
    f'{"preset":>22} {"size":>8} {"params":>11} {"net ms":>8} {"render14":>9} {"render120":>10} '
    f'{"deblur14":>9} {"min":>7} {"fused":>6} {"fused-path":>10} {"torch-path":>10}'
)
T0, T1 = 0, 40_000_000  # a 40 ms exposure


def _sync(device: torch.device) -> None:
    if device.type == 'cuda':
        torch.cuda.synchronize()


def _times_ms(fn, repeats: int, device: torch.device) -> list[float]:
    fn()  # warm-up
    _sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - start) * 1e3)
    return times


def _median_ms(fn, repeats: int, device: torch.device) -> float:
    return statistics.median(_times_ms(fn, repeats, device))


def _scene(h: int, w: int, n_events: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    blurry = rng.random((h, w), dtype=np.float32)
    events = make_events(
        rng.integers(T0, T1 + 1, n_events),
        rng.integers(0, w, n_events),
        rng.integers(0, h, n_events),
        rng.choice([-1, 1], n_events),
    )
    return blurry, events


def _random_head(net: DeblurSRNet) -> None:
    """Non-zero output weights so that keypoints and slopes are not all trivial."""
    with torch.no_grad():
        net.head.out.weight.normal_(0.0, 0.05)


def parse_spec(spec: str) -> tuple[str, dict]:
    """'fast' or 'fast:backbone_scale=1,n_segments=8,unet_widths=[12,24,48]' -> (preset,
    overrides); commas inside brackets belong to a list."""
    name, _, rest = spec.partition(':')
    changes = {}
    for item in filter(None, re.split(r',(?![^\[]*\])', rest)):
        key, _, value = item.partition('=')
        try:
            changes[key] = json.loads(value)  # numbers, true/false, lists
        except json.JSONDecodeError:
            changes[key] = value  # a bare word: a string
    return name, changes


def random_deblurrer(spec: str, defaults: dict | None = None, **options) -> Deblurrer:
    """A Deblurrer of the design ``spec`` ('fast:head_hidden=32'; ``defaults`` fills in fields the
    spec leaves out) with random weights: the cost does not depend on them. ``options`` go to
    ``Deblurrer.from_model``."""
    name, changes = parse_spec(spec)
    cfg = ModelConfig.preset(name, **{**(defaults or {}), **changes})
    net = DeblurSRNet(cfg)
    _random_head(net)
    return Deblurrer.from_model(net, cfg, **options)


def bench_preset(
    spec: str,
    h: int,
    w: int,
    device: torch.device,
    repeats: int,
    n_events: int,
    precision: str = 'fp32',
):
    """``spec``: a preset (random weights: the cost does not depend on them) or 'shipped:NAME',
    the shipped checkpoint itself (``Deblurrer.load(NAME)``)."""
    if spec.startswith('shipped:'):
        deblurrer = Deblurrer.load(spec.partition(':')[2], device=device, precision=precision)
    else:
        deblurrer = random_deblurrer(spec, device=device, precision=precision)
    cfg, model = deblurrer.cfg, deblurrer.model
    blurry, events = _scene(h, w, n_events)
    voxel = voxelize_events(events, T0, T1, h, w, cfg.bins, cfg.voxel_mode)
    memory = torch.channels_last if device.type == 'cpu' else torch.contiguous_format
    blurry_t = torch.from_numpy(blurry)[None, None].to(device)
    voxel_t = torch.from_numpy(voxel)[None].to(device).contiguous(memory_format=memory)
    with torch.inference_mode():
        predict_ms = _median_ms(lambda: model.predict(blurry_t, voxel_t), repeats, device)
        rep = model.predict(blurry_t, voxel_t)
        render = {}
        for n in (14, 120):
            tau = torch.linspace(-1, 1, n, device=device)
            render[n] = _median_ms(lambda tau=tau: model.render(rep, tau), repeats, device)
    ts = np.linspace(T0, T1, 14).astype(np.int64)
    deblurrer.warm_up()
    total = _times_ms(lambda: deblurrer.deblur(blurry, events, (T0, T1), ts), repeats, device)
    default = deblurrer.fused_render  # 'auto' where the fused CPU renderer applies, else False
    paths = {}
    for choice in (True, False) if default else (False,):  # forced fused, the torch renderer
        deblurrer.fused_render = choice
        paths[choice] = statistics.median(
            _times_ms(lambda: deblurrer.deblur(blurry, events, (T0, T1), ts), repeats, device)
        )
    deblurrer.fused_render = default
    return {
        'preset': spec,
        'height': h,
        'width': w,
        'params': model.parameter_count,
        'predict_ms': predict_ms,
        'render14_ms': render[14],
        'render120_ms': render[120],
        'deblur14_ms': statistics.median(total),
        'deblur14_min_ms': min(total),
        'fused_render': default,
        'deblur14_fused_render_ms': paths.get(True, float('nan')),
        'deblur14_torch_render_ms': paths[False],
    }


def bench_reference(device: torch.device, repeats: int, h: int = 180, w: int = 240) -> dict:
    """The fast renderer against the plain per-timestamp, per-segment, per-tap loop (paper sizes:
    n = 10, k = 3, N = 14)."""
    g = torch.Generator().manual_seed(0)
    n, taps = 10, 9
    logits = torch.randn(1, n, h, w, generator=g).to(device)
    slopes = (torch.randn(1, n, taps, h, w, generator=g) * 0.1).to(device)
    intercepts = (torch.randn(1, n, taps, h, w, generator=g) * 0.1).to(device)
    blurry = torch.rand(1, 1, h, w, generator=g).to(device)
    tau = torch.linspace(-1, 1, 14, device=device)
    kp = keypoints_from_logits(logits)
    # The same parameters as raw cells for the fused CPU renderer (the inverse of the decoding:
    # logits as they are, intercepts minus the identity kernel's centre tap).
    residual = intercepts.clone()
    residual[:, :, taps // 2] -= 1.0
    raw = torch.cat([logits, slopes.flatten(1, 2), residual.flatten(1, 2)], 1)
    cells = raw.permute(0, 2, 3, 1)[0, :, :, None, None].contiguous().cpu().numpy()
    blurry_np, tau_np = blurry[0, 0].cpu().numpy(), tau.cpu().numpy()
    with torch.inference_mode():
        fast_out = render_spikes(kp, slopes, intercepts, blurry, tau)
        ref_out = render_spikes_reference(kp, slopes, intercepts, blurry, tau)
        fast = _median_ms(
            lambda: render_spikes(kp, slopes, intercepts, blurry, tau), repeats, device
        )
        ref = _median_ms(
            lambda: render_spikes_reference(kp, slopes, intercepts, blurry, tau), repeats, device
        )
    fused = {}
    if render_cpu.AVAILABLE:
        fused_out = render_cpu.render_cells(cells, blurry_np, tau_np, n, 3)
        fused['fused_ms'] = _median_ms(
            lambda: render_cpu.render_cells(cells, blurry_np, tau_np, n, 3), repeats, device
        )
        fused['fused_max_abs_difference'] = float(
            np.abs(fused_out - ref_out[0].clamp(0, 1).cpu().numpy()).max()
        )
    return {
        'height': h,
        'width': w,
        'n_segments': n,
        'kernel': 3,
        'frames': 14,
        'fast_ms': fast,
        'reference_ms': ref,
        'speedup': ref / fast,
        'max_abs_difference': float((fast_out - ref_out).abs().max()),
        **fused,
    }


def _format_row(row: dict) -> str:
    size = f'{row["height"]}x{row["width"]}'
    return (
        f'{row["preset"]:>22} {size:>8} {row["params"]:>11,} {row["predict_ms"]:>8.1f} '
        f'{row["render14_ms"]:>9.1f} {row["render120_ms"]:>10.1f} {row["deblur14_ms"]:>9.1f} '
        f'{row["deblur14_min_ms"]:>7.1f} {str(row["fused_render"]).lower():>6} '
        f'{row["deblur14_fused_render_ms"]:>10.1f} {row["deblur14_torch_render_ms"]:>10.1f}'
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--device', default='cpu', help="'cpu' or 'cuda'")
    parser.add_argument('--threads', type=int, default=2, help='torch CPU threads')
    parser.add_argument('--repeats', type=int, default=7)
    parser.add_argument(
        '--presets',
        nargs='+',
        default=[
            'shipped:fast',
            'shipped:default',
            'fast',
            'fast:head_grid=output,input_skip=true',
            'base',
            'paper',
        ],
        help="presets, optionally with overrides ('fast:backbone_scale=1,n_segments=8'), or "
        "'shipped:fast' / 'shipped:default' for the shipped checkpoints",
    )
    parser.add_argument('--events', type=int, default=50_000, help='events per exposure')
    parser.add_argument(
        '--precision',
        choices=('fp32', 'bf16'),
        default='fp32',
        help="the network's (Deblurrer(precision=)): bf16 = bfloat16 autocast",
    )
    parser.add_argument('--out', default=str(Path(__file__).parent / 'results' / 'model.json'))
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    rows = []
    load_before = os.getloadavg()
    print(
        f'device {device}, {args.threads} threads, {args.precision}, '
        f'load average {load_before[0]:.1f}'
    )
    print(COLUMNS)
    for name in args.presets:
        for h, w in RESOLUTIONS:
            heavy = name.startswith('paper') and device.type != 'cuda'
            repeats = 2 if heavy else args.repeats
            row = bench_preset(name, h, w, device, repeats, args.events, args.precision)
            rows.append(row)
            print(_format_row(row), flush=True)
    reference = bench_reference(device, 2)
    print(
        f'render 180x240, n=10, k=3, N=14: fast {reference["fast_ms"]:.1f} ms, reference loop '
        f'{reference["reference_ms"]:.1f} ms ({reference["speedup"]:.1f}x), max |diff| '
        f'{reference["max_abs_difference"]:.2e}'
    )
    if 'fused_ms' in reference:
        print(
            f'fused CPU renderer (decode + render + clip) {reference["fused_ms"]:.1f} ms, max |diff| '
            f'vs the reference (clipped) {reference["fused_max_abs_difference"]:.2e}'
        )
    result = {
        'device': str(device),
        'threads': args.threads,
        'torch': torch.__version__,
        'machine': platform.processor() or platform.machine(),
        'events_per_exposure': args.events,
        'precision': args.precision,
        'load_average_before_after': [load_before[0], os.getloadavg()[0]],
        'rows': rows,
        'reference_renderer': reference,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + '\n')
    print(f'wrote {out}')


if __name__ == '__main__':
    main()
