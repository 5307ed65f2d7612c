"""Long motions: time and memory of the first global plan of a fresh planner, two-link arm.

Each duration runs in its own process (so that its peak RSS is its own): build the planner,
plan the paper's scenario-1 motion over T seconds, print the time, the cost, the strategy and
the process's peak RSS. Long durations need many shooting segments (T / 0.1 s) and control
points (2 per second to explore, 6 per second to refine).

    .venv/bin/python bench/long_motions.py [--durations 60,300,600]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))

_CHILD = r'''
import json, math, resource, sys, time
sys.path.insert(0, {root!r})
from riemannian_planner.model import RobotModel, bundled_urdf
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest
T = float(sys.argv[1])
t0 = time.monotonic()
planner = Planner(RobotModel(bundled_urdf('two_link')),
                  PlannerSettings(time_limit=3600.0, enforce_limits=False))
try:
    r = planner.plan(PlanRequest(q0=[math.pi / 2, -3 * math.pi / 4],
                                 qT=[3 * math.pi / 4, -3 * math.pi / 4], duration=T,
                                 search='global'))
    out = dict(cost=r.cost, strategy=r.strategy, certified=bool(r.certified))
except Exception as exc:  # noqa: BLE001 - reported
    out = dict(error=str(exc))
out.update(duration=T, seconds=time.monotonic() - t0,
           peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
print(json.dumps(out))
'''


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--durations', default='60,300,600')
    args = p.parse_args(argv)
    code = _CHILD.format(root=os.path.dirname(HERE))
    print('| duration [s] | first plan [s] | cost | strategy | peak RSS [MB] |')
    print('|---|---|---|---|---|')
    for T in (float(x) for x in args.durations.split(',')):
        proc = subprocess.run([sys.executable, '-c', code, str(T)], capture_output=True,
                              text=True)
        try:
            r = json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            print(f'| {T:g} | failed: {proc.stderr.strip()[-300:]} | | | |')
            continue
        if 'error' in r:
            print(f"| {T:g} | {r['seconds']:.1f} | {r['error']} | | {r['peak_rss_mb']:.0f} |")
        else:
            print(f"| {T:g} | {r['seconds']:.1f} | {r['cost']:.3f} | {r['strategy']} | "
                  f"{r['peak_rss_mb']:.0f} |")


if __name__ == '__main__':
    main()
