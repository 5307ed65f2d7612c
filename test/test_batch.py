"""Batch planning (riemannian_planner.batch, riemannian-batch): 200 requests on 2 worker
processes, all answered in input order with their failures; a worker killed mid-batch; a
LocalCluster given as the scheduler; requests from a node's MCAP log; the MCAP output read by
rosbags and by mcap's own reader; examples/batch.py."""
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from riemannian_planner import batch
from riemannian_planner.batch import BatchFileError, make_requests, read_requests, run_batch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(sys.prefix, 'bin')
ENV = {**os.environ, 'RIEMANNIAN_PLANNER_COMPILE': 'off'}
# Cheap requests: the bundled two-link arm, local search, the unconstrained optimum on 20
# samples (about 0.08 s a plan here, interpreted).
DEFAULTS = dict(urdf='two_link', search='local', enforce_limits=False, samples=20)
WRONG_COUNT, OUTSIDE = 7, 23   # i % 40: a start of 3 joints; a goal outside the limits


def motions(n):
    """n two-link requests, durations 1-2 s; 1 in 20 invalid (see WRONG_COUNT, OUTSIDE)."""
    out = []
    for i in range(n):
        r = dict(id=f'm{i:03d}', start=[1.5708 + 0.3 * math.sin(i), -2.3562 + 0.2 * math.cos(i)],
                 goal=[2.3562 + 0.3 * math.cos(0.7 * i), -2.3562 + 0.5 * math.sin(1.3 * i)],
                 duration=1.0 + (i % 11) / 10)
        if i % 40 == WRONG_COUNT:
            r['start'] = [0.1, 0.2, 0.3]
        if i % 40 == OUTSIDE:
            r['goal'] = [50.0, 0.0]
        out.append(r)
    return out


def write_jsonl(path, items):
    with open(path, 'w') as f:
        f.write('# two-link motions\n\n')
        for item in items:
            f.write(json.dumps(item) + '\n')
    return str(path)


def check_answers(records, n):
    """Every request answered once, in input order; exactly the invalid ones failed."""
    assert [r['index'] for r in records] == list(range(n))
    assert [r['id'] for r in records] == [f'm{i:03d}' for i in range(n)]
    for i, r in enumerate(records):
        if i % 40 == WRONG_COUNT:
            assert not r['success'] and r['error']['type'] == 'InvalidRequest', r
            assert 'start has 3 values' in r['error']['message']
        elif i % 40 == OUTSIDE:
            assert not r['success'] and r['error']['type'] == 'NotWithinLimits', r
        else:
            assert r['success'] and r['error'] is None, r
            assert r['duration'] == pytest.approx(1.0 + (i % 11) / 10)
            assert len(r['t']) == len(r['q']) == 20 and r['cost'] > 0
            assert r['q'][0] == pytest.approx(motions(i + 1)[i]['start'], abs=1e-6)


def test_request_file_errors_name_their_line(tmp_path):
    path = write_jsonl(tmp_path / 'r.jsonl', [dict(start=[0, 0], goal=[1, 1]),
                                              dict(start=[0, 0], goal=[1, 1], speed=2)])
    with pytest.raises(BatchFileError, match=r'r\.jsonl:4: unknown key\(s\) speed'):
        read_requests(path)
    (tmp_path / 'bad.jsonl').write_text('{"start": [0, 0], "goal": [1, 1]}\n[1, 2]\n')
    with pytest.raises(BatchFileError, match=r'bad\.jsonl:2: a request is a JSON object'):
        read_requests(str(tmp_path / 'bad.jsonl'))
    (tmp_path / 'nojson.jsonl').write_text('{"start": [0, 0]\n')
    with pytest.raises(BatchFileError, match=r'nojson\.jsonl:1: not JSON'):
        read_requests(str(tmp_path / 'nojson.jsonl'))
    # Defaults apply where a request is silent; ids default to the index.
    items = [dict(goal=[1, 1]), dict(goal=[1, 1], id='x', cost='acceleration')]
    reqs = read_requests(write_jsonl(tmp_path / 'ok.jsonl', items),
                         dict(cost='torque', urdf='two_link'))
    assert [r.id for r in reqs] == ['0', 'x']
    assert [r.options['cost'] for r in reqs] == ['torque', 'acceleration']
    assert reqs[0].robot() == {'urdf': 'two_link'}
    # In this process (workers=0): a request without a start fails alone.
    records = run_batch(reqs[:1], workers=0)
    assert records[0]['error']['type'] == 'InvalidRequest' and 'no start' in \
        records[0]['error']['message']


