"""Record the read noise of a checkpoint's training frames in its metadata (``frame_noise``), for
checkpoints written before `deblursr train` recorded it; the weights are copied unchanged.

    tools/run.sh .venv/bin/python tools/record_frame_noise.py CKPT OUT --data data/synth/train

The noise is read from the split's meta.json (``sample_config.read_noise``), or given with
``--noise``. `Deblurrer` then uses it for the normalization target (deblursr_core/frame_noise.py).
"""

from __future__ import annotations

import argparse

from deblursr_core.checkpoint import load_checkpoint, save_checkpoint
from deblursr_core.data.shards import read_meta
from deblursr_core.frame_noise import check_frame_noise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('checkpoint')
    parser.add_argument('out')
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--data', help='the split the checkpoint was trained on')
    source.add_argument('--noise', type=float, help='the read-noise std itself')
    args = parser.parse_args()
    noise = args.noise
    if args.data:
        noise = read_meta(args.data)['sample_config']['read_noise']
    net, cfg, meta = load_checkpoint(args.checkpoint)
    save_checkpoint(args.out, net, cfg, **{**meta, 'frame_noise': check_frame_noise(noise)})
    print(f'{args.out}: frame_noise = {noise}')


if __name__ == '__main__':
    main()
