"""Start the node as a user would (console entry point, parameter file) and talk to it."""
import atexit
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODE = os.path.join(sys.prefix, 'bin', 'riemannian_planner_node')


def write_params(path, **overrides):
    with open(os.path.join(ROOT, 'config', 'planner.yaml')) as f:
        params = yaml.safe_load(f)
    params['riemannian_planner']['ros__parameters'].update(overrides)
    with open(path, 'w') as f:
        yaml.safe_dump(params, f)
    return path


def two_link_params(path, log_dir, **overrides):
    base = dict(urdf_path=os.path.join(ROOT, 'config', 'urdf', 'two_link.urdf'),
                planning_joints=['joint1', 'joint2'], locked_joint_names=[''],
                locked_joint_positions=[0.0], log_dir=str(log_dir), search='local',
                robot_description_timeout=0.0)
    base.update(overrides)
    return write_params(path, **base)


_STARTED = []


@atexit.register
def _kill_leftovers():
    """A failing test must not leave its node running into later tests (or runs)."""
    for proc in _STARTED:
        if proc.poll() is None:
            proc.kill()


class NodeProcess:
    """The node in its own process; stdout/stderr to a file."""

    def __init__(self, params_file, log_file, extra_args=(), env=None):
        self.log_file = log_file
        self._out = open(log_file, 'w')
        self.proc = subprocess.Popen([NODE, '--ros-args', '--params-file', str(params_file),
                                      *extra_args], stdout=self._out, stderr=subprocess.STDOUT,
                                     env={**os.environ, **(env or {})})
        _STARTED.append(self.proc)

    def output(self):
        self._out.flush()
        with open(self.log_file) as f:
            return f.read()

    def kill(self, sig=signal.SIGINT, timeout=10.0):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._out.close()
        return self.proc.returncode


def description_publisher(ros_node, topic='/robot_description'):
    """A publisher of robot descriptions (``std_msgs/String``) latched as the node's
    subscription expects: reliable, transient local, depth 1."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return ros_node.create_publisher(String, topic, latched)


def wait_for(predicate, timeout, period=0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(period)
    return False


def _plan_warmup(srv_type):
    """An invalid plan request, answered at once (logged as an error naming '__warmup__')."""
    from sensor_msgs.msg import JointState
    req = srv_type.Request(duration=1.0)
    req.start = JointState(name=['__warmup__'], position=[0.0])
    return req


def connected_client(ros_node, srv_type, name, proc=None, timeout=60.0, warmup=_plan_warmup):
    """A service client that has had one answer from the server.

    DDS can drop the response to a request sent right after ``wait_for_service`` (the server
    has matched the request topic but not yet the client's response reader); a request that
    changes nothing, ``warmup(srv_type)``, is re-sent until it is answered, so that the test's
    real requests are not lost. The default warm-up is an invalid plan request, answered (and
    logged) as an error naming the joint '__warmup__'; other services pass their own (an
    unknown lifecycle transition, an empty parameter list).

    Returns (client, number of warm-up requests sent).
    """
    client = ros_node.create_client(srv_type, name)
    if not client.wait_for_service(timeout_sec=timeout):
        raise AssertionError(f'service {name} not available' +
                             (f'\n{proc.output()}' if proc else ''))
    end = time.monotonic() + timeout
    sent = 0
    while time.monotonic() < end:
        fut = client.call_async(warmup(srv_type))
        sent += 1
        if wait_for(fut.done, 2.0):
            if sent > 1:
                time.sleep(2.5)  # let every earlier try be answered (and logged)
            return client, sent
    raise AssertionError(f'service {name} never answered')


def parameter_setter(ros_node, timeout: float, node: str = '/riemannian_planner'):
    """set_param(name, value): sets one of the node's parameters through its SetParameters
    service and asserts that it was accepted within ``timeout`` seconds."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli, _ = connected_client(ros_node, SetParameters, f'{node}/set_parameters',
                              warmup=no_request)

    def set_param(name, value):
        fut = cli.call_async(SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]))
        assert wait_for(fut.done, timeout)
        assert fut.result().results[0].successful
    return set_param


def unknown_transition(srv_type):
    """A lifecycle ChangeState request that changes nothing: a label no state has."""
    from lifecycle_msgs.msg import Transition
    return srv_type.Request(transition=Transition(label='__warmup__'))


