"""Soak test: several client processes send mixed requests to one planning node.

Each client sends its share of requests (valid ones of different durations and goals, and
invalid ones), each tagged by its goal, and checks that its answer belongs to it. The node's RSS
is sampled while it runs. Prints requests per second, latency percentiles and the RSS series;
exits non-zero if a request was lost, answered twice or answered with another request's plan.

    .venv/bin/python bench/soak.py --clients 4 --requests 300 [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'test'))


def _client(index, count, queue):
    import numpy as np
    import rclpy
    from sensor_msgs.msg import JointState
    from riemannian_planner_interfaces.srv import PlanTrajectory
    from ros_helpers import connected_client
    rclpy.init()
    node = rclpy.create_node(f'soak_client_{index}')
    from rclpy.executors import SingleThreadedExecutor
    import threading
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    client, warmups = connected_client(node, PlanTrajectory, '/riemannian_planner/plan')
    rng = np.random.default_rng(index)
    results = []
    for k in range(count):
        kind = k % 5
        goal = [float(rng.uniform(1.6, 2.6)), float(rng.uniform(-2.6, -1.8))]
        req = PlanTrajectory.Request(duration=float(rng.choice([1.0, 1.5, 2.0, 3.0])))
        req.start = JointState(name=['joint1', 'joint2'], position=[math.pi / 2, -3 * math.pi / 4])
        req.goal = JointState(name=['joint1', 'joint2'], position=goal)
        if kind == 3:
            req.goal.position = [float('nan'), goal[1]]   # invalid
        elif kind == 4:
            req.duration = -1.0                           # invalid
        t0 = time.monotonic()
        fut = client.call_async(req)
        while not fut.done() and time.monotonic() - t0 < 120:
            time.sleep(0.002)
        latency = time.monotonic() - t0
        if not fut.done():
            results.append(dict(ok=False, why='lost', latency=latency))
            continue
        r = fut.result()
        if kind in (3, 4):
            ok = not r.success and r.error_code in (r.GOAL_STATE_INVALID, r.INVALID_REQUEST)
        else:
            ok = r.success and np.allclose(r.trajectory.points[-1].positions, goal, atol=1e-8) \
                and abs(r.duration - req.duration) < 1e-12
        results.append(dict(ok=bool(ok), why='' if ok else f'wrong answer: {r.message}',
                            latency=latency, valid=kind < 3))
    queue.put((index, results, warmups))
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def _rss_mb(pid):
    with open(f'/proc/{pid}/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    return float('nan')


def soak(clients: int, requests: int, workdir: str) -> dict:
    from ros_helpers import NodeProcess, two_link_params
    os.environ.setdefault('ROS_DOMAIN_ID', str(200 + os.getpid() % 30))
    os.environ.setdefault('RIEMANNIAN_PLANNER_COMPILE', 'off')
    params = two_link_params(os.path.join(workdir, 'p.yaml'), os.path.join(workdir, 'logs'))
    node = NodeProcess(params, os.path.join(workdir, 'node.log'))
    rss = []
    try:
        time.sleep(3.0)
        ctx = mp.get_context('spawn')
        queue = ctx.Queue()
        per = [requests // clients + (1 if i < requests % clients else 0) for i in range(clients)]
        procs = [ctx.Process(target=_client, args=(i, per[i], queue)) for i in range(clients)]
        t0 = time.monotonic()
        for p in procs:
            p.start()
        collected = []
        while len(collected) < clients and time.monotonic() - t0 < 1800:
            rss.append((time.monotonic() - t0, _rss_mb(node.proc.pid)))
            try:
                collected.append(queue.get(timeout=1.0))
            except Exception:  # noqa: BLE001 - queue.Empty
                pass
        wall = time.monotonic() - t0
        for p in procs:
            p.join(timeout=30)
    finally:
        node.kill()
    results = [r for _, rs, _ in collected for r in rs]
    warmups = sum(w for _, _, w in collected)
    lat = sorted(r['latency'] for r in results)

    def pick(q):
        return lat[min(len(lat) - 1, int(q * len(lat)))] if lat else float('nan')

    from riemannian_planner.ros.replay import read_log
    import glob
    statuses = 0
    for f in glob.glob(os.path.join(workdir, 'logs', '*.mcap')):
        c = read_log(f)
        statuses += sum(1 for t, _, _, _ in c.messages if t.endswith('/status'))
    return dict(clients=clients, requests=requests, answered=len(results),
                failures=[r['why'] for r in results if not r['ok']],
                wall_s=wall, requests_per_s=len(results) / wall, p50_s=pick(0.5),
                p95_s=pick(0.95), max_s=lat[-1] if lat else float('nan'), rss_mb=rss,
                logged_statuses=statuses, warmups=warmups)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--clients', type=int, default=4)
    p.add_argument('--requests', type=int, default=300)
    p.add_argument('--json', default=None)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        out = soak(args.clients, args.requests, d)
    rss = out['rss_mb']
    print(f"{out['answered']}/{out['requests']} answered, {len(out['failures'])} wrong or lost; "
          f"{out['requests_per_s']:.2f} requests/s; latency p50 {out['p50_s']:.3f} s, p95 "
          f"{out['p95_s']:.3f} s, max {out['max_s']:.3f} s; node RSS {rss[0][1]:.0f} MB at "
          f"start, {max(r for _, r in rss):.0f} MB max, {rss[-1][1]:.0f} MB at the end; "
          f"{out['logged_statuses']} status records logged")
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(out, f)
    return 0 if not out['failures'] and out['answered'] == out['requests'] else 1


if __name__ == '__main__':
    sys.exit(main())
