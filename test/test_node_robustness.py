"""No request lost, none waiting forever: faults inside the node, robot descriptions of every
kind sent at run time, bursts of concurrent requests, and time limits (issue 15)."""
import math
import os
import threading
import time

import numpy as np
import pytest
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from riemannian_planner.model import bundled_urdf
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import (ros_client_node, description_publisher, NodeProcess, connected_client,
                         no_request, two_link_params, wait_for, write_params)
from test_node import call, request

import urdfs

E = PlanTrajectory.Response


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_robustness', 100 + os.getpid() % 20) as node:
        yield node


def rss_mb(pid: int) -> float:
    """Resident memory of a process and its children (gcc) [MB]."""
    total = 0.0
    pids = [pid]
    try:
        with open(f'/proc/{pid}/task/{pid}/children') as f:
            pids += [int(x) for x in f.read().split()]
    except OSError:
        pass
    for p in pids:
        try:
            with open(f'/proc/{p}/status') as f:
                for line in f:
                    if line.startswith('VmRSS:'):
                        total += int(line.split()[1]) / 1024
        except OSError:
            pass
    return total


def isolated_node(params_file, log_file, name, env=None):
    """The node started as ``name`` (its services under ``/name``, its parameters file keyed by
    it) with its robot_description topic remapped away: the module's other nodes, and the
    descriptions earlier tests latched, run beside it without crosstalk."""
    import yaml
    with open(params_file) as f:
        data = yaml.safe_load(f)
    with open(params_file, 'w') as f:
        yaml.safe_dump({name: data['riemannian_planner']}, f)
    return NodeProcess(params_file, log_file, env=env,
                       extra_args=['-r', f'__node:={name}', '-r',
                                   f'robot_description:=/unused_{os.getpid()}'])


def timed_call(client, req, bound, what=''):
    t0 = time.monotonic()
    r = call(client, req, timeout=bound + 30)
    elapsed = time.monotonic() - t0
    assert elapsed < bound, (what, elapsed, r.solve_time, r.message)
    return r, elapsed


def test_injected_faults_are_each_followed_by_a_normal_plan(tmp_path, ros):
    """An exception in the worker (it dies), in the solver, in the plan logger and in the model
    builder: each is answered or refused, and normal plans succeed after all of them."""
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs')
    proc = NodeProcess(params, tmp_path / 'node.log',
                       env={'RIEMANNIAN_PLANNER_FAULTS': 'raise=worker,solver,logger,model'})
    pub = description_publisher(ros)
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        # The first job (a warm-up) killed the worker; the supervisor answered it and restarted.
        assert wait_for(lambda: 'the planning worker died' in proc.output(), 10), proc.output()
        answers = [call(client, request()) for _ in range(3)]
        crashed = [a for a in answers if a.error_code == E.CRASH]
        assert len(crashed) == 1 and 'InjectedFault: injected fault at solver' in \
            crashed[0].message, [a.message for a in answers]
        assert answers[-1].success and answers[-2].success, [a.message for a in answers]
        assert 'plan log: writing a plan failed (InjectedFault' in proc.output()
        # The model builder raises on the first description; the next one is built.
        continuous = open(bundled_urdf('two_link')).read().replace(
            'type="revolute"', 'type="continuous"')
        pub.publish(String(data=continuous.replace('two_link', 'two_link_a')))
        assert wait_for(lambda: 'new robot_description refused' in proc.output(), 30)
        assert 'InjectedFault: injected fault at model' in proc.output()
        r = call(client, request())
        assert r.success, r.message  # the old model serves
        pub.publish(String(data=continuous))
        assert wait_for(lambda: 'new robot_description: 2 planning joints' in proc.output(), 60)
        r = call(client, request(goal=JointState(name=['joint1', 'joint2'],
                                                 position=[3 * math.pi / 4 - 2 * math.pi,
                                                           -3 * math.pi / 4])))
        assert r.success, r.message
        # continuous now: the goal 2 pi below is reached the short way (the same motion)
        np.testing.assert_allclose(r.trajectory.points[-1].positions,
                                   [3 * math.pi / 4, -3 * math.pi / 4], atol=1e-6)
        # ... unless the node is told to take the goal angle as given
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        setter, _ = connected_client(ros, SetParameters, '/riemannian_planner/set_parameters',
                                     warmup=no_request)
        fut = setter.call_async(SetParameters.Request(parameters=[
            Parameter('continuous_short_way', value=False).to_parameter_msg()]))
        assert wait_for(fut.done, 10) and fut.result().results[0].successful
        r = call(client, request(goal=JointState(name=['joint1', 'joint2'],
                                                 position=[3 * math.pi / 4 - 2 * math.pi,
                                                           -3 * math.pi / 4])))
        assert r.success, r.message
        assert r.trajectory.points[-1].positions[0] == pytest.approx(
            3 * math.pi / 4 - 2 * math.pi, abs=1e-6)
        assert proc.proc.poll() is None
    finally:
        ros.destroy_publisher(pub)
        proc.kill()
    # Nothing logged is lost: every successful plan is in the log.
    from riemannian_planner.ros.replay import read_log
    import glob
    statuses = []
    for f in sorted(glob.glob(str(tmp_path / 'logs' / '*.mcap'))):
        statuses += [p for p in read_log(f).plans if p.answer.success]
    assert len(statuses) >= 3  # one success's log write was the injected logger fault


