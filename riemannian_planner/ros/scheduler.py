"""The planning worker's scheduler: one worker thread, a bounded FIFO queue, a goal slot, and a
supervisor that restarts the worker if it ever dies. Pure Python (no ROS), unit-tested alone.

Admission (:meth:`Scheduler.submit`): one request plans while at most ``max_queue`` wait; a
request beyond that is refused at once (the caller answers it "busy"). ``max_queue = 0`` means
no request waits, but one is planned whenever the worker is idle.

Topic goals do not queue (:meth:`Scheduler.offer_goal`): only the newest waits, older ones are
dropped as stale; it is taken before the queued requests, but never twice in a row while
requests wait, so a goal stream faster than planning cannot starve them.

Every job is answered, whatever happens: ``execute(job)`` is the caller's (it plans, publishes
and answers); if it raises, ``abort(job, exc)`` answers the job with an error. If the worker
thread dies anyway (an exception in the scheduler itself, ``SystemExit`` from a library), the
supervisor, polling every ``supervise_period`` seconds, answers the job it was running through
``abort``, reports the restart and starts a new worker, which serves the queue from there.
"""
from __future__ import annotations

import collections
import threading
import traceback
from typing import Callable

__all__ = ['Scheduler', 'WorkerDied']


class WorkerDied(RuntimeError):
    """The worker thread ended while it ran this job (the supervisor restarted it)."""


class Scheduler:
    """Runs jobs one at a time in a supervised worker thread.

    Args:
        execute: ``execute(job)``, called in the worker for each job; it answers the job.
        abort: ``abort(job, exc)``, answers a job whose ``execute`` raised or whose worker died;
            it must not raise (if it does, the error is reported and the job is dropped).
        max_queue: requests that may wait while one plans.
        report: ``report(level, message)`` for errors and restarts (level 'error'/'warning').
    """

    def __init__(self, execute: Callable, abort: Callable, max_queue: int,
                 report: Callable[[str, str], None] = lambda level, msg: None,
                 supervise_period: float = 0.2, name: str = 'planner'):
        self._execute, self._abort, self._report = execute, abort, report
        self.max_queue = int(max_queue)
        self._queue = collections.deque()
        self._between = collections.deque()
        self._goal = None
        self._last_was_goal = False
        self._running = None
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._name = name
        self._supervise_period = supervise_period
        self.restarts = 0
        self.stale_goals_dropped = 0
        self._worker = None
        self._supervisor = None

    # --- state -------------------------------------------------------------------------------

    @property
    def queued(self) -> int:
        """Requests waiting (not counting the one being planned or a topic goal)."""
        return len(self._queue)

    @property
    def busy(self) -> bool:
        """Whether a job is being run now."""
        return self._running is not None

    @property
    def alive(self) -> bool:
        return self._worker is not None and self._worker.is_alive()

    # --- producers ---------------------------------------------------------------------------

    def submit(self, job) -> bool:
        """Queue a request; False (refused, nothing queued) when ``max_queue`` are waiting, or,
        with ``max_queue = 0``, when the worker is busy."""
        with self._lock:
            outstanding = len(self._queue) + (self._running is not None)
            if self._stop.is_set() or outstanding >= self.max_queue + 1:
                return False
            self._queue.append(job)
            self._wake.notify()
        return True

    def offer_goal(self, job, replace: bool = True) -> bool:
        """Make ``job`` the waiting topic goal; True when it replaced an older waiting goal.
        ``replace=False``: only if no goal is waiting (a newer goal wins)."""
        with self._lock:
            dropped = self._goal is not None
            if dropped and not replace:
                return False
            if dropped:
                self.stale_goals_dropped += 1
            self._goal = job
            self._wake.notify()
        return dropped

    def call_between(self, fn: Callable[[], None]):
        """Run ``fn()`` in the worker before its next job (model swaps, settings changes)."""
        with self._lock:
            self._between.append(fn)
            self._wake.notify()

    def withdraw(self, which: Callable[[object], bool]) -> list:
        """Remove and return the waiting requests for which ``which(job)`` holds (a cancelled
        action goal: answered at once, not when the worker reaches it)."""
        with self._lock:
            out = [job for job in self._queue if which(job)]
            for job in out:
                self._queue.remove(job)
        return out

    def drain(self) -> list:
        """Remove and return every waiting request and goal (for a shutdown's answers)."""
        with self._lock:
            jobs = list(self._queue)
            self._queue.clear()
            if self._goal is not None:
                jobs.append(self._goal)
                self._goal = None
        return jobs

    # --- lifecycle ---------------------------------------------------------------------------

    def start(self):
        self._start_worker()
        self._supervisor = threading.Thread(target=self._supervise, daemon=True,
                                            name=f'{self._name}-supervisor')
        self._supervisor.start()

    def stop(self, timeout: float = 5.0):
        self._stop.set()
        with self._lock:
            self._wake.notify_all()
        for t in (self._supervisor, self._worker):
            if t is not None and t.is_alive() and t is not threading.current_thread():
                t.join(timeout)

    def _start_worker(self):
        self._worker = threading.Thread(target=self._work, daemon=True, name=self._name)
        self._worker.start()

    def _supervise(self):
        while not self._stop.wait(self._supervise_period):
            if self._worker.is_alive():
                continue
            with self._lock:
                job, self._running = self._running, None
            self.restarts += 1
            self._report('error', f'the planning worker died; restarting it (restart '
                                  f'{self.restarts})' + (', and answering the request it was '
                                                         'planning with an error' if job else ''))
            if job is not None:
                self._safe_abort(job, WorkerDied('the planning worker died while planning this '
                                                 'request; it was restarted'))
            if not self._stop.is_set():
                self._start_worker()

    # --- the worker --------------------------------------------------------------------------

    def _take(self):
        """The next job (a goal first, but not twice in a row while requests wait), or a
        between-jobs call; None once the scheduler stops (it waits for one of these)."""
        with self._lock:
            while not self._stop.is_set():
                if self._between:
                    return 'call', self._between.popleft()
                if self._goal is not None and not (self._last_was_goal and self._queue):
                    job, self._goal = self._goal, None
                    self._last_was_goal = True
                    self._running = job
                    return 'job', job
                if self._queue:
                    self._last_was_goal = False
                    job = self._queue.popleft()
                    self._running = job
                    return 'job', job
                self._wake.wait()
            return None

    def _work(self):
        while not self._stop.is_set():
            item = self._take()
            if item is None:
                continue
            kind, payload = item
            if kind == 'call':
                self._guarded(payload, 'a between-plans task')
                continue
            try:
                self._execute(payload)
            except Exception as exc:  # noqa: BLE001 - every job is answered, whatever it raises
                self._report('error', f'a job raised {type(exc).__name__}: {exc}\n'
                                      f'{traceback.format_exc()}')
                self._safe_abort(payload, exc)
            # Not in a finally: a BaseException that ends this thread leaves the job marked
            # running, for the supervisor to answer.
            with self._lock:
                if self._running is payload:
                    self._running = None

    def _guarded(self, fn, what):
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - the worker must go on
            self._report('error', f'{what} raised {type(exc).__name__}: {exc}\n'
                                  f'{traceback.format_exc()}')

    def _safe_abort(self, job, exc):
        try:
            self._abort(job, exc)
        except Exception as exc2:  # noqa: BLE001
            self._report('error', f'answering a failed job raised {exc2!r}; it is dropped')
