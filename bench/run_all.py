"""Every benchmark, one after another (each in its own process), then one combined table.

    make bench                                              # runs this file, default settings
    tools/run.sh .venv/bin/python bench/run_all.py --full   # longer runs, 2-minute node soak
    tools/run.sh .venv/bin/python bench/run_all.py --only decoders voxel

Each script writes its own JSON in bench/results/; this one reads them back, prints the headline
figures against their targets and writes bench/results/summary.json (with the machine
and the load average before and after). A script that fails is reported and the others still run.
With ``--only`` / ``--skip`` the summary keeps the rows of the areas not run this time.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / 'bench' / 'results'

# name -> (script, arguments of the default run, arguments of --full)
BENCHES: dict[str, tuple[str, list[str] | None, list[str]]] = {
    'decoders': ('bench_decoders.py', ['--repeat', '5'], ['--repeat', '9']),
    # from a message's bytes to its events: rclpy's conversion against the in-place read
    'message_read': ('bench_message_read.py', ['--repeat', '5'], ['--repeat', '9']),
    # the node's spin loop and image publishing, old way and new, per message
    'node_gil': ('bench_node_gil.py', ['--repeat', '3'], ['--repeat', '5']),
    'voxel': (
        'bench_voxel.py',
        ['--repeat', '5', '--events', '100000', '1000000', '10000000'],
        ['--repeat', '9', '--events', '100000', '1000000', '10000000'],
    ),
    # 2 torch threads, the setting (on a loaded 2-core machine 1 thread is faster: pass
    # --threads 1 to bench_model.py by hand there)
    'model': ('bench_model.py', ['--threads', '2'], ['--threads', '2', '--repeats', '15']),
    # ratios to a ResNet-18 forward pass, 2 threads and 1 interleaved: the real-time targets
    'ratio': ('bench_ratio.py', ['--rounds', '5'], ['--rounds', '11']),
    # where a deblur of the shipped fast model spends its time, 1 thread
    'stages': ('bench_stages.py', [], ['--calls', '60']),
    'scaling': ('bench_scaling.py', ['--quick'], []),
    'train': (
        'bench_train.py',
        ['--threads', '2', '--steps', '3', '--rounds', '2'],
        ['--threads', '2'],
    ),
    'node': ('bench_node.py', ['--seconds', '8'], ['--seconds', '15', '--soak']),
    'node_overload': ('bench_node_overload.py', ['--rate-mev', '2', '--seconds', '4'], []),
    # events/s the node takes on ~/events from a dvs camera (10,000 events a message)
    'event_input_dvs': (
        'bench_event_input.py',
        [
            '--msg-type',
            'dvs',
            '--rates',
            '1',
            '4',
            '12',
            '--seconds',
            '4',
            '--out',
            str(RESULTS / 'event_input_dvs.json'),
        ],
        [
            '--msg-type',
            'dvs',
            '--rates',
            '0.25',
            '1',
            '4',
            '8',
            '12',
            '--seconds',
            '4',
            '--out',
            str(RESULTS / 'event_input_dvs.json'),
        ],
    ),
    # the 2-minute soak at 10x the davis346_cars recording's event rate: --full only
    'node_soak_10x': (
        'bench_node_overload.py',
        None,
        [
            '--model',
            'fast',
            '--frames-per-exposure',
            '14',
            '--rate-mev',
            '0.4',
            '--frame-hz',
            '25',
            '--seconds',
            '120',
            '--out',
            str(RESULTS / 'node_soak_10x.json'),
        ],
    ),
}

Row = tuple[str, str, float, str, str]  # area, case, value, unit, target ('' = none)


def _fmt(value: float) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return 'n/a'
    if abs(value) < 1:  # ratios, differences: three significant digits
        return f'{value:.3g}'
    return f'{value:,.1f}' if abs(value) < 1e5 else f'{value:,.0f}'


def rows_decoders(d: dict) -> list[Row]:
    out = []
    for r in d.get('rows', []):
        target = r.get('target_mev_per_s')
        out.append(
            (
                'decoders',
                f'{r["case"]}, {r["decoder"]}' if 'decoder' in r else r['case'],
                r['cpu_mev_per_s'],
                'M ev/s (CPU time)',
                f'>= {target:g}' if target else '',
            )
        )
    return out


def rows_message_read(d: dict) -> list[Row]:
    return [
        ('message_read', f'{r["case"]}, in place / rclpy', r['ratio'], 'x', '')
        for r in d.get('rows', [])
    ]


def rows_node_gil(d: dict) -> list[Row]:
    return [
        ('node_gil', f'{r["case"]}: {r["new"]} / {r["old"]}', r['ratio'], 'x', '')
        for r in d.get('rows', [])
    ]


def rows_event_input(d: dict) -> list[Row]:
    name = f'{d.get("msg_type")}, {d.get("events_per_message", 0):,} events a message'
    value = d.get('highest_kept_up_mev_s')
    return [('event_input', f'{name}: highest rate kept up with', math.nan if value is None
             else value, 'M ev/s', '')]  # fmt: skip


def rows_voxel(d: dict) -> list[Row]:
    # CPU cases are timed in CPU time, cases on another device in wall time ('clock')
    return [
        (
            'voxel',
            f'{r["height"]}x{r["width"]} {r["events"]:,} ev, {r["case"]}',
            r.get('mev_per_s', r['cpu_mev_per_s']),
            f'M ev/s ({"CPU" if r.get("clock", "cpu") == "cpu" else "wall"} time)',
            f'>= {r["target_mev_per_s"]:g}' if r.get('target_mev_per_s') else '',
        )
        for r in d.get('rows', [])
    ]


def rows_model(d: dict) -> list[Row]:
    out = []
    device = d.get('device', '?')
    for r in d.get('rows', []):
        case = f'{r.get("preset")} {r.get("height")}x{r.get("width")} {device}'
        fast_dvs = r.get('preset') == 'shipped:fast' and (r.get('height'), r.get('width')) == (
            260,
            346,
        )
        out += [
            ('model', f'{case}: backbone + head', r.get('predict_ms', math.nan), 'ms', ''),
            ('model', f'{case}: render N=14', r.get('render14_ms', math.nan), 'ms', ''),
            ('model', f'{case}: render N=120', r.get('render120_ms', math.nan), 'ms', ''),
            (
                'model',
                f'{case}: deblur, 14 frames',
                r.get('deblur14_ms', math.nan),
                'ms (median)',
                '<= 40' if fast_dvs else '',
            ),
        ]
    ref = d.get('reference_renderer')
    if ref:
        out.append(
            ('model', 'renderer vs reference loop', ref.get('speedup', math.nan), 'x', '>= 3')
        )
        out.append(
            ('model', 'renderer vs reference: max |diff|', ref.get('max_abs_difference'), '', '')
        )
    return out


def rows_ratio(d: dict) -> list[Row]:
    out = []
    size = 'x'.join(str(v) for v in d.get('size', ()))
    for r in d.get('rows', []):
        case = f'{r["case"]} {size}, {r["threads"]} threads'
        target = f'<= {r["target_ratio"]:g}' if r.get('target_ratio') else ''
        out.append(('ratio', f'{case}: ms', r['ms_median'], 'ms (median)', ''))
        if r['case'] != 'resnet18':
            out.append(('ratio', f'{case}: / ResNet-18', r['ratio_median'], 'x', target))
    return out


def rows_stages(d: dict) -> list[Row]:
    c = 'c estimated' if d.get('estimate') else 'c given'
    head = f'{d.get("model", "fast")}, {c}, {d.get("threads", 1)} thread(s)'
    return [
        ('stages', f'{head}: {r["stage"].strip()}', r['ms'], 'ms', '') for r in d.get('rows', [])
    ]


def rows_scaling(d: dict) -> list[Row]:
    out = []
    for r in d.get('rows', []):
        what = {
            'frames': f'N={r["frames"]}',
            'size': f'{r["height"]}x{r["width"]}',
            'events': f'{r["events"]:,} ev',
        }[r['sweep']]
        out.append(('scaling', f'{r["kind"]} {what}', r['ms'], 'ms', ''))
        out.append(('scaling', f'{r["kind"]} {what} peak memory', r['peak_mb'], 'MB', ''))
    return out


def rows_train(d: dict) -> list[Row]:
    return [('train', r['case'], r['median_s'] * 1e3, 'ms/step', '') for r in d.get('rows', [])]


def rows_node(d: dict) -> list[Row]:
    out = []
    soak_file = RESULTS / 'node_soak.json'  # a separate --soak run, if one was written there
    soak = d.get('soak') or (
        json.loads(soak_file.read_text()).get('soak') if soak_file.is_file() else None
    )
    for r in d.get('rows', []) + ([soak] if soak else []):
        case = f'{r["bag"]} {r["rate"]:g}x' + (' soak' if r.get('soak') else '')
        out += [
            ('node', f'{case}: latency p50', r['latency_p50_ms'], 'ms', ''),
            ('node', f'{case}: latency p99', r['latency_p99_ms'], 'ms', ''),
            ('node', f'{case}: input frames/s', r['input_fps'], '/s', ''),
            ('node', f'{case}: output frames/s', r['output_fps'], '/s', ''),
            ('node', f'{case}: overload drops', r['dropped_overload'], '', ''),
            ('node', f'{case}: node CPU', r['node_cpu_percent'], '% of a core', ''),
            ('node', f'{case}: node RSS max', r['node_rss_max_mb'], 'MB', ''),
            ('node', f'{case}: node RSS slope', r['node_rss_slope_mb_per_min'], 'MB/min', ''),
        ]
    for bag, fps in d.get('sustained_input_fps_without_overload', {}).items():
        out.append(('node', f'{bag}: sustained input frames/s', fps, '/s', ''))
    return out


def rows_node_overload(d: dict) -> list[Row]:
    keys = ('rate_mev_s_sent', 'latency_p99_ms', 'rss_first_half_max_mb', 'rss_second_half_max_mb')
    return [('node_overload', k, d.get(k, math.nan), '', '') for k in keys]


def rows_node_soak(d: dict) -> list[Row]:
    keys = (
        'rate_mev_s_sent',
        'seconds',
        'rss_slope_mb_per_min_after_first_quarter',
        'rss_first_half_max_mb',
        'rss_second_half_max_mb',
    )
    return [('node_soak_10x', k, d.get(k, math.nan), '', '') for k in keys]


READERS: dict[str, tuple[str, Callable[[dict], list[Row]]]] = {
    'decoders': ('decoders.json', rows_decoders),
    'message_read': ('message_read.json', rows_message_read),
    'node_gil': ('node_gil.json', rows_node_gil),
    'voxel': ('voxel.json', rows_voxel),
    'model': ('model.json', rows_model),
    'ratio': ('ratio.json', rows_ratio),
    'stages': ('stages.json', rows_stages),
    'scaling': ('scaling.json', rows_scaling),
    'train': ('train.json', rows_train),
    'node': ('node.json', rows_node),
    'node_overload': ('node_overload.json', rows_node_overload),
    'event_input_dvs': ('event_input_dvs.json', rows_event_input),
    'node_soak_10x': ('node_soak_10x.json', rows_node_soak),
}


def _read_summary(path: Path) -> dict:
    """The summary.json of an earlier run, or {} when there is none or it is unreadable."""
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return summary if isinstance(summary, dict) else {}


def meets(value: float, target: str) -> str:
    if not target or value is None or (isinstance(value, float) and math.isnan(value)):
        return ''
    op, bound = target.split()
    ok = value >= float(bound) if op == '>=' else value <= float(bound)
    return 'ok' if ok else 'BELOW' if op == '>=' else 'ABOVE'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', nargs='+', choices=list(BENCHES), help='run only these')
    parser.add_argument('--skip', nargs='+', choices=list(BENCHES), default=[])
    parser.add_argument('--full', action='store_true', help='the longer runs of every bench')
    parser.add_argument(
        '--report-only', action='store_true', help='run nothing: tabulate the existing JSON'
    )
    args = parser.parse_args(argv)
    names = [n for n in (args.only or list(BENCHES)) if n not in args.skip]
    load_before = os.getloadavg()[0]
    status = {}
    for name in names:
        script, quick, full = BENCHES[name]
        if args.report_only:
            break
        if quick is None and not args.full:
            continue  # a --full-only bench (the soak): its last JSON is still tabulated
        command = [sys.executable, str(ROOT / 'bench' / script), *(full if args.full else quick)]
        print(f'== {name}: {" ".join(command[1:])}', flush=True)
        start = time.monotonic()
        rc = subprocess.run(command, cwd=ROOT, check=False).returncode
        status[name] = {'rc': rc, 'seconds': time.monotonic() - start}
        if rc != 0:
            print(f'== {name} FAILED (exit {rc}); going on', flush=True)
    table: list[Row] = []
    for name in names:
        file, reader = READERS[name]
        path = RESULTS / file
        if not path.is_file():
            table.append((name, f'no {file}', math.nan, '', ''))
            continue
        try:
            table += reader(json.loads(path.read_text()))
        except (KeyError, TypeError, ValueError) as error:
            table.append((name, f'unreadable {file}: {error!r}', math.nan, '', ''))
    width = max((len(case) for _, case, *_ in table), default=10)
    print(f'\n{"area":<14} {"case":<{width}} {"value":>10} {"unit":<18} {"target":<7} check')
    for area, case, value, unit, target in table:
        print(
            f'{area:<14} {case:<{width}} {_fmt(value):>10} {unit:<18} {target:<7} '
            f'{meets(value, target)}'
        )
    load_after = os.getloadavg()[0]
    print(
        f'\nmachine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}; '
        f'load average (1 min) {load_before:.1f} before, {load_after:.1f} after'
    )
    # --only / --skip / --report-only of some areas: the other areas' rows and runs are kept
    previous = _read_summary(RESULTS / 'summary.json')
    kept = [r for r in previous.get('rows', []) if r.get('area') not in names]
    summary = {
        'machine': {
            'cpu_count': os.cpu_count(),
            'processor': platform.processor() or platform.machine(),
            'python': platform.python_version(),
            'load_average_before': load_before,
            'load_average_after': load_after,
        },
        'runs': {**previous.get('runs', {}), **status},
        'rows': kept
        + [
            {'area': a, 'case': c, 'value': v, 'unit': u, 'target': t, 'check': meets(v, t)}
            for a, c, v, u, t in table
        ],
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    print(f'wrote {RESULTS / "summary.json"}')
    return 1 if any(s['rc'] for s in status.values()) else 0


if __name__ == '__main__':
    sys.exit(main())