DESCRIPTIONS = [
    ('continuous unaligned', urdfs.two_joint_arm('continuous', '0.6 0.8 0', 'continuous',
                                                 '0 -1 0'), ('j1', 'j2')),
    ('prismatic', urdfs.two_joint_arm('prismatic', '0 0 -1', 'revolute', '0 1 0'), ('j1', 'j2')),
    ('mimic gripper', urdfs.gripper_arm(), ('j1', 'j2', 'finger_a_joint')),
    ('nan inertia', urdfs.two_joint_arm(l2=dict(iyy='nan')), None),
    ('inverted limits', urdfs.two_joint_arm(j2=dict(lower=1.0, upper=-1.0)), None),
    ('zero masses', urdfs.two_joint_arm(l2=dict(m=0, ixx=0, iyy=0, izz=0)).replace(
        '<mass value="0.2"/>', '<mass value="0"/>').replace(
        'ixx="0.0001" iyy="0.0001" izz="0.0001"', 'ixx="0" iyy="0" izz="0"'), None),
    ('floating (held at its zero pose)', urdfs.two_joint_arm('floating'), ('j2',)),
    ('singular off neutral', urdfs.singular_off_neutral(), None),
    ('chain 7', urdfs.serial_chain(7), tuple(f'j{i}' for i in range(7))),
    ('chain 12', urdfs.serial_chain(12), tuple(f'j{i}' for i in range(12))),
    ('chain 20', urdfs.serial_chain(20), tuple(f'j{i}' for i in range(20))),
    ('chain 30', urdfs.serial_chain(30), None),
    ('chain 50', urdfs.serial_chain(50), None),
]
TIME_LIMIT = 5.0


def _request_for(names, rng):
    n = len(names)
    q0 = np.zeros(n)
    qT = rng.uniform(-0.3, 0.3, n)
    if 'finger_a_joint' in names:
        q0[-1], qT[-1] = 0.01, 0.03
    return request(start=JointState(name=list(names), position=q0.tolist()),
                   goal=JointState(name=list(names), position=qT.tolist()), duration=1.0)


