"""Killing the node mid-plan: what it logged stays readable; the next run recovers it."""
import glob
import os
import signal
import time

import pytest

from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import (ros_client_node, NodeProcess, connected_client, rosbags_read,
                         two_link_params, wait_for)
from test_node import call, request


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_crash', 100 + os.getpid() % 40) as node:
        yield node


def _slow_request():
    # A long duration needs many shooting segments (600), and global search explores: 0.2-0.4 s
    # on this machine.
    return request(duration=60.0, search='global')


def test_sigkill_mid_plan_loses_only_the_plan_in_flight(tmp_path, ros):
    from riemannian_planner.ros.recording import is_finished
    from riemannian_planner.ros.replay import read_log
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs')
    # Every plan takes 3 s longer (fault injection): the third is surely in flight at the kill.
    proc = NodeProcess(params, tmp_path / 'node.log',
                       env={'RIEMANNIAN_PLANNER_FAULTS': 'plan_delay=3'})
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    for _ in range(2):
        assert call(client, request()).success
    slow = client.call_async(_slow_request())
    time.sleep(1.0)
    proc.kill(signal.SIGKILL)
    assert not slow.done()
    files = sorted(glob.glob(str(tmp_path / 'logs' / '*.mcap')))
    assert len(files) == 1 and not is_finished(files[0])
    before = open(files[0], 'rb').read()
    contents = read_log(files[0])  # the streaming reader reads the unfinished file
    done = [p for p in contents.plans if '__warmup__' not in p.answer.message]
    assert [p.source for p in done] == ['service', 'service']
    assert all(p.answer.success for p in done)
    # Restart: a new file; the old one is untouched and gets a finished copy rosbags reads.
    proc2 = NodeProcess(params, tmp_path / 'node2.log')
    try:
        assert wait_for(lambda: 'ready:' in proc2.output(), 60), proc2.output()
        # A fresh client: the old one may still match the killed server in the DDS graph.
        client2, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc2)
        assert call(client2, request()).success
        recovered = files[0][:-5] + '.recovered.mcap'
        assert wait_for(lambda: os.path.exists(recovered), 10), proc2.output()
    finally:
        proc2.kill()
    assert open(files[0], 'rb').read() == before
    statuses = [m for t, _, m in rosbags_read(recovered) if t.endswith('/status')]
    assert len([s for s in statuses if '__warmup__' not in s.message]) == 2
    new = [f for f in glob.glob(str(tmp_path / 'logs' / '*.mcap'))
           if f != files[0] and not f.endswith('.recovered.mcap')]
    assert len(new) == 1 and is_finished(new[0])
