"""``riemannian-plan-client``: a small client of the node's ``~/plan`` service.

Sends one request (positions as comma-separated numbers in the order of ``--joints``), waits
for the answer and prints it. An empty ``--start`` asks the node to plan from /joint_states.
"""
from __future__ import annotations

import argparse
import sys

import rclpy
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.srv import PlanTrajectory

from ..console import example_epilog, floats as _floats, parse_args

UR5_ARM = 'shoulder_pan_joint,shoulder_lift_joint,elbow_joint'


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='riemannian-plan-client', description=__doc__,
        epilog=example_epilog('riemannian-plan-client --start -0.5,-1.2,1.5708 --goal '
                              '1.5708,-1,1 --duration 2'),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--service', default='/riemannian_planner/plan')
    p.add_argument('--joints', default=UR5_ARM, help='joint names, comma-separated')
    p.add_argument('--start', type=_floats, default=[0.1, 0.1, 1.5707963267948966],
                   help='start positions [rad] (default: the paper\'s UR5 start)')
    p.add_argument('--goal', type=_floats, default=[1.5707963267948966, -1.0, 1.0],
                   help='goal positions [rad] (default: the paper\'s UR5 goal)')
    p.add_argument('--duration', type=float, default=2.0, help='[s]; 0: the planner chooses')
    p.add_argument('--cost', default='', help='torque, acceleration, euclidean or "" (default)')
    p.add_argument('--search', default='', help='global, local or "" (the node\'s default)')
    p.add_argument('--timeout', type=float, default=120.0, help='[s] to wait for the answer')
    return p


def main(argv=None) -> int:
    args, ros_args = parse_args(build_parser(), argv, known=True)
    rclpy.init(args=ros_args)
    node = rclpy.create_node('riemannian_plan_client')
    try:
        client = node.create_client(PlanTrajectory, args.service)
        if not client.wait_for_service(timeout_sec=30.0):
            print(f'service {args.service} is not available', file=sys.stderr)
            return 2
        names = [x.strip() for x in args.joints.split(',')]
        req = PlanTrajectory.Request(duration=args.duration, cost=args.cost, search=args.search)
        if args.start:
            req.start = JointState(name=names, position=args.start)
        req.goal = JointState(name=names, position=args.goal)
        future = client.call_async(req)
        rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
        if not future.done():
            print(f'no answer within {args.timeout} s', file=sys.stderr)
            return 2
        r = future.result()
        print(f'success: {r.success}  error_code: {r.error_code}  message: {r.message}')
        if r.success:
            pts = r.trajectory.points
            print(f'trajectory: {len(pts)} points over {r.duration:.3f} s, joints '
                  f'{", ".join(r.trajectory.joint_names)}')
            print(f'cost: {r.cost:.6g} (cubic interpolation: {r.interpolation_cost:.6g}, ratio '
                  f'{r.interpolation_cost / r.cost:.2f})  strategy: {r.strategy}  certified: '
                  f'{r.certified}')
            print(f'solve time: {r.solve_time:.3f} s  iterations: {r.iterations}  residual: '
                  f'{r.residual:.2e}  limits exceeded: {r.limits_exceeded}')
        return 0 if r.success else 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
