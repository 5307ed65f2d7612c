#!/usr/bin/env python3
"""Plan through a running planner node's ``~/plan_trajectory`` action: watch its feedback,
and cancel it if it takes too long.

Start the node first (``riemannian_planner_node --ros-args --params-file config/planner.yaml``),
then::

    python examples/action_client.py [--node riemannian_planner] [--cancel-after 5]

The feedback reports the strategy the planner is following, its continuation step and
iteration, and the best cost found so far. ``--cancel-after S`` cancels the goal S seconds after
it was accepted; the node stops the solver and ends the goal as canceled.
"""
import argparse
import sys
import time

import rclpy
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.action import PlanTrajectory

JOINTS = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']


def spin_until(node, future, timeout):
    """Spin ``node`` until ``future`` is done or ``timeout`` [s] passed; True if done."""
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    return future.done()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--node', default='riemannian_planner', help="the planner node's name")
    p.add_argument('--joints', default=','.join(JOINTS), help='joint names, comma-separated')
    p.add_argument('--start', default='0.1,0.1,1.5707963', help='start positions [rad]')
    p.add_argument('--goal', default='1.5707963,-1,1', help='goal positions [rad]')
    p.add_argument('--duration', type=float, default=2.0, help='[s]')
    p.add_argument('--cancel-after', type=float, default=None,
                   help='cancel the goal this many seconds after it was accepted')
    p.add_argument('--timeout', type=float, default=120.0, help='[s] to wait for the result')
    args, ros_args = p.parse_known_args(argv)
    names = args.joints.split(',')

    rclpy.init(args=ros_args)
    node = rclpy.create_node('plan_action_example')
    try:
        client = ActionClient(node, PlanTrajectory, f'/{args.node}/plan_trajectory')
        if not client.wait_for_server(timeout_sec=30.0):
            print(f'/{args.node}/plan_trajectory is not available: is the node running?',
                  file=sys.stderr)
            return 2
        goal = PlanTrajectory.Goal(
            start=JointState(name=names, position=[float(x) for x in args.start.split(',')]),
            goal=JointState(name=names, position=[float(x) for x in args.goal.split(',')]),
            duration=args.duration)

        def on_feedback(message):
            f = message.feedback
            print(f'feedback: {f.strategy} step {f.continuation_step} iteration {f.iteration} '
                  f'residual {f.residual:.2e} best cost {f.best_cost:.6g}', flush=True)

        sent = client.send_goal_async(goal, feedback_callback=on_feedback)
        if not spin_until(node, sent, 30.0) or not sent.result().accepted:
            print('the goal was not accepted', file=sys.stderr)
            return 2
        handle = sent.result()
        accepted = time.monotonic()
        result = handle.get_result_async()

        if args.cancel_after is not None:
            # Spin (feedback keeps arriving) until the result or the cancel time.
            spin_until(node, result, args.cancel_after)
            if not result.done():
                print(f'cancelling after {time.monotonic() - accepted:.1f} s', flush=True)
                spin_until(node, handle.cancel_goal_async(), 10.0)
        if not spin_until(node, result, args.timeout):
            print(f'no result within {args.timeout} s', file=sys.stderr)
            return 2
        status, r = result.result().status, result.result().result
        if status == GoalStatus.STATUS_CANCELED:
            print(f'canceled: error_code {r.error_code}: {r.message}')
            return 3
        if not r.success:
            print(f'planning failed: error_code {r.error_code}: {r.message}')
            return 1
        print(f'planned: {len(r.trajectory.points)} points over {r.duration:.3f} s, cost '
              f'{r.cost:.6g}, certified {r.certified}')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
