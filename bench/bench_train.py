"""Training benchmark: seconds per optimizer step for each preset, representation and precision.

    tools/run.sh .venv/bin/python bench/bench_train.py [--threads 2] [--device cuda]

One step is what `deblursr train` does per step: forward, the loss over all 14 frames, backward
and Adam, on a batch of ``--batch-size`` whole ``--size`` frames (the synthetic data's 96 x 128 by
default). The batch is random tensors of the data set's shapes and value ranges (the cost does not
depend on the values). Prints a table (median and min over ``--steps`` timed steps after
``--warmup`` untimed ones, per case) and writes bench/results/train.json. Cases alternate in
rounds, so drift of a shared machine's load falls on every case alike.
"""

from __future__ import annotations

# isort: off
import deblursr_core  # noqa: F401 - before torch loads: the library's OpenMP policy (openmp.py)

# isort: on

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from common import machine_info

from deblursr_core.network import DeblurSRNet, ModelConfig
from deblursr_core.network.model import PRECISIONS
from deblursr_core.train import LOSSES

CASES = (
    ('base', 'spike'),
    ('base', 'poly'),
    ('fast', 'spike'),
)


def _batch(cfg: ModelConfig, batch: int, h: int, w: int, device: torch.device, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    frames = 14
    sharp = torch.rand(batch, frames, h, w, generator=g)
    return {
        'blurry': sharp.mean(1, keepdim=True).to(device),
        'voxel': torch.poisson(torch.full((batch, cfg.event_channels, h, w), 0.3), g).to(device),
        'tau': torch.linspace(-1.0, 1.0, frames).expand(batch, -1).contiguous().to(device),
        'sharp': sharp.to(device),
    }


def _sync(device: torch.device) -> None:
    if device.type == 'cuda':
        torch.cuda.synchronize()


class _Case:
    def __init__(self, preset, representation, precision, args, device) -> None:
        self.name = f'{preset} {representation} {precision}'
        torch.manual_seed(0)
        self.cfg = ModelConfig.preset(preset, representation=representation)
        self.model = DeblurSRNet(self.cfg).to(device)
        with torch.no_grad():  # non-zero outputs: every segment and keypoint is in play
            self.model.head.out.weight.normal_(0.0, 0.02)
        self.model.autocast_dtype = PRECISIONS[precision]
        self.model.train()
        self.opt = torch.optim.Adam(self.model.parameters(), lr=1e-5)
        self.batch = _batch(self.cfg, args.batch_size, *args.size, device)
        self.loss = LOSSES[args.loss]
        self.device = device
        self.times: list[float] = []

    def step(self) -> float:
        b = self.batch
        start = time.perf_counter()
        loss = self.loss(self.model(b['blurry'], b['voxel'], b['tau']), b['sharp'])
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        _sync(self.device)
        return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--device', default='cpu')
    ap.add_argument('--threads', type=int, default=None)
    ap.add_argument('--batch-size', type=int, default=8)
    ap.add_argument('--size', type=int, nargs=2, default=[96, 128], metavar=('H', 'W'))
    ap.add_argument('--loss', choices=sorted(LOSSES), default='l1')
    ap.add_argument('--steps', type=int, default=5, help='timed steps per case and round')
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--warmup', type=int, default=2)
    ap.add_argument('--precisions', nargs='+', default=list(PRECISIONS))
    ap.add_argument('--cases', nargs='+', default=[f'{p}:{r}' for p, r in CASES])
    ap.add_argument('--out', default='bench/results/train.json')
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cases = [
        _Case(*spec.split(':'), precision, args, device)
        for spec in args.cases
        for precision in args.precisions
    ]
    for case in cases:
        for _ in range(args.warmup):
            case.step()
    for _ in range(args.rounds):
        for case in cases:
            case.times += [case.step() for _ in range(args.steps)]
    print(
        f'{args.batch_size} x {args.size[0]} x {args.size[1]}, {args.loss} loss, '
        f'{torch.get_num_threads()} threads, {device}'
    )
    print(f'{"case":>22} {"params":>10} {"s/step":>8} {"min":>7} {"samples/s":>10}')
    rows = []
    for case in cases:
        median = statistics.median(case.times)
        rows.append(
            {
                'case': case.name,
                'params': sum(p.numel() for p in case.model.parameters()),
                'median_s': median,
                'min_s': min(case.times),
                'samples_per_s': args.batch_size / median,
            }
        )
        r = rows[-1]
        print(
            f'{r["case"]:>22} {r["params"]:>10,} {r["median_s"]:>8.3f} {r["min_s"]:>7.3f} '
            f'{r["samples_per_s"]:>10.1f}'
        )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = {
        'machine': machine_info(torch_threads=torch.get_num_threads(), device=str(device)),
        'settings': {k: v for k, v in vars(args).items() if k != 'out'},
        'rows': rows,
    }
    out.write_text(json.dumps(record, indent=2) + '\n')


if __name__ == '__main__':
    main()
