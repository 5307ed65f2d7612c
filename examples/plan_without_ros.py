#!/usr/bin/env python3
"""Plan an optimal trajectory with the library alone: no ROS, no node.

The paper's UR5 scenario (joints 1-3, wrist locked at 0.1 rad, 2 s, torque cost under gravity)
with every URDF limit held, then the same request with the limits off for comparison. Copy
this file and change the robot, the joints and the request.

    python examples/plan_without_ros.py [--duration 2] [--csv plan.csv]
"""
import argparse
import csv

import numpy as np

from riemannian_planner.limits import limits_of
from riemannian_planner.model import RobotModel, bundled_urdf
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--duration', type=float, default=2.0, help='T [s]')
    p.add_argument('--csv', default=None, help='write t, q, v, tau of the plan to this file')
    args = p.parse_args(argv)

    # 1. The robot: a URDF (here the bundled UR5), the joints to plan, the others locked.
    #    Inertia, gravity and joint friction come from the URDF; RobotModel's keyword
    #    arguments override them (gravity=..., friction=..., frame_drag=...).
    model = RobotModel(bundled_urdf('ur5'),
                       joints=['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint'],
                       locked={'wrist_1_joint': 0.1, 'wrist_2_joint': 0.1,
                               'wrist_3_joint': 0.1})

    # 2. The planner: the settings are those of the node's parameters (cost, search, time
    #    limit, ...). compile='off' evaluates the CasADi functions without building C code,
    #    which suits a one-off script; a long-running program would use the default.
    planner = Planner(model, PlannerSettings(cost='torque', search='global', compile='off'))

    # 3. One request: start and goal positions (and velocities, default zero), duration.
    request = PlanRequest(q0=[0.1, 0.1, np.pi / 2], qT=[np.pi / 2, -1.0, 1.0],
                          duration=args.duration)
    result = planner.plan(request)
    if not result.converged:
        raise SystemExit(f'no plan: {result.message}')
    traj = result.trajectory
    limits = limits_of(model)
    peak = np.max(np.abs(traj.v), axis=0)
    print(f'with every limit held: cost {result.cost:.6g}, certified {result.certified}, '
          f'{result.solve_time:.2f} s to plan')
    for name, v, vmax in zip(model.joint_names, peak, limits.velocity):
        print(f'  {name:22s} peak velocity {v:6.3f} rad/s (limit {vmax:.3f})')
    for a in result.active_constraints:   # where the optimum rides on a limit
        spans = ', '.join(f'{t0:.2f}-{t1:.2f} s' for t0, t1 in a['intervals'])
        print(f"  active: {a['joint']} {a['kind']} {a['side']} on {spans}")

    # 4. The same request, unconstrained (position limits by a penalty only): research only,
    #    a real arm may not execute it.
    free = Planner(model, PlannerSettings(cost='torque', search='global', compile='off',
                                          enforce_limits=False)).plan(request)
    print(f'without limits: cost {free.cost:.6g}, peak velocity '
          f'{np.max(np.abs(free.trajectory.v)):.3f} rad/s')

    if args.csv:
        with open(args.csv, 'w', newline='') as f:
            w = csv.writer(f)
            n = model.n
            w.writerow(['t'] + [f'q{k}' for k in range(n)] + [f'v{k}' for k in range(n)]
                       + [f'tau{k}' for k in range(n)])
            for row in zip(traj.t, traj.q, traj.v, traj.tau):
                w.writerow([row[0], *row[1], *row[2], *row[3]])
        print(f'wrote {args.csv}')
    return result


if __name__ == '__main__':
    main()