@pytest.mark.slow
def test_robot_descriptions_at_run_time_never_hold_requests_hostage(tmp_path, ros):
    """Each description is sent on the topic and followed at once by a request (answered by
    the old model, within the time limit + 1 s); once the node has installed or refused it,
    a request for it is answered within the limit too, and the valid small arms plan. The
    node's memory (with its compilers) stays bounded."""
    rng = np.random.default_rng(15)
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', time_limit=TIME_LIMIT,
                             planning_joints=[''], search='global')
    proc = NodeProcess(params, tmp_path / 'node.log',
                       env={'RIEMANNIAN_PLANNER_COMPILE': 'sync'})
    pub = description_publisher(ros)
    peak = 0.0
    stop = threading.Event()

    def sample_memory():
        nonlocal peak
        while not stop.wait(0.2):
            peak = max(peak, rss_mb(proc.proc.pid))
    sampler = threading.Thread(target=sample_memory, daemon=True)
    sampler.start()
    current = ('joint1', 'joint2')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        for what, text, names in DESCRIPTIONS:
            before = proc.output().count('new robot_description')
            refused_before = proc.output().count('new robot_description refused')
            pub.publish(String(data=text))
            r, _ = timed_call(client, _request_for(current, rng), TIME_LIMIT + 1.0,
                              f'{what}: during the swap')
            assert r.error_code != E.CRASH, (what, r.message)
            # installed or refused, in bounded time
            assert wait_for(lambda: proc.output().count('new robot_description') > before,
                            180), (what, proc.output()[-3000:])
            out = proc.output()
            if names is None:
                assert out.count('new robot_description refused') > refused_before, what
                r, _ = timed_call(client, _request_for(current, rng), TIME_LIMIT + 1.0,
                                  f'{what}: refused, the old model')
                assert r.error_code != E.CRASH, (what, r.message)
                continue
            current = names
            r, elapsed = timed_call(client, _request_for(names, rng), TIME_LIMIT + 1.0,
                                    f'{what}: installed')
            print(f'{what}: {elapsed:.2f} s, {r.message[:80]}')
            assert r.error_code != E.CRASH, (what, r.message)
            if len(names) <= 3:
                assert r.success, (what, r.message)
                assert list(r.trajectory.joint_names) == list(names)
            assert proc.proc.poll() is None, what
        assert peak < 6000, peak
    finally:
        stop.set()
        ros.destroy_publisher(pub)
        proc.kill()
    print(f'peak node memory with compilers: {peak:.0f} MB')


@pytest.fixture(scope='module')
def burst_node(tmp_path_factory, ros):
    d = tmp_path_factory.mktemp('burst')
    params = two_link_params(d / 'params.yaml', d / 'logs', max_queue=16)
    proc = NodeProcess(params, d / 'node.log', env={'RIEMANNIAN_PLANNER_COMPILE': 'sync'},
                       extra_args=['-r', f'robot_description:=/unused_{os.getpid()}'])
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    yield dict(proc=proc, client=client)
    proc.kill()


def _unique_request(i):
    from test_node import NAMES, Q0, QT
    goal = JointState(name=NAMES, position=[QT[0], QT[1] + 0.002 * i])
    return request(start=JointState(name=NAMES, position=Q0), goal=goal, duration=1.0)


def _check_burst(answers, n, max_queue=16):
    assert len(answers) == n and all(a is not None for a in answers), \
        f'{sum(a is None for a in answers)} of {n} requests were not answered'
    planned = 0
    for i, a in enumerate(answers):
        if a.success:
            planned += 1
            from test_node import QT
            # its own answer: the trajectory ends at its own goal
            np.testing.assert_allclose(a.trajectory.points[-1].positions,
                                       [QT[0], QT[1] + 0.002 * i], atol=1e-6)
        else:
            assert a.error_code == E.PLANNING_FAILED and a.message.startswith('busy'), a.message
    assert planned >= max_queue + 1, planned  # at least one running and a full queue
    return planned


