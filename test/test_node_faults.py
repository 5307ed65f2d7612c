"""Faults a running node must survive: a full or read-only log disk, SIGKILL while writing the
log, and results that fail the node's own checks (injected, see riemannian_planner.ros.faults)."""
import glob
import os
import signal
import time

import pytest

from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import (ros_client_node, NodeProcess, connected_client, fill_disk, mount,
                         rosbags_read, two_link_params, wait_for)
from test_node import call, request

E = PlanTrajectory.Response


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_faults', 140 + os.getpid() % 10) as node:
        yield node


def _real(plans):
    return [p for p in plans if '__warmup__' not in p.answer.message]


def test_every_check_failure_inside_the_node_answers_success_false(tmp_path, ros):
    kinds = ['nan', 'times', 'boundary', 'start_velocity', 'limits', 'residual', 'missing',
             'none']
    words = ['non-finite', 'strictly increasing', 'boundary', 'boundary', 'limits', 'residual',
             'no trajectory']
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs')
    proc = NodeProcess(params, tmp_path / 'node.log',
                       env={'RIEMANNIAN_PLANNER_FAULTS': 'corrupt_result=' + ','.join(kinds)})
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        assert 'FAULT INJECTION ACTIVE' in proc.output()
        for kind, word in zip(kinds, words):
            r = call(client, request())
            assert not r.success, kind
            assert r.error_code == E.INVALID_MOTION_PLAN, (kind, r.message)
            assert word in r.message and 'fails a check' in r.message, (kind, r.message)
            assert len(r.trajectory.points) == 0
        r = call(client, request())  # 'none': the same plan, undamaged, goes out
        assert r.success and len(r.trajectory.points) > 0, r.message
    finally:
        proc.kill()


def test_sigkill_while_writing_the_log(tmp_path, ros):
    """A slow disk (4 KiB pieces 50 ms apart) and plans with many samples: the node is killed
    with half a plan's chunk on disk; the file reads up to the last complete plan."""
    from mcap.reader import make_reader
    from riemannian_planner.ros.recording import is_finished
    from riemannian_planner.ros.replay import read_log
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', samples=3000)
    slow = {'RIEMANNIAN_PLANNER_FAULTS': 'log_write_delay=0.05'}
    proc = NodeProcess(params, tmp_path / 'node.log', env=slow)
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    assert call(client, request()).success
    files = glob.glob(str(tmp_path / 'logs' / '*.mcap'))
    assert len(files) == 1
    path = files[0]
    complete = os.path.getsize(path)
    pending = client.call_async(request())
    # The answer goes out after its plan is logged; kill once the chunk is half written.
    assert wait_for(lambda: os.path.getsize(path) > complete + 64 * 1024, 60), proc.output()
    proc.kill(signal.SIGKILL)
    assert not pending.done()
    torn = os.path.getsize(path)
    before = open(path, 'rb').read()
    assert not is_finished(path)
    contents = read_log(path)  # the stream reader: everything up to the torn chunk
    assert contents.error is not None  # and it says where it stopped
    done = _real(contents.plans)
    assert len(done) == 1 and done[0].answer.success
    assert len(done[0].answer.trajectory.points) == 3000
    # The mcap library's indexed reader cannot use an unfinished file; the recovered copy is
    # read by it and by rosbags.
    proc2 = NodeProcess(params, tmp_path / 'node2.log')
    try:
        client2, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc2)
        assert call(client2, request()).success
        recovered = path[:-5] + '.recovered.mcap'
        assert wait_for(lambda: os.path.exists(recovered), 10), proc2.output()
    finally:
        proc2.kill()
    assert open(path, 'rb').read() == before and torn > complete
    with open(recovered, 'rb') as f:
        statuses = [m for _, ch, m in make_reader(f).iter_messages()
                    if ch.topic.endswith('/status')]
    assert len(statuses) >= 1
    bag = [m for t, _, m in rosbags_read(recovered) if t.endswith('/status')]
    assert len([s for s in bag if '__warmup__' not in s.message]) == 1
    new = [f for f in glob.glob(str(tmp_path / 'logs' / '*.mcap'))
           if f != path and not f.endswith('.recovered.mcap')]
    assert len(new) == 1 and is_finished(new[0])


def test_full_and_read_only_log_disk(tmp_path, small_disk, ros):
    from riemannian_planner.ros.replay import read_log
    logs = small_disk / 'logs'
    # Every plan (300 samples, > 10 kB) fills a file past log_max_bytes, so the node holds no
    # file open between plans and the disk can be remounted read-only under it.
    params = two_link_params(tmp_path / 'params.yaml', logs, samples=300, log_max_bytes=10_000)
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        answered = {'written': 0, 'lost': 0}
        for _ in range(2):
            assert call(client, request()).success
            answered['written'] += 1
        # Disk full: planning goes on; the node says once that logging stopped.
        fill_disk(small_disk)
        for _ in range(3):
            r = call(client, request())
            assert r.success, r.message
            answered['lost'] += 1
            time.sleep(0.6)  # past the 1 s retry interval every other plan
        out = proc.output()
        assert out.count('plan logging stopped') == 1, out
        assert 'No space left on device' in out
        # Space again: logging resumes (on a new file).
        os.unlink(small_disk / 'filler')
        time.sleep(1.1)
        assert call(client, request()).success
        answered['written'] += 1
        assert wait_for(lambda: proc.output().count('plan logging resumed') == 1, 5)
        assert '3 plan(s) before this one were not logged' in proc.output()
        # Read-only: the same, once, and back.
        assert mount('-o', 'remount,ro', str(small_disk)).returncode == 0
        for _ in range(2):
            assert call(client, request()).success
            answered['lost'] += 1
        out = proc.output()
        assert out.count('plan logging stopped') == 2 and 'Read-only file system' in out, out
        assert mount('-o', 'remount,rw', str(small_disk)).returncode == 0
        time.sleep(1.1)
        assert call(client, request()).success
        answered['written'] += 1
        assert wait_for(lambda: proc.output().count('plan logging resumed') == 2, 5)
    finally:
        proc.kill()
    # Nothing written before an outage is lost: every file reads, and together they hold
    # exactly the plans answered while the disk could take them.
    files = sorted(glob.glob(str(logs / '*.mcap')))
    assert len(files) == answered['written'], files  # failed attempts left no empty files
    plans = []
    for f in files:
        c = read_log(f)
        plans += _real(c.plans)
        assert c.robot_description, f  # every file replays on its own
    assert len(plans) == answered['written'] and all(p.answer.success for p in plans)
