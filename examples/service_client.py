#!/usr/bin/env python3
"""Call a running planner node's ``~/plan`` service and hand the trajectory to a controller.

Start the node first (``riemannian_planner_node --ros-args --params-file config/planner.yaml``),
then::

    python examples/service_client.py [--node riemannian_planner] [--controller-topic
        /joint_trajectory_controller/joint_trajectory]

By default the request plans the paper's UR5 motion (joints 1-3) in 2 s. The answer's
``error_code`` follows MoveIt's MoveItErrorCodes (1 is SUCCESS; see docs/interface.md for the
rest); on success its ``trajectory`` is a ``trajectory_msgs/JointTrajectory`` that
joint_trajectory_controller executes as it is.
"""
import argparse
import sys

import rclpy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from riemannian_planner_interfaces.srv import PlanTrajectory

JOINTS = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--node', default='riemannian_planner', help="the planner node's name")
    p.add_argument('--controller-topic', default='',
                   help='publish the trajectory here (a joint_trajectory_controller input)')
    p.add_argument('--joints', default=','.join(JOINTS), help='joint names, comma-separated')
    p.add_argument('--start', default='0.1,0.1,1.5707963', help='start positions [rad]')
    p.add_argument('--goal', default='1.5707963,-1,1', help='goal positions [rad]')
    p.add_argument('--duration', type=float, default=2.0,
                   help='[s]; 0 asks for the shortest duration that holds every limit')
    p.add_argument('--timeout', type=float, default=120.0, help='[s] to wait for the answer')
    args, ros_args = p.parse_known_args(argv)
    names = args.joints.split(',')

    rclpy.init(args=ros_args)
    node = rclpy.create_node('plan_service_example')
    try:
        client = node.create_client(PlanTrajectory, f'/{args.node}/plan')
        if not client.wait_for_service(timeout_sec=30.0):
            print(f'/{args.node}/plan is not available: is the node running?', file=sys.stderr)
            return 2

        request = PlanTrajectory.Request()
        # An empty start means "from the latest /joint_states": a real client usually leaves
        # it empty. Here the start is given, so the example runs without a robot.
        request.start = JointState(name=names,
                                   position=[float(x) for x in args.start.split(',')])
        request.goal = JointState(name=names, position=[float(x) for x in args.goal.split(',')])
        request.duration = args.duration   # [s]
        request.cost = ''        # '' = the node's parameter (torque by default)
        request.search = ''      # '' = the node's parameter (global by default)
        # request.obstacles: CollisionObject[] that apply to this request alone.

        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
        if not future.done():
            print(f'no answer within {args.timeout} s', file=sys.stderr)
            return 2
        answer = future.result()
        if not answer.success:
            # The message says why (a named joint, the binding limit, the colliding pair...).
            print(f'planning failed: error_code {answer.error_code}: {answer.message}')
            return 1
        traj = answer.trajectory
        print(f'planned: {len(traj.points)} points over {answer.duration:.3f} s, cost '
              f'{answer.cost:.6g}, certified {answer.certified}, joints '
              f'{", ".join(traj.joint_names)}')

        if args.controller_topic:
            pub = node.create_publisher(JointTrajectory, args.controller_topic, 10)
            # The header stamp is zero: the controller starts the trajectory on arrival.
            pub.publish(traj)
            print(f'sent to {args.controller_topic}')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
