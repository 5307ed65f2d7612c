"""The node's health on /diagnostics: published every second and on a change, with the lifecycle
state, the model, the compile stage, the queue and last plan, worker restarts and the plan log's
state (a 2 MiB tmpfs filled up and emptied again)."""
import os
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from riemannian_planner.ros import diagnostics
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import (ros_client_node, NodeProcess, connected_client, fill_disk,
                         two_link_params, unknown_transition, wait_for)
from test_node import call, request

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
PARTS = ('lifecycle', 'compiled functions', 'planning', 'worker', 'plan log')


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_diagnostics', 216 + os.getpid() % 15) as node:
        yield node


class Monitor:
    """What a robot monitor sees: every DiagnosticArray on /diagnostics, with its arrival."""

    def __init__(self, ros):
        self.arrays = []
        self._lock = threading.Lock()
        ros.create_subscription(DiagnosticArray, '/diagnostics', self._on, 50)

    def _on(self, msg):
        with self._lock:
            self.arrays.append((time.monotonic(), msg))

    def latest(self, part):
        """The newest status of ``part`` (a status name ends with it), or None."""
        with self._lock:
            arrays = list(self.arrays)
        for _, array in reversed(arrays):
            for s in array.status:
                if s.name == f'riemannian_planner: {part}':
                    return s
        return None

    def mark(self) -> int:
        """Where the arrays from now on start (for :meth:`wait`)."""
        return len(self.arrays)

    def wait(self, part, predicate, timeout=30.0, since=None):
        """The first status of ``part`` (from ``since``, a :meth:`mark`; default now) for
        which ``predicate`` holds, and its arrival time."""
        start = len(self.arrays) if since is None else since
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                arrays = self.arrays[start:]
            for t, array in arrays:
                for s in array.status:
                    if s.name == f'riemannian_planner: {part}' and predicate(s):
                        return t, s
            time.sleep(0.02)
        raise AssertionError(f'no {part} status as expected; the last: {self.latest(part)}')


def values(status):
    return {kv.key: kv.value for kv in status.values}


def test_health_published_every_second_with_the_model_and_state(tmp_path, ros):
    monitor = Monitor(ros)
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs')
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        assert call(client, request()).success
        # (a change after the plan is published at once: 1.5 s for those under load; at 0.5 s
        # a CI run saw an array inside the idle window, 0.39 s after the periodic one before
        # it; which change it was is not known)
        time.sleep(1.5)
        n0 = len(monitor.arrays)
        time.sleep(4.0)  # idle: only the periodic arrays
        periodic = monitor.arrays[n0:]
        assert 3 <= len(periodic) <= 6, len(periodic)
        # Once a second by the node's stamps: none missed, and no extra one (an extra array
        # in the idle window brings the mean gap to 0.8 s or below). A single array may go
        # out late on a loaded machine: a CI run saw arrival gaps of 0.55, 1.75, 0.25 and
        # 1.13 s (one array 0.75 s late, the next on time), so the gaps one by one are not
        # the test.
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in periodic]
        gaps = [b - a for a, b in zip(stamps, stamps[1:])]
        why = (gaps, [[(s.level, s.message) for s in m.status] for _, m in periodic])
        assert max(gaps) < 2.0, why
        assert 0.8 < sum(gaps) / len(gaps) < 1.25, why
        array = periodic[-1][1]
        assert [s.name for s in array.status] == [f'riemannian_planner: {p}' for p in PARTS]
        assert all(s.hardware_id == 'two_link' for s in array.status)
        assert all(s.level == OK for s in array.status), [(s.name, s.message)
                                                          for s in array.status]
        life = values(array.status[0])
        assert life['state'] == 'active' and life['robot'] == 'two_link'
        assert life['joints'] == 'joint1,joint2'
        compiled = values(array.status[1])
        assert compiled['stage'] == 'interpreted'  # RIEMANNIAN_PLANNER_COMPILE=off (conftest)
        planning = values(array.status[2])
        assert planning['queue_length'] == '0' and planning['planning'] == 'false'
        assert int(planning['plans']) >= 1 and planning['last_plan_result'] == 'SUCCESS (1)'
        assert planning['last_plan_time'].startswith(time.strftime('%Y-', time.gmtime()))
        # The warm-up requests named an unknown joint: the last error says so.
        assert 'START_STATE_INVALID (-26)' in planning['last_error'], planning
        assert '__warmup__' in planning['last_error']
        assert values(array.status[3]) == {'alive': 'true', 'restarts': '0'}
        assert values(array.status[4])['state'] == 'writing'
        # A request whose plan fails: the planning status changes at once (not a second later).
        mark = monitor.mark()
        bad = call(client, request(duration=-1.0))
        t_answer = time.monotonic()
        assert not bad.success
        t, status = monitor.wait('planning', lambda s: 'INVALID_REQUEST' in s.message,
                                 since=mark)
        assert t - t_answer < 0.5, t - t_answer
        assert 'INVALID_REQUEST (-100)' in values(status)['last_error']
    finally:
        proc.kill()


