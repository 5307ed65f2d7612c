"""Throughput of batch planning: riemannian-batch's pool of 1 and 2 worker processes against
the plain sequential loop in this process, on the same requests, in the same run.

The requests are two-link motions (the bundled arm, local search, durations 1-2 s; every limit
held unless --no-enforce-limits). The peer is what a user writes without the batch module:
one Planner, then ``solve`` for each request in a loop. Each pool runs twice: started by
``run_batch`` (pool start, worker start and each worker's planner build included: what the
command line costs) and again on the warm pool (the steady rate of a long batch). One plan
before the timing fills the compile cache on disk, which every process then loads.

    .venv/bin/python bench/batch.py [--requests 200] [--no-enforce-limits]

Prints a Markdown table (times [s], requests/s, ratios to the sequential loop) and the load
average: the 2 cores are shared, so compare rows of one run.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def motions(n):
    """n valid two-link requests (the tests' motions without their invalid ones)."""
    return [dict(id=f'm{i:03d}', start=[1.5708 + 0.3 * math.sin(i), -2.3562 + 0.2 * math.cos(i)],
                 goal=[2.3562 + 0.3 * math.cos(0.7 * i), -2.3562 + 0.5 * math.sin(1.3 * i)],
                 duration=1.0 + (i % 11) / 10) for i in range(n)]


def sequential(items, defaults):
    """The peer: one planner, one request after the other, in this process."""
    from riemannian_planner.model import RobotModel, bundled_urdf
    from riemannian_planner.search import Planner, PlannerSettings
    from riemannian_planner.search.request import solve
    t0 = time.perf_counter()
    planner = Planner(RobotModel(bundled_urdf('two_link')), PlannerSettings(
        search='local', enforce_limits=defaults['enforce_limits'], threads=1))
    ok = 0
    for r in items:
        try:
            res = solve(planner, r['start'], [0.0, 0.0], r['goal'], [0.0, 0.0], r['duration'],
                        default_duration=2.0, duration_tolerance=0.05)
            ok += bool(res.converged)
        except Exception:  # noqa: BLE001 - counted as not answered
            pass
    t = time.perf_counter() - t0
    return t, ok, t / len(items)


def pooled(items, defaults, workers):
    """(cold: run_batch with its own pool, warm: the same requests on a started pool)."""
    from riemannian_planner.batch import local_cluster, make_requests, run_batch
    requests = make_requests(items, defaults)
    t0 = time.perf_counter()
    records = run_batch(requests, workers=workers)
    cold = time.perf_counter() - t0
    ok_cold = sum(r['success'] for r in records)
    each_cold = sum(r['wall_time'] for r in records) / len(records)
    cluster = local_cluster(workers)
    try:
        run_batch(requests[:2 * workers], scheduler=cluster.scheduler_address)  # build planners
        t0 = time.perf_counter()
        records = run_batch(requests, scheduler=cluster.scheduler_address)
        warm = time.perf_counter() - t0
    finally:
        cluster.close()
    each_warm = sum(r['wall_time'] for r in records) / len(records)
    return (cold, ok_cold, each_cold), (warm, sum(r['success'] for r in records), each_warm)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--requests', type=int, default=200)
    p.add_argument('--no-enforce-limits', action='store_true')
    args = p.parse_args(argv)
    n = args.requests
    defaults = dict(urdf='two_link', search='local', enforce_limits=not args.no_enforce_limits)
    items = motions(n)
    rows = []
    load = os.getloadavg()[0]
    sequential(items[:1], defaults)   # fills the compile cache that every process then loads
    t_seq, ok, each = sequential(items, defaults)
    rows.append(('sequential loop, this process (peer)', t_seq, ok, each))
    for workers in (1, 2):
        cold, warm = pooled(items, defaults, workers)
        rows.append((f'riemannian-batch, {workers} worker(s), pool started by the batch', *cold))
        rows.append((f'riemannian-batch, {workers} worker(s), warm pool', *warm))
    print(f'{n} two-link requests, limits {"held" if defaults["enforce_limits"] else "off"}, '
          f'compile mode {os.environ.get("RIEMANNIAN_PLANNER_COMPILE", "sync (default)")}, '
          f'{os.cpu_count()} cores, load average before/after: {load:.2f} / '
          f'{os.getloadavg()[0]:.2f}')
    print()
    print('| run | wall [s] | answered ok | requests/s | vs sequential | a request in its '
          'process [ms] |')
    print('|---|---|---|---|---|---|')
    for name, t, ok, each in rows:
        print(f'| {name} | {t:.1f} | {ok}/{n} | {n / t:.2f} | {t_seq / t:.2f}x | '
              f'{1000 * each:.0f} |')


if __name__ == '__main__':
    main()