def test_obstacles_are_held(tmp_path):
    """A request's obstacles, in this process: in the goal's way, far away, and on a robot
    without collision geometry."""
    from riemannian_planner.collision_figures import two_link_with_collisions
    base = dict(urdf=two_link_with_collisions(), search='local', start=[math.pi / 2,
                -3 * math.pi / 4], goal=[3 * math.pi / 4, -3 * math.pi / 4], duration=2.0)

    def ball(*position):
        return [dict(id='ball', shapes=[dict(type='sphere', dimensions=[0.1],
                                             position=list(position))])]
    # link2's frame is at (-0.71, 0, 0.71) at the goal (the arm moves in the x-z plane)
    records = run_batch(make_requests([dict(base, obstacles=ball(-0.71, 0.0, 0.71)),
                                       dict(base, obstacles=ball(0.0, 2.0, 3.0)),
                                       dict(base, urdf='two_link', obstacles=ball(0, 2, 3))]),
                        workers=0)
    assert records[0]['error']['type'] == 'GoalInCollision', records[0]
    assert 'link2 and ball' in records[0]['error']['message']
    assert records[1]['success'], records[1]
    assert records[1]['cost'] == pytest.approx(29.05, rel=1e-3)   # the README's scenario 1
    assert records[2]['error']['type'] == 'InvalidRequest'
    assert 'no <collision> geometry' in records[2]['error']['message']