def test_the_log_disk_filling_up_and_emptying_shows_in_diagnostics(tmp_path, small_disk, ros):
    monitor = Monitor(ros)
    # Every plan fills a file past log_max_bytes (as in test_node_faults): no file stays open.
    params = two_link_params(tmp_path / 'params.yaml', small_disk / 'logs', samples=300,
                             log_max_bytes=10_000)
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        assert call(client, request()).success
        _, status = monitor.wait('plan log', lambda s: values(s)['state'] == 'writing')
        assert status.level == OK and str(small_disk) in status.message
        fill_disk(small_disk)
        mark = monitor.mark()
        assert call(client, request()).success  # planning goes on
        t_answer = time.monotonic()
        t, status = monitor.wait('plan log', lambda s: s.level == WARN, since=mark)
        assert t - t_answer < 0.5, t - t_answer   # on the change, not at the next second
        assert 'plan logging stopped' in status.message
        assert 'No space left on device' in status.message
        v = values(status)
        assert v['state'] == 'stopped' and v['plans_not_logged'] == '1'
        assert v['error'] == 'No space left on device'
        # The other statuses stay OK: a full disk does not stop the planner.
        life = monitor.latest('lifecycle')
        assert life.level == OK and values(life)['state'] == 'active'
        os.unlink(small_disk / 'filler')
        time.sleep(1.1)  # past the log's retry interval
        mark = monitor.mark()
        assert call(client, request()).success
        t_answer = time.monotonic()
        t, status = monitor.wait('plan log', lambda s: s.level == OK, since=mark)
        assert t - t_answer < 0.5, t - t_answer
        assert 'plan logging resumed' in status.message
        v = values(status)
        assert v['state'] == 'resumed' and v['resumptions'] == '1' and v['error'] == ''
        assert v['file'].startswith(str(small_disk)) and os.path.isfile(v['file'])
    finally:
        proc.kill()


def test_worker_restarts_appear_in_diagnostics(tmp_path, ros):
    monitor = Monitor(ros)
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs')
    # The first job (a warm-up request) ends the worker thread (SystemExit); the supervisor
    # answers it and starts a new worker.
    proc = NodeProcess(params, tmp_path / 'node.log',
                       env={'RIEMANNIAN_PLANNER_FAULTS': 'raise=worker'})
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        # (a status sampled between the old worker's end and the new one's start says
        # restarts 1 and not alive: CI at f40773f saw one, ERROR; the new worker must follow)
        _, status = monitor.wait('worker', lambda s: values(s)['restarts'] == '1' and
                                 values(s)['alive'] == 'true', 15)
        assert status.level == OK and values(status)['alive'] == 'true'
        assert 'restarted 1 times' in status.message
        assert call(client, request()).success  # the new worker serves
        time.sleep(1.5)
        assert values(monitor.latest('worker')) == {'alive': 'true', 'restarts': '1'}
        planning = values(monitor.latest('planning'))
        assert 'CRASH (-29)' in planning['last_error'] and 'worker died' in planning['last_error']
    finally:
        proc.kill()