@pytest.mark.parametrize('n,clients', [(24, 24), (50, 50), (50, 1), (100, 1), (100, 10)])
def test_bursts_are_answered_in_full_each_with_its_own_answer(burst_node, ros, n, clients):
    # The clients keep a response history as deep as the burst, as a client sending bursts
    # should: DDS hands every response of the service to every client's reader, whose default
    # depth of 10 overflows in a loaded test process (the node paces its answers 20 ms apart
    # for default clients, which made them safe on an idle machine only).
    depth = 1000
    extra = {'qos_profile': QoSProfile(depth=depth)}
    pool = [ros.create_client(PlanTrajectory, '/riemannian_planner/plan', **extra)
            for _ in range(clients)]
    for c in pool:
        assert c.wait_for_service(timeout_sec=10)
    # New clients' response readers must be matched by the server before the burst: DDS drops
    # the response to a request sent earlier (see ros_helpers.connected_client).
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not all(c.service_is_ready() for c in pool):
        time.sleep(0.05)
    time.sleep(1.0 if clients > 1 else 0.0)
    futures = [pool[i % clients].call_async(_unique_request(i)) for i in range(n)]
    wait_for(lambda: all(f.done() for f in futures), 120)
    answers = [f.result() if f.done() else None for f in futures]
    missing = [i for i, a in enumerate(answers) if a is None]
    assert not missing, (f'unanswered: {missing}', burst_node['proc'].output()[-2000:])
    planned = _check_burst(answers, n)
    print(f'burst of {n} from {clients} clients: {planned} planned, {n - planned} busy')
    for c in pool:
        ros.destroy_client(c)


def test_an_action_burst_is_answered_in_full(burst_node, ros):
    from rclpy.action import ActionClient
    from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
    deep = QoSProfile(depth=1000)  # as deep as the burst (see the service bursts above)
    client = ActionClient(ros, PlanAction, '/riemannian_planner/plan_trajectory',
                          goal_service_qos_profile=deep, result_service_qos_profile=deep)
    assert client.wait_for_server(timeout_sec=10)
    n = 50
    goals = []
    for i in range(n):
        r = _unique_request(i)
        goals.append(client.send_goal_async(PlanAction.Goal(start=r.start, goal=r.goal,
                                                            duration=r.duration)))
    assert wait_for(lambda: all(g.done() for g in goals), 60)
    handles = [g.result() for g in goals]
    assert all(h.accepted for h in handles)
    results = [h.get_result_async() for h in handles]
    assert wait_for(lambda: all(r.done() for r in results), 120), \
        sum(not r.done() for r in results)
    _check_burst([r.result().result for r in results], n)
    client.destroy()


def test_max_queue_zero_still_plans_when_idle(tmp_path, ros):
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', max_queue=0)
    proc = isolated_node(params, tmp_path / 'node.log', 'rp_queue0')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/rp_queue0/plan', proc)
        for i in range(3):
            r = call(client, _unique_request(i))
            assert r.success, r.message
        futures = [client.call_async(_unique_request(i)) for i in range(5)]
        assert wait_for(lambda: all(f.done() for f in futures), 60)
        answers = [f.result() for f in futures]
        assert sum(a.success for a in answers) >= 1
        assert all(a.success or a.message.startswith('busy') for a in answers)
    finally:
        proc.kill()


PAPER_UR5 = dict(start=[0.1, 0.1, math.pi / 2], goal=[math.pi / 2, -1.0, 1.0])
UR5_ARM = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']