def test_200_requests_on_2_workers_from_the_command_line(tmp_path):
    n = 200
    requests = write_jsonl(tmp_path / 'requests.jsonl', motions(n))
    out, mcap = tmp_path / 'results.jsonl', tmp_path / 'results.mcap'
    t0 = time.monotonic()
    run = subprocess.run([os.path.join(BIN, 'riemannian-batch'), requests, '--workers', '2',
                          '--urdf', 'two_link', '--search', 'local', '--no-enforce-limits',
                          '--samples', '20', '--output', str(out), '--mcap', str(mcap)],
                         capture_output=True, text=True, env=ENV, timeout=300)
    wall = time.monotonic() - t0
    assert run.returncode == 1, run.stdout + run.stderr   # 1: some requests failed
    assert '200 requests: 190 succeeded, 10 failed' in run.stdout, run.stdout
    assert 'InvalidRequest' in run.stdout and 'NotWithinLimits' in run.stdout
    assert 'workers: 2 processes' in run.stdout
    assert 'Traceback' not in run.stderr
    records = [json.loads(line) for line in out.read_text().splitlines()]
    check_answers(records, n)
    assert len({r['worker'] for r in records}) == 2
    assert all(r['attempts'] == 1 for r in records)
    print(f'200 requests on 2 workers: {wall:.1f} s wall, command line included')

    # The MCAP output, read independently: rosbags (as a ROS 2 bag) ...
    from ros_helpers import rosbags_read
    msgs = rosbags_read(mcap)
    results = [json.loads(m.data) for t, _, m in msgs if t == '/riemannian_batch/result']
    trajectories = [m for t, _, m in msgs if t == '/riemannian_batch/trajectory']
    assert [r['index'] for r in results] == list(range(n))
    assert [r['success'] for r in results] == [r['success'] for r in records]
    assert 't' not in results[0] and results[0]['id'] == 'm000'
    ok = [r for r in records if r['success']]
    assert len(trajectories) == len(ok) == 190
    for traj, r in zip(trajectories, ok):
        assert list(traj.joint_names) == r['joint_names'] == ['joint1', 'joint2']
        np.testing.assert_allclose([list(p.positions) for p in traj.points], r['q'],
                                   rtol=0, atol=1e-12)
        end = traj.points[-1].time_from_start
        assert end.sec + end.nanosec * 1e-9 == pytest.approx(r['duration'], abs=1e-9)
    # ... and mcap's own reader: the two messages of a request share its log time.
    from mcap.reader import make_reader
    with open(mcap, 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        times = {}
        for schema, channel, message in reader.iter_messages():
            times.setdefault(channel.topic, []).append(message.log_time)
    start = times['/riemannian_batch/result'][0]
    assert [t - start for t in times['/riemannian_batch/result']] == list(range(n))
    assert [t - start for t in times['/riemannian_batch/trajectory']] == \
        [r['index'] for r in ok]


def test_a_killed_worker_loses_no_request(tmp_path):
    """riemannian-batch with 2 workers; one SIGKILLed mid-batch (the worker of the 30th result,
    read from the JSONL output as it is written): still 200 results, in order."""
    n = 200
    requests = write_jsonl(tmp_path / 'requests.jsonl', motions(n))
    out = tmp_path / 'results.jsonl'
    proc = subprocess.Popen([os.path.join(BIN, 'riemannian-batch'), requests, '--workers', '2',
                             '--urdf', 'two_link', '--search', 'local', '--no-enforce-limits',
                             '--samples', '20', '--output', str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV)
    killed = None
    try:
        deadline = time.monotonic() + 240
        while killed is None and time.monotonic() < deadline and proc.poll() is None:
            lines = out.read_text().splitlines() if out.exists() else []
            if len(lines) >= 30:
                killed = int(json.loads(lines[29])['worker'].rsplit(':', 1)[1])
                os.kill(killed, signal.SIGKILL)
            time.sleep(0.05)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, 'the batch ended before 30 results'
    assert proc.returncode == 1, stdout + stderr
    assert '200 requests: 190 succeeded, 10 failed' in stdout, stdout
    assert 'retried after a worker died' in stdout
    records = [json.loads(line) for line in out.read_text().splitlines()]
    check_answers(records, n)
    retried = [r for r in records if r['attempts'] > 1]
    assert retried, 'the killed worker held no request'
    for r in retried:   # planned again, elsewhere (the survivor or the restarted worker)
        assert int(r['worker'].rsplit(':', 1)[1]) != killed
    assert not any(r['worker'].endswith(f':{killed}') for r in records[40:])
    # The nanny restarted the killed worker, and the new process planned too.
    assert len({r['worker'] for r in records}) >= 3


def test_a_request_that_kills_every_worker_is_reported_and_the_rest_planned(tmp_path):
    n = 12
    requests = write_jsonl(tmp_path / 'requests.jsonl', motions(n))
    out = tmp_path / 'results.jsonl'
    run = subprocess.run([os.path.join(BIN, 'riemannian-batch'), requests, '--workers', '2',
                          '--urdf', 'two_link', '--search', 'local', '--no-enforce-limits',
                          '--samples', '20', '--output', str(out)], capture_output=True,
                         text=True, env={**ENV, batch.CRASH_ENV: 'm003'}, timeout=300)
    assert run.returncode == 1, run.stdout + run.stderr
    assert f'{n} requests: {n - 2} succeeded, 2 failed' in run.stdout, run.stdout
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r['id'] for r in records] == [f'm{i:03d}' for i in range(n)]
    crashed = records[3]
    assert not crashed['success'] and crashed['error']['type'] == 'KilledWorker', crashed
    assert crashed['attempts'] == batch.ALLOWED_FAILURES + 1 and crashed['worker'] is None
    assert [r['success'] for r in records if r['id'] != 'm003'] == \
        [i != WRONG_COUNT for i in range(n) if i != 3]


def _threads(dask_worker=None):
    import threadpoolctl
    return dict(omp=os.environ.get('OMP_NUM_THREADS'),
                openblas=os.environ.get('OPENBLAS_NUM_THREADS'),
                nthreads=dask_worker.state.nthreads,
                blas=[p['num_threads'] for p in threadpoolctl.threadpool_info()
                      if p['user_api'] == 'blas'])


def _planners(dask_worker=None):
    """The ids of a worker process's planners."""
    from riemannian_planner import batch as worker_batch
    return sorted(id(p) for p in worker_batch._PLANNERS.values())


def test_a_local_cluster_as_the_scheduler(tmp_path):
    cluster = batch.local_cluster(2)
    try:
        # Threads inside the workers: one task thread, OpenMP and OpenBLAS at one thread.
        from distributed import Client
        with Client(cluster) as client:
            info = client.run(_threads)
        assert len(info) == 2
        for worker in info.values():
            assert worker['nthreads'] == 1 and worker['omp'] == '1', worker
            assert worker['openblas'] == '1' and set(worker['blas']) <= {1}, worker
        n = 40
        requests = make_requests(motions(n), DEFAULTS)
        records = run_batch(requests, scheduler=cluster.scheduler_address)
        check_answers(records, n)
        workers = {r['worker'] for r in records}
        pids = {int(w.rsplit(':', 1)[1]) for w in workers}
        with Client(cluster) as client:
            assert pids == set(client.run(os.getpid).values())
        # The same cluster again: the workers kept their planners (no model build). (Asked
        # of the workers, not timed: a wall time under 1 s failed once on a loaded machine.)
        with Client(cluster) as client:
            kept = client.run(_planners)
        again = run_batch(requests[:4], scheduler=cluster.scheduler_address)
        assert [r['id'] for r in again] == [r['id'] for r in records[:4]]
        assert all(r['success'] for r in again)
        with Client(cluster) as client:
            assert client.run(_planners) == kept
        assert all(len(ids) == 1 for ids in kept.values()), kept
    finally:
        cluster.close()


def _node_log(path):
    """A plan log as the node writes it: robot description and parameters first, then two
    service plans (request and response events)."""
    import yaml
    from sensor_msgs.msg import JointState
    from service_msgs.msg import ServiceEventInfo
    from std_msgs.msg import String
    from riemannian_planner.model import bundled_urdf
    from riemannian_planner.ros.recording import PlanLog
    from riemannian_planner_interfaces.srv import PlanTrajectory
    with open(os.path.join(ROOT, 'config', 'planner.yaml')) as f:
        params = yaml.safe_load(f)['riemannian_planner']['ros__parameters']
    params.update(planning_joints=['joint1', 'joint2'], locked_joint_names=[''],
                  locked_joint_positions=[0.0], search='local', samples=20)
    urdf = open(bundled_urdf('two_link')).read()
    log = PlanLog(str(path.parent), 'riemannian_planner', 10 ** 8, path=str(path))
    now = time.time_ns()
    names = ['joint1', 'joint2']
    log.write_plan([('/riemannian_planner/robot_description', 'std_msgs/msg/String',
                     String(data=urdf), now),
                    ('/riemannian_planner/parameters', 'std_msgs/msg/String',
                     String(data=yaml.safe_dump({'riemannian_planner': {
                         'ros__parameters': params}})), now)])
    topic = '/riemannian_planner/plan/_service_event'
    event = 'riemannian_planner_interfaces/srv/PlanTrajectory_Event'
    for seq, (goal, duration) in enumerate((([2.3562, -2.3562], 2.0),
                                            ([2.0, -2.0], 1.5), ([2.0, -2.0, 1.0], 1.0)), 1):
        req = PlanTrajectory.Request(duration=duration, cost='', search='')
        req.start = JointState(name=names, position=[1.5708, -2.3562])
        req.goal = JointState(name=names + ['extra'][:len(goal) - 2], position=goal)
        ev1 = PlanTrajectory.Event()
        ev1.info = ServiceEventInfo(event_type=ServiceEventInfo.REQUEST_RECEIVED,
                                    sequence_number=seq)
        ev1.request.append(req)
        ev2 = PlanTrajectory.Event()
        ev2.info = ServiceEventInfo(event_type=ServiceEventInfo.RESPONSE_SENT,
                                    sequence_number=seq)
        ev2.response.append(PlanTrajectory.Response(success=True, duration=duration))
        log.write_plan([(topic, event, ev1, now + 2 * seq), (topic, event, ev2,
                                                             now + 2 * seq + 1)])
    log.close()
    return str(path)


def test_requests_from_a_node_log(tmp_path):
    from riemannian_planner.ros.batch import requests_from_log
    path = _node_log(tmp_path / 'plans.mcap')
    logged = requests_from_log(path)
    assert [r['id'] for r in logged] == ['plans.mcap:0:service', 'plans.mcap:1:service',
                                         'plans.mcap:2:service']
    assert logged[0]['urdf'].lstrip().startswith('<') and logged[0]['joints'] == ['joint1',
                                                                                  'joint2']
    assert logged[1]['goal'] == {'joint1': 2.0, 'joint2': -2.0}
    assert logged[1]['duration'] == 1.5 and logged[1]['search'] == 'local'
    # The command line on the log, in this process: the third request names a joint the robot
    # does not have and fails alone.
    out = tmp_path / 'replanned.jsonl'
    run = subprocess.run([os.path.join(BIN, 'riemannian-batch'), path, '--workers', '0',
                          '--output', str(out), '--table', '-q'], capture_output=True,
                         text=True, env=ENV, timeout=300)
    assert run.returncode == 1, run.stdout + run.stderr
    assert '3 requests: 2 succeeded, 1 failed' in run.stdout
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r['success'] for r in records] == [True, True, False]
    assert records[2]['error']['type'] == 'InvalidRequest' and 'extra' in \
        records[2]['error']['message']
    assert records[1]['duration'] == pytest.approx(1.5)
    assert records[1]['q'][-1] == pytest.approx([2.0, -2.0], abs=1e-6)
    assert len(records[0]['t']) == 20   # the logged parameters' samples