def test_lifecycle_states_and_the_compile_stages_in_diagnostics(tmp_path, ros):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    monitor = Monitor(ros)
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', autostart=False)
    # Compiled functions (the production path), on a cache of its own (empty): the quick
    # build before the first plan, the vector code after it, each shown when it is installed;
    # configured again on that cache, the vector code at once (Problem.install_cached_build).
    proc = NodeProcess(params, tmp_path / 'node.log', env={
        'RIEMANNIAN_PLANNER_COMPILE': 'sync', 'RIEMANNIAN_PLANNER_CACHE': str(tmp_path / 'cache')})
    try:
        _, status = monitor.wait('lifecycle', lambda s: True)
        assert values(status)['state'] == 'unconfigured' and status.level == OK
        assert status.hardware_id == '' and 'no robot model' in status.message
        assert monitor.latest('worker').level == OK  # no worker expected yet
        change, _ = connected_client(ros, ChangeState, '/riemannian_planner/change_state', proc,
                                     warmup=unknown_transition)

        def set_state(label):
            fut = change.call_async(ChangeState.Request(transition=Transition(label=label)))
            assert wait_for(fut.done, 300) and fut.result().success, label

        set_state('configure')
        _, status = monitor.wait('lifecycle', lambda s: values(s)['state'] == 'inactive')
        assert status.level == OK and 'refused' in status.message  # inactive: no WARN
        assert status.hardware_id == 'two_link'
        compiled = monitor.latest('compiled functions')
        # The two-link arm's functions are small: its quick build is the optimised build; the
        # vector code waits for the first plan.
        assert values(compiled)['stage'] == 'optimised build', compiled
        assert values(compiled)['building'] == 'true'
        set_state('activate')
        monitor.wait('lifecycle', lambda s: values(s)['state'] == 'active')
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        # The vector code is installed between plans: plan until it is, and built whole.
        end = time.monotonic() + 240
        while values(monitor.latest('compiled functions'))['stage'] != 'vector code' or \
                values(monitor.latest('compiled functions'))['building'] != 'false':
            assert time.monotonic() < end, monitor.latest('compiled functions')
            assert call(client, request()).success
            time.sleep(1.0)
        status = monitor.latest('compiled functions')
        assert status.level == OK and status.message == 'vector code'
        set_state('deactivate')
        _, status = monitor.wait('lifecycle', lambda s: values(s)['state'] == 'inactive')
        set_state('cleanup')
        _, status = monitor.wait('lifecycle', lambda s: values(s)['state'] == 'unconfigured')
        assert values(monitor.latest('compiled functions'))['stage'] == ''
        set_state('configure')
        monitor.wait('lifecycle', lambda s: values(s)['state'] == 'inactive')
        compiled = monitor.wait('compiled functions', lambda s: values(s)['stage'] != '')[1]
        assert values(compiled)['stage'] == 'vector code', compiled
    finally:
        proc.kill()


def _health(**kw):
    base = dict(node='riemannian_planner', state='active', configured=True, robot='ur5',
                joints=('a', 'b'), stage='quick build', worker_alive=True)
    base.update(kw)
    return diagnostics.Health(**base)


def _levels(h):
    return {s.name.split(': ', 1)[1]: (s.level, s.message) for s in diagnostics.statuses(h)}


def test_levels_follow_the_ros_conventions():
    assert all(level == OK for level, _ in _levels(_health()).values())
    dead = _levels(_health(worker_alive=False, restarts=2))['worker']
    assert dead[0] == ERROR and 'not restarted' in dead[1]
    stopped = _levels(_health(log_failed=True, log_error='No space left on device',
                              log_missed=3))['plan log']
    assert stopped[0] == WARN and 'logging stopped' in stopped[1] and '3 plan(s)' in stopped[1]
    inactive = _levels(_health(state='inactive'))
    assert all(level == OK for level, _ in inactive.values())
    assert inactive['lifecycle'][1].startswith('inactive')
    unconfigured = _levels(_health(state='unconfigured', configured=False, robot='',
                                   worker_alive=False))
    assert all(level == OK for level, _ in unconfigured.values()), unconfigured
    failed = _levels(_health(state='unconfigured', configured=False,
                             configure_error='URDF file not found: x.urdf'))['lifecycle']
    assert failed[0] == ERROR and 'x.urdf' in failed[1]
    compiler = _levels(_health(stage='interpreted', compile_error='gcc failed'))
    assert compiler['compiled functions'][0] == WARN
