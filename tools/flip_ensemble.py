"""Measure a flip self-ensemble: each checkpoint's PSNR / SSIM on a test split, plain and averaged over
the four flips of its input (blurry frame and event coordinates flipped, the output flipped back).
The figures are in docs/RESULTS.md ("What limits the models"). The library's own ensemble,
`Deblurrer(ensemble='flips')`, mirrors the event tensor instead of the events; this tool, which mirrors
the events and deblurs each mirror image, is its independent check (test/tools/test_flip_ensemble.py).

    tools/run.sh .venv/bin/python tools/flip_ensemble.py --data data/synth/test CKPT [CKPT ...]
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
from numpy.typing import NDArray

from deblursr_core.deblurrer import Deblurrer
from deblursr_core.evaluate import _inputs, evaluate_method, load_samples, model_predictor


def flipped_mean(deblurrer: Deblurrer, sample: dict[str, Any]) -> NDArray[np.float32]:
    blurry, events, exposure, ts = _inputs(sample)
    height, width = blurry.shape
    total = None
    for flip_y in (False, True):
        for flip_x in (False, True):
            ev, frame = events.copy(), blurry
            if flip_x:
                ev['x'] = width - 1 - ev['x']
                frame = frame[:, ::-1]
            if flip_y:
                ev['y'] = height - 1 - ev['y']
                frame = frame[::-1]
            out = deblurrer.deblur(np.ascontiguousarray(frame), ev, exposure, ts)
            if flip_x:
                out = out[:, :, ::-1]
            if flip_y:
                out = out[:, ::-1]
            total = out if total is None else total + out
    return total / 4.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--data', default='data/synth/test')
    parser.add_argument('checkpoints', nargs='+')
    args = parser.parse_args()
    samples = load_samples(args.data)
    print('| checkpoint | plain PSNR / SSIM | flip x4 PSNR / SSIM |\n|---|---|---|')
    for path in args.checkpoints:
        deblurrer = Deblurrer.load(path)

        def ensemble(sample: dict[str, Any], scale: int, d: Deblurrer = deblurrer) -> NDArray:
            return flipped_mean(d, sample)

        a, _ = evaluate_method('plain', model_predictor(deblurrer), samples, progress=False)
        b, _ = evaluate_method('flip x4', ensemble, samples, progress=False)
        print(
            f'| {path} | {a.psnr:.3f} / {a.ssim:.4f} | {b.psnr:.3f} / {b.ssim:.4f} |', flush=True
        )


if __name__ == '__main__':
    main()