def test_the_command_line_refuses_bad_input_and_helps(tmp_path):
    bad = write_jsonl(tmp_path / 'r.jsonl', [dict(start=[0, 0], goal=[1, 1], colour='red')])
    run = subprocess.run([os.path.join(BIN, 'riemannian-batch'), bad], capture_output=True,
                         text=True, env=ENV, timeout=120)
    assert run.returncode == 2 and 'r.jsonl:3: unknown key(s) colour' in run.stderr
    assert 'Traceback' not in run.stderr
    run = subprocess.run([os.path.join(BIN, 'riemannian-batch'), '--help'],
                         capture_output=True, text=True, env=ENV, timeout=120)
    assert run.returncode == 0 and 'examples:' in run.stdout
    assert 'riemannian-batch requests.jsonl --output results.jsonl' in run.stdout


def test_example_runs(tmp_path):
    run = subprocess.run([sys.executable, os.path.join(ROOT, 'examples', 'batch.py'),
                          '--out', str(tmp_path)], capture_output=True, text=True, env=ENV,
                         timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert (tmp_path / 'requests.jsonl').is_file()
    records = [json.loads(line) for line in (tmp_path / 'results.jsonl').read_text()
               .splitlines()]
    assert records and all(r['success'] for r in records if not r['id'].startswith('bad'))
    assert any(not r['success'] for r in records)
    assert 'succeeded' in run.stdout
