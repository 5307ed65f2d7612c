"""The scripts under examples/ run as a user runs them: the library call without ROS, and the
service and action clients against a running node (the action's feedback and its cancel)."""
import os
import subprocess
import sys

import pytest

from ros_helpers import ROOT, ros_client_node, two_link_node

EXAMPLES = os.path.join(ROOT, 'examples')
TWO_LINK = ['--node', 'riemannian_planner', '--joints', 'joint1,joint2',
            '--start', '1.5707963,-2.3561945', '--goal', '2.3561945,-2.3561945']


def _run(script, *args, timeout=300):
    # the environment as it is now: the node fixture has set this module's ROS_DOMAIN_ID
    return subprocess.run([sys.executable, os.path.join(EXAMPLES, script), *args],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, 'RIEMANNIAN_PLANNER_COMPILE': 'off'})


def test_library_example_plans_within_the_limits(tmp_path):
    csv = tmp_path / 'plan.csv'
    run = _run('plan_without_ros.py', '--csv', str(csv))
    assert run.returncode == 0, run.stdout + run.stderr
    out = run.stdout
    assert 'with every limit held: cost' in out and 'certified True' in out
    held = float(out.split('with every limit held: cost ')[1].split(',')[0])
    free = float(out.split('without limits: cost ')[1].split(',')[0])
    assert free < held   # holding the limits costs effort
    # every printed peak velocity is within its limit (the limits were held)
    for line in out.splitlines():
        if 'peak velocity' in line and '(limit' in line:
            v = float(line.split('peak velocity')[1].split('rad/s')[0])
            vmax = float(line.split('(limit')[1].split(')')[0])
            assert v <= vmax * (1 + 1e-6), line
    rows = csv.read_text().splitlines()
    assert rows[0].startswith('t,q0,q1,q2,v0') and len(rows) > 50


@pytest.fixture(scope='module')
def node(tmp_path_factory):
    with ros_client_node('test_examples', 60 + os.getpid() % 13) as ros:
        with two_link_node(tmp_path_factory.mktemp('examples'), ros) as info:
            yield info


def test_service_client_example(node):
    run = _run('service_client.py', *TWO_LINK, '--duration', '2', timeout=180)
    assert run.returncode == 0, run.stdout + run.stderr + node['proc'].output()[-2000:]
    assert 'planned:' in run.stdout and 'joint1, joint2' in run.stdout


def test_action_client_example_shows_feedback(node):
    run = _run('action_client.py', *TWO_LINK, '--duration', '2', timeout=180)
    assert run.returncode == 0, run.stdout + run.stderr
    assert 'planned:' in run.stdout
    assert 'feedback:' in run.stdout


def test_action_client_example_cancels(node):
    # 300 s: thousands of segments, seconds of planning; the cancel after 1 s must end it.
    run = _run('action_client.py', *TWO_LINK, '--duration', '300', '--cancel-after', '1',
               timeout=180)
    assert run.returncode == 3, run.stdout + run.stderr
    assert 'cancelling after' in run.stdout and 'canceled:' in run.stdout
