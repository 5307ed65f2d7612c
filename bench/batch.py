"""Throughput of batch planning: riemannian-batch's pool of 1 and 2 worker processes against
the plain sequential loop in this process, on the same requests, in the same run.

The requests are two-link motions (the bundled arm, local search, durations 1-2 s; every limit
held unless --no-enforce-limits). The peer is what a user writes without the batch module:
one Planner, then ``solve`` for each request in a loop (its planner build included). Each pool
runs once started by ``run_batch`` (pool start, worker start and each worker's planner build
included: what the command line costs), then ``--repeats`` times on a warm pool (the steady
rate of a long batch), in turn with the sequential loop. One plan before the timing fills the
compile cache on disk, which every process then loads.

    .venv/bin/python bench/batch.py [--requests 200] [--repeats 3] [--no-enforce-limits]

Prints a Markdown table (times [s], requests/s, ratios to the sequential loop) and the load
average: the 2 cores are shared, so compare rows of one run.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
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


def cold(items, defaults, workers):
    """run_batch with a pool of its own: pool, workers and planners started inside."""
    from riemannian_planner.batch import make_requests, run_batch
    t0 = time.perf_counter()
    records = run_batch(make_requests(items, defaults), workers=workers)
    return time.perf_counter() - t0, records


def warm(items, defaults, cluster):
    """The same requests on a pool whose workers already hold their planner."""
    from riemannian_planner.batch import make_requests, run_batch
    t0 = time.perf_counter()
    records = run_batch(make_requests(items, defaults), scheduler=cluster.scheduler_address)
    return time.perf_counter() - t0, records


def _row(name, times, ok, each, n, t_seq):
    t = statistics.median(times)
    spread = f' ({min(times):.1f}-{max(times):.1f})' if len(times) > 1 else ''
    return (f'| {name} | {t:.1f}{spread} | {ok}/{n} | {n / t:.2f} | {t_seq / t:.2f}x | '
            f'{1000 * each:.0f} |')


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--requests', type=int, default=200)
    p.add_argument('--repeats', type=int, default=3,
                   help='warm runs of each, in turn (the sequential loop, 1 worker, 2 workers)')
    p.add_argument('--no-enforce-limits', action='store_true')
    args = p.parse_args(argv)
    from riemannian_planner.batch import local_cluster
    n = args.requests
    defaults = dict(urdf='two_link', search='local', enforce_limits=not args.no_enforce_limits)
    items = motions(n)
    load = os.getloadavg()[0]
    sequential(items[:1], defaults)   # fills the compile cache that every process then loads
    cold_rows = {w: cold(items, defaults, w) for w in (1, 2)}
    clusters = {w: local_cluster(w) for w in (1, 2)}
    runs = {'seq': [], 1: [], 2: []}
    try:
        for w, cluster in clusters.items():   # each worker builds its planner
            warm(items[:2 * w], defaults, cluster)
        for _ in range(args.repeats):   # in turn: the machine's load hits them alike
            runs['seq'].append(sequential(items, defaults))
            for w, cluster in clusters.items():
                runs[w].append(warm(items, defaults, cluster))
    finally:
        for cluster in clusters.values():
            cluster.close()
    t_seq = statistics.median(t for t, _, _ in runs['seq'])
    print(f'{n} two-link requests, limits {"held" if defaults["enforce_limits"] else "off"}, '
          f'compile mode {os.environ.get("RIEMANNIAN_PLANNER_COMPILE", "sync (default)")}, '
          f'{os.cpu_count()} cores, load average before/after: {load:.2f} / '
          f'{os.getloadavg()[0]:.2f}; wall: median of {args.repeats} (range)')
    print()
    print('| run | wall [s] | answered ok | requests/s | vs sequential | a request in its '
          'process [ms] |')
    print('|---|---|---|---|---|---|')
    seq = runs['seq']
    print(_row('sequential loop, this process (peer)', [t for t, _, _ in seq], seq[-1][1],
               statistics.median(e for _, _, e in seq), n, t_seq))
    for w in (1, 2):
        t, records = cold_rows[w]
        print(_row(f'riemannian-batch, {w} worker(s), pool started by the batch', [t],
                   sum(r['success'] for r in records),
                   sum(r['wall_time'] for r in records) / n, n, t_seq))
        times = [t for t, _ in runs[w]]
        records = runs[w][-1][1]
        each = statistics.median(sum(r['wall_time'] for r in rs) / n for _, rs in runs[w])
        print(_row(f'riemannian-batch, {w} worker(s), warm pool', times,
                   sum(r['success'] for r in records), each, n, t_seq))


if __name__ == '__main__':
    main()
