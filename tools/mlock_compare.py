"""Locked memory: the loop's RSS and timing under each ``MRE_MLOCK`` mode
(docs/benchmarks.md, "Locked memory").

    .venv/bin/python tools/mlock_compare.py [--repeats 3] [--modes all,onfault]
        [--duration 10] [--out out/mlock.json]

Each repeat runs the default configuration of ``mre bench --suite`` (1 kHz, recorded,
SCHED_FIFO 50 where permitted) in the default layout and the single-process one, once
per mode, alternated, with the bench's own measurement (``bench.suite.run_once``: peak
RSS per process from outside, the plant's latency and missed or late periods). One JSON
line per run, then the medians per mode and layout.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import statistics
import tempfile

from mre_control.bench import suite as bs


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--repeats', type=int, default=3)
    p.add_argument('--modes', default='all,onfault')
    p.add_argument('--duration', type=float, default=10.0)
    p.add_argument('--out', type=Path, default=Path('out/mlock.json'))
    args = p.parse_args()
    layouts = [bs.SuiteConfig(), bs.SuiteConfig(single_process=True)]
    base = Path(tempfile.mkdtemp(prefix='mlock_'))
    rows = []
    for rep in range(args.repeats):
        for cfg in layouts:
            for mode in args.modes.split(','):
                rec = bs.run_once(cfg, base / f'{cfg.slug}-{mode}-{rep}', args.duration,
                                  dict(os.environ, MRE_MLOCK=mode))
                f = rec.get('figures') or {}
                lat = f.get('latency_ms') or {}
                row = {'mode': mode, 'config': cfg.key, 'repeat': rep, 'ok': rec['ok'],
                       'p50_ms': lat.get('p50'), 'p99_ms': lat.get('p99'),
                       'max_ms': lat.get('max'), 'missed_late_pct': f.get('missed_late_pct'),
                       'watchdog_trips': f.get('watchdog_trips'),
                       'rss_total_mb': f.get('rss_total_mb'),
                       'rss_peak_mb': {k: round(v, 1)
                                       for k, v in (f.get('rss_peak_mb') or {}).items()}}
                print(json.dumps(row), flush=True)
                rows.append(row)
    print('\n| mode | configuration | RSS MB (nodes) | p99 ms | missed+late % |')
    print('|---|---|---|---|---|')
    for mode in args.modes.split(','):
        for cfg in layouts:
            mine = [r for r in rows if r['mode'] == mode and r['config'] == cfg.key and r['ok']]

            def med(key: str, rs: list = mine) -> str:
                vals = [r[key] for r in rs if r[key] is not None]
                return f'{statistics.median(vals):.3g}' if vals else 'n/a'
            print(f'| {mode} | {cfg.key} | {med("rss_total_mb")} | {med("p99_ms")} | '
                  f'{med("missed_late_pct")} |')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(rows, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