@pytest.mark.slow
def test_duration_zero_answers_within_its_time_limit(tmp_path, ros):
    """The duration search on the paper's UR5 request, under time limits from 0.5 to 30 s,
    and a fixed-duration global search under a short limit: each answer within limit + 1 s."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    params = write_params(tmp_path / 'params.yaml', log_dir=str(tmp_path / 'logs'),
                          robot_description_timeout=0.0)
    # Remapped: the descriptions earlier tests of this module latched must not reach it.
    proc = isolated_node(params, tmp_path / 'node.log', 'rp_duration',
                         env={'RIEMANNIAN_PLANNER_COMPILE': 'sync'})
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/rp_duration/plan', proc)
        setter, _ = connected_client(ros, SetParameters, '/rp_duration/set_parameters',
                                     warmup=no_request)
        req = request(start=JointState(name=UR5_ARM, position=PAPER_UR5['start']),
                      goal=JointState(name=UR5_ARM, position=PAPER_UR5['goal']), duration=0.0)
        for limit in (0.5, 1.0, 3.0, 10.0, 30.0):
            fut = setter.call_async(SetParameters.Request(
                parameters=[Parameter('time_limit', value=limit).to_parameter_msg()]))
            assert wait_for(fut.done, 10) and fut.result().results[0].successful
            r, elapsed = timed_call(client, req, limit + 1.0)
            print(f'duration 0, time limit {limit} s: {elapsed:.2f} s, success {r.success}, '
                  f'duration {r.duration:.3f}, {r.message[:120]}')
            assert r.success or r.error_code == E.TIMED_OUT, r.message
            if not r.success and r.duration > 0:
                assert 'shortest feasible duration found so far' in r.message
        # The action, with the duration search, under a 1 s limit.
        from rclpy.action import ActionClient
        from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
        fut = setter.call_async(SetParameters.Request(
            parameters=[Parameter('time_limit', value=1.0).to_parameter_msg()]))
        assert wait_for(fut.done, 10) and fut.result().results[0].successful
        action = ActionClient(ros, PlanAction, '/rp_duration/plan_trajectory')
        assert action.wait_for_server(timeout_sec=10)
        t0 = time.monotonic()
        goal = action.send_goal_async(PlanAction.Goal(start=req.start, goal=req.goal,
                                                      duration=0.0))
        assert wait_for(goal.done, 10) and goal.result().accepted
        result = goal.result().get_result_async()
        assert wait_for(result.done, 30)
        elapsed = time.monotonic() - t0
        assert elapsed < 1.0 + 1.0, (elapsed, result.result().result.message)
        action.destroy()
        fixed = request(start=req.start, goal=req.goal, duration=2.0, search='global')
        fut = setter.call_async(SetParameters.Request(
            parameters=[Parameter('time_limit', value=0.5).to_parameter_msg()]))
        assert wait_for(fut.done, 10) and fut.result().results[0].successful
        for _ in range(3):
            timed_call(client, fixed, 0.5 + 1.0)
    finally:
        proc.kill()


def test_replay_reproduces_the_logged_parameters_and_reports_rows_it_cannot_replan(tmp_path,
                                                                                   ros):
    """A node whose parameters differ from config/planner.yaml (every joint planned, as with no
    parameters file): replay without --params-file plans with the logged ones; a plan the
    current code cannot re-plan is a row of the table, not an abort of the rest."""
    import glob
    import subprocess
    import sys
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', planning_joints=[''])
    proc = isolated_node(params, tmp_path / 'node.log', 'rp_replay')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/rp_replay/plan', proc)
        for i in range(3):
            assert call(client, _unique_request(i)).success
    finally:
        proc.kill()
    files = sorted(glob.glob(str(tmp_path / 'logs' / '*.mcap')))
    replay = os.path.join(sys.prefix, 'bin', 'riemannian-replay')
    out = subprocess.run([replay, *files], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert ' 0 failed' in out.stdout and out.stdout.count(' ok\n') >= 3, out.stdout
    # With parameters that plan a joint the robot lacks in the request: each plan is a
    # failed row with its reason, and the table is printed in full.
    other = write_params(tmp_path / 'other.yaml', planning_joints=['joint1'],
                         locked_joint_names=['joint2'], locked_joint_positions=[0.5])
    out = subprocess.run([replay, *files, '--params-file', str(other), '--urdf',
                          bundled_urdf('two_link')], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 1, out.stdout + out.stderr
    assert out.stdout.count('success changed') >= 3, out.stdout
