"""Plan a small batch of two-link motions on a pool of worker processes.

Copy this script and change the requests. It writes ``requests.jsonl`` (one JSON object a line:
the format is in ``riemannian_planner/batch.py``), plans every request on two worker processes
(one thread each), and writes ``results.jsonl`` (one result a request, in input order). The
same batch from the command line::

    riemannian-batch requests.jsonl --workers 2 --output results.jsonl --mcap results.mcap

Run: ``python examples/batch.py --out /tmp/batch`` (a few seconds; no ROS needed).
"""
import argparse
import json
import math
import os
import time

from riemannian_planner.batch import read_requests, run_batch, summary_table, write_jsonl


def write_requests(path):
    """Eight motions of the paper's two-link arm (angles in rad, durations in s), and one
    invalid request (its goal is outside the joint limits): it fails alone."""
    with open(path, 'w', encoding='utf-8') as f:
        f.write('# the paper\'s two-link arm: q0 = (pi/2, -3 pi/4) to goals around (3 pi/4, '
                '-3 pi/4)\n')
        for k in range(8):
            request = {
                'id': f'swing-{k}',
                'start': [math.pi / 2, -3 * math.pi / 4],                  # q0 [rad]
                'goal': [3 * math.pi / 4 + 0.05 * k, -3 * math.pi / 4],    # qT [rad]
                'duration': 1.0 + 0.25 * k,                                # T [s]
            }
            f.write(json.dumps(request) + '\n')
        f.write(json.dumps({'id': 'bad-goal', 'start': [0.0, 0.0], 'goal': [50.0, 0.0]})
                + '\n')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--out', default='batch_out', help='folder of the files it writes')
    parser.add_argument('--workers', type=int, default=2, help='worker processes')
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    requests_file = os.path.join(args.out, 'requests.jsonl')
    write_requests(requests_file)

    # What every request shares (a request's own keys win): the bundled two-link arm, the
    # local search, and the unconstrained optimum (the paper's problem).
    defaults = {'urdf': 'two_link', 'search': 'local', 'enforce_limits': False}
    requests = read_requests(requests_file, defaults)

    t0 = time.perf_counter()
    # workers=2: a dask LocalCluster of two processes; scheduler='tcp://host:8786' would plan
    # on a Dask cluster instead, workers=0 in this process.
    records = run_batch(requests, workers=args.workers)
    wall = time.perf_counter() - t0

    results_file = os.path.join(args.out, 'results.jsonl')
    write_jsonl(records, results_file)
    print(summary_table(records, wall, every_row=True))
    best = min((r for r in records if r['success']), key=lambda r: r['cost'])
    print(f'lowest cost: {best["id"]} at {best["cost"]:.4g} N^2 m^2 s over '
          f'{best["duration"]:.2f} s; results in {results_file}')


# The guard matters: the worker processes import this file again when they start.
if __name__ == '__main__':
    main()