def no_request(srv_type):
    """An empty request (GetState; SetParameters of no parameter; ClearScene is not one)."""
    return srv_type.Request()


@contextlib.contextmanager
def ros_client_node(name: str, domain_id: int):
    """An rclpy node spinning in a background thread, on its own ROS_DOMAIN_ID.

    The nodes the test starts inherit the domain from the environment, so concurrent test
    modules (and concurrent test runs) do not see each other.
    """
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    rclpy.init()
    node = rclpy.create_node(name)
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        yield node
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


@contextlib.contextmanager
def two_link_node(directory, ros_node):
    """The two-link node (trajectories published without effort) in ``directory``, for tests.

    Yields a dict: ``proc`` (:class:`NodeProcess`), ``client`` (a connected ``~/plan``
    client), ``dir``, ``log_dir``, ``params`` (its parameter file), ``statuses`` and
    ``trajectories`` (what it publishes on ``~/status`` and ``~/trajectory``, collected), and
    ``plans``, the count of plans the tests asked of it (the log test checks the log's against
    it).
    """
    from trajectory_msgs.msg import JointTrajectory

    from riemannian_planner_interfaces.msg import PlanStatus
    from riemannian_planner_interfaces.srv import PlanTrajectory
    params = two_link_params(directory / 'params.yaml', directory / 'logs', publish_effort=False)
    proc = NodeProcess(params, directory / 'node.log')
    client, _ = connected_client(ros_node, PlanTrajectory, '/riemannian_planner/plan', proc)
    statuses, trajectories = [], []
    ros_node.create_subscription(PlanStatus, '/riemannian_planner/status', statuses.append, 50)
    ros_node.create_subscription(JointTrajectory, '/riemannian_planner/trajectory',
                                 trajectories.append, 50)
    info = dict(proc=proc, client=client, dir=directory, log_dir=directory / 'logs',
                statuses=statuses, trajectories=trajectories, plans=0, params=params)
    try:
        yield info
    finally:
        proc.kill()


def rosbags_read(path):
    """(topic, type name, message) of every message of an MCAP file, read by rosbags."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    out = []
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for c in r.connections:
            # rosbags names service and action parts pkg/srv/msg/Name: alias the ROS name.
            if c.msgtype not in r.typestore.fielddefs:
                pkg, kind, name = c.msgtype.split('/')
                r.typestore.register(
                    {c.msgtype: r.typestore.fielddefs[f'{pkg}/{kind}/msg/{name}']})
        for c, t, raw in r.messages():
            out.append((c.topic, c.msgtype, r.deserialize(raw, c.msgtype)))
    return out


def plan_topic_goal(ros_node, node, names, state, goal, timeout=60):
    """Publish /joint_states (``state``) at 50 Hz, then ``goal`` on ~/goal, and wait for the
    node's next trajectory (``node['trajectories']``: the two_link_node fixture's)."""
    from sensor_msgs.msg import JointState
    js_pub = ros_node.create_publisher(JointState, '/joint_states', 10)
    goal_pub = ros_node.create_publisher(JointState, '/riemannian_planner/goal', 10)
    stop = threading.Event()

    def publish_states():
        while not stop.is_set():
            js_pub.publish(state)
            time.sleep(0.02)

    th = threading.Thread(target=publish_states, daemon=True)
    th.start()
    try:
        time.sleep(1.0)
        before = len(node['trajectories'])
        goal_pub.publish(JointState(name=names, position=goal))
        assert wait_for(lambda: len(node['trajectories']) > before, timeout)
        node['plans'] += 1
    finally:
        stop.set()
        th.join()


def mount(*args):
    """``mount`` with these arguments (the completed process)."""
    return subprocess.run(['mount', *args], capture_output=True, text=True)


def fill_disk(directory):
    """Fill the file system of ``directory`` up (a file ``filler`` there takes the space)."""
    chunk = b'\0' * 65536
    with open(directory / 'filler', 'wb') as f:
        try:
            while True:
                f.write(chunk)
                f.flush()
        except OSError:
            pass
    try:
        os.truncate(directory / 'filler', os.path.getsize(directory / 'filler'))
    except OSError:
        pass
