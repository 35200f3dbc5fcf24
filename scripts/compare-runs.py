#!/usr/bin/env python3
"""Per scenario, the largest differences between two `d3g run all` folders: learned
parameters (learned.toml, relative), demonstrations (demos.csv, relative to each column's
largest magnitude), learning history (losses and parameters per iteration, relative) and
the generalisation report's metrics (relative; its residual, iterations and time are
solver outputs and are listed separately)."""
import csv, json, sys, tomllib
from pathlib import Path
A, B = Path(sys.argv[1]), Path(sys.argv[2])
def flat(x, p=''):
    if isinstance(x, dict):
        for k, v in x.items(): yield from flat(v, p + '/' + k)
    elif isinstance(x, list):
        for i, v in enumerate(x): yield from flat(v, f'{p}[{i}]')
    elif isinstance(x, (int, float)) and not isinstance(x, bool): yield p, x
def rel(a, b): return abs(a - b) / max(abs(a), abs(b), 1e-300)
worst_all = 0.0
for d in sorted(p.name for p in A.iterdir() if p.is_dir()):
    ta = dict(flat(tomllib.load(open(A/d/'learned.toml', 'rb')))); tb = dict(flat(tomllib.load(open(B/d/'learned.toml', 'rb'))))
    wl = max((rel(ta[k], tb[k]), k) for k in ta)
    ra = list(csv.DictReader(open(A/d/'demos.csv'))); rb = list(csv.DictReader(open(B/d/'demos.csv')))
    wd = (0.0, '')
    for k in ra[0]:
        try: xa = [float(r[k]) for r in ra]; xb = [float(r[k]) for r in rb]
        except ValueError: continue
        sc = max(abs(v) for v in xa) or 1.0
        wd = max(wd, (max(abs(a - b) for a, b in zip(xa, xb)) / sc, k))
    ha = list(csv.DictReader(open(A/d/'history.csv'))); hb = list(csv.DictReader(open(B/d/'history.csv')))
    wh = (0.0, '')
    for k in ha[0]:
        if 'seconds' in k or k in ('messages', 'bytes') or 'status' in k: continue
        for i, (x, y) in enumerate(zip(ha, hb)): wh = max(wh, (rel(float(x[k]), float(y[k])), f'{i}.{k}'))
    ga = dict(flat(json.load(open(A/d/'report.json'))['generalize'])); gb = dict(flat(json.load(open(B/d/'report.json'))['generalize']))
    solver = ('residual', 'iterations', 'seconds', 'rounds', 'messages', 'bytes')
    wg = max([(rel(ga[k], gb[k]), k) for k in ga if not any(s in k for s in solver)] or [(0.0, '')])
    gs = {k.split('/')[-1]: (ga[k], gb[k]) for k in ga if any(s in k for s in ('iterations', 'residual', 'rounds'))}
    worst_all = max(worst_all, wl[0], wd[0], wg[0])
    print(f"{d}: learned {wl[0]:.1e} | demos {wd[0]:.1e} ({wd[1]}) | history {wh[0]:.1e} ({wh[1]}) | generalize metrics {wg[0]:.1e} ({wg[1]}) | solver {gs}")
print(f"worst over learned parameters, demonstrations and generalisation metrics: {worst_all:.1e}")
