"""The planning worker's scheduler on its own (no ROS): admission, order, faults, restarts."""
import threading
import time

import pytest

from riemannian_planner.ros.scheduler import Scheduler, WorkerDied

from ros_helpers import wait_for


class Recorder:
    """execute/abort callbacks that record what happened to each job."""

    def __init__(self, gate=None, fail=()):
        self.done, self.aborted, self.order = {}, {}, []
        self.gate, self.fail = gate, set(fail)
        self.lock = threading.Lock()

    def execute(self, job):
        if self.gate is not None:
            self.gate.wait(10)
        if job in self.fail:
            kind = self.fail_kind(job)
            raise kind(f'job {job} failed')
        with self.lock:
            self.done[job] = True
            self.order.append(job)

    def fail_kind(self, job):
        return SystemExit if str(job).startswith('exit') else ValueError

    def abort(self, job, exc):
        with self.lock:
            self.aborted[job] = exc


@pytest.fixture
def make():
    made = []

    def factory(rec, max_queue=16, **kw):
        s = Scheduler(rec.execute, rec.abort, max_queue, supervise_period=0.02, **kw)
        s.start()
        made.append(s)
        return s
    yield factory
    for s in made:
        s.stop()


@pytest.mark.parametrize('max_queue', [0, 1, 16])
def test_a_burst_beyond_the_queue_is_refused_at_once_and_the_rest_planned_in_order(make,
                                                                                   max_queue):
    gate = threading.Event()
    rec = Recorder(gate)
    s = make(rec, max_queue)
    accepted = [j for j in range(100) if s.submit(j)]
    assert len(accepted) == max_queue + 1  # one planning, max_queue waiting
    assert accepted == list(range(max_queue + 1))
    gate.set()
    assert wait_for(lambda: len(rec.done) == len(accepted), 10)
    assert rec.order == accepted and not rec.aborted


def test_max_queue_zero_plans_when_idle(make):
    rec = Recorder()
    s = make(rec, 0)
    for j in range(5):
        assert wait_for(lambda: not s.busy and s.queued == 0, 5)
        assert s.submit(j)
        assert wait_for(lambda: j in rec.done, 5)


def test_a_job_that_raises_is_aborted_and_the_worker_goes_on(make):
    rec = Recorder(fail={1, 3})
    reports = []
    s = make(rec, report=lambda level, msg: reports.append(msg))
    for j in range(5):
        assert s.submit(j)
    assert wait_for(lambda: len(rec.done) + len(rec.aborted) == 5, 10)
    assert sorted(rec.done) == [0, 2, 4]
    assert sorted(rec.aborted) == [1, 3] and isinstance(rec.aborted[1], ValueError)
    assert s.restarts == 0 and any('ValueError' in r for r in reports)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_dead_worker_is_restarted_and_its_job_answered(make):
    gate = threading.Event()
    rec = Recorder(gate, fail={'exit-1'})
    reports = []
    s = make(rec, report=lambda level, msg: reports.append((level, msg)))
    for j in ['a', 'exit-1', 'b', 'c']:
        assert s.submit(j)
    gate.set()
    assert wait_for(lambda: len(rec.done) == 3, 10)
    assert rec.order == ['a', 'b', 'c']  # the waiting requests are served by the new worker
    assert isinstance(rec.aborted['exit-1'], WorkerDied)
    assert s.restarts == 1 and s.alive
    assert any(level == 'error' and 'died' in msg for level, msg in reports)


def test_goals_go_first_but_never_twice_in_a_row_while_requests_wait(make):
    gate = threading.Event()
    rec = Recorder(gate)
    s = make(rec)
    assert s.submit('r0')  # running, blocked on the gate
    assert wait_for(lambda: s.busy, 5)
    s.submit('r1')
    s.submit('r2')
    assert not s.offer_goal('g1')
    assert s.offer_goal('g2')  # g1 is stale: dropped
    assert s.stale_goals_dropped == 1
    gate.set()
    assert wait_for(lambda: len(rec.done) == 4, 5)
    assert rec.order == ['r0', 'g2', 'r1', 'r2']


def test_between_calls_run_before_the_next_job_and_their_errors_are_contained(make):
    gate = threading.Event()
    rec = Recorder(gate)
    s = make(rec)
    seen = []
    s.submit('a')
    assert wait_for(lambda: s.busy, 5)
    s.submit('b')
    s.call_between(lambda: seen.append(list(rec.order)))
    s.call_between(lambda: 1 / 0)
    gate.set()
    assert wait_for(lambda: len(rec.done) == 2, 5)
    assert seen == [['a']]  # after the running job, before the waiting one
    assert s.restarts == 0


def test_stop_refuses_new_jobs_and_drain_returns_the_waiting(make):
    gate = threading.Event()
    rec = Recorder(gate)
    s = make(rec)
    for j in range(4):
        s.submit(j)
    assert wait_for(lambda: s.busy, 5)
    waiting = s.drain()
    assert waiting == [1, 2, 3]
    gate.set()
    s.stop()
    assert not s.submit(9)
    time.sleep(0.05)
    assert rec.order == [0]


def test_withdraw_removes_only_waiting_jobs_and_frees_their_slots(make):
    gate = threading.Event()
    rec = Recorder(gate)
    s = make(rec, 2)
    assert s.submit(0) and wait_for(lambda: s.busy, 5)   # 0 runs, held at the gate
    assert s.submit(1) and s.submit(2) and not s.submit(3)   # the queue is full
    assert s.withdraw(lambda j: j in (0, 1)) == [1]   # the running job is not withdrawn
    assert s.queued == 1 and s.submit(4)               # its slot is free again
    gate.set()
    assert wait_for(lambda: len(rec.done) == 3, 10)
    assert rec.order == [0, 2, 4] and not rec.aborted
