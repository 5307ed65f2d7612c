"""Start-up of the node on the full 6-joint UR5 with an empty compile cache: process start to the
service being up, and to the first answer (the solver issue's target: the first plan after start,
building and compiling included, under 10 s; the next start under 1 s).

The request is the 6-joint benchmark motion of ``bench_solvers.py`` (no joint friction). Each run
starts the node twice on the same, initially empty, cache folder: a cold start (code generation and
the quick build, large functions at -O0) and a cached one.

    .venv/bin/python bench/node_first_plan.py [--runs 2]
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'test'))

from bench_solvers import problems  # noqa: E402  (this folder is on the path)

JOINTS = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint', 'wrist_1_joint',
          'wrist_2_joint', 'wrist_3_joint']
# The 6-joint benchmark motion.
_, _, Q0, QT, _ = next(p for p in problems() if p[0] == 'UR5 6 joints')


def start_and_plan(ros, folder, label):
    from sensor_msgs.msg import JointState
    from riemannian_planner_interfaces.srv import PlanTrajectory
    from ros_helpers import NodeProcess, wait_for, write_params
    params = write_params(os.path.join(folder, 'params.yaml'), planning_joints=JOINTS,
                          locked_joint_names=[''], locked_joint_positions=[0.0],
                          log_dir=os.path.join(folder, 'logs'), robot_description_timeout=0.0,
                          joint_friction=False)
    t0 = time.monotonic()
    proc = NodeProcess(params, os.path.join(folder, f'node_{label}.log'))
    try:
        client = ros.create_client(PlanTrajectory, '/riemannian_planner/plan')
        if not client.wait_for_service(timeout_sec=120):
            raise RuntimeError(proc.output())
        up = time.monotonic() - t0
        req = PlanTrajectory.Request(duration=2.0)
        req.start = JointState(name=JOINTS, position=Q0)
        req.goal = JointState(name=JOINTS, position=QT)
        fut = client.call_async(req)
        if not wait_for(fut.done, 120):
            raise RuntimeError('no answer\n' + proc.output())
        done = time.monotonic() - t0
        r = fut.result()
        ros.destroy_client(client)
        return dict(up=up, answer=done, success=r.success, cost=r.cost, solve=r.solve_time,
                    certified=r.certified, strategy=r.strategy)
    finally:
        proc.kill()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--runs', type=int, default=2)
    args = p.parse_args(argv)
    os.environ.pop('RIEMANNIAN_PLANNER_COMPILE', None)  # the node's default ('sync')
    from ros_helpers import ros_client_node
    print('| run | start | service up [s] | first answer [s] | solve [s] | cost | certified |')
    print('|---|---|---|---|---|---|---|')
    with ros_client_node('bench_first_plan', 210 + os.getpid() % 20) as ros:
        for run in range(args.runs):
            folder = tempfile.mkdtemp(prefix='rp-first-plan-')
            os.environ['RIEMANNIAN_PLANNER_CACHE'] = os.path.join(folder, 'cache')
            try:
                for label in ('cold', 'cached'):
                    r = start_and_plan(ros, folder, label)
                    print(f"| {run + 1} | {label} | {r['up']:.1f} | {r['answer']:.1f} | "
                          f"{r['solve']:.2f} | {r['cost']:.2f} | {r['certified']} |",
                          flush=True)
            finally:
                shutil.rmtree(folder, ignore_errors=True)


if __name__ == '__main__':
    main()
