"""Fault injection for the reliability tests: inert unless ``$RIEMANNIAN_PLANNER_FAULTS`` is set.

Some faults cannot be produced from outside a running node at a chosen moment: a ``SIGKILL``
half way through writing a log chunk needs a write that takes time, and a trajectory that
fails the node's own checks needs a solver that is wrong. The tests switch these on in the
node's environment::

    RIEMANNIAN_PLANNER_FAULTS="log_write_delay=0.05;corrupt_result=nan,none"

``log_write_delay=SECONDS``
    the plan log writes its file in 4 KiB pieces and sleeps this long before each piece (a slow
    disk: the node can be killed in the middle of a chunk).
``plan_delay=SECONDS``
    every plan takes this much longer (a slow solve: the node can be killed mid-plan).
``model_delay=SECONDS``
    a new robot description's planner waits this long once built, before it is installed (a
    slow build: the scene can change between the two).
``raise=POINT,POINT,..``
    an exception is raised once at each named point, the first time it is reached:
    ``solver`` (a ``RuntimeError`` from inside the solver's iterations), ``model`` (inside the
    model builder of a new robot description), ``logger`` (inside the plan log's write),
    ``worker`` (a ``SystemExit`` that ends the planning worker thread while it runs a job).
``corrupt_result=KIND,KIND,..``
    plan k's result is damaged by ``KIND[k mod len]`` after the solver and before the node's
    checks; kinds: ``none``, ``nan``, ``inf``, ``times``, ``boundary``, ``start_velocity``,
    ``residual``, ``limits``, ``missing`` (see :func:`corrupt`).

The node warns at start when any fault is active.
"""
from __future__ import annotations

import copy
import os
import threading
import time
from typing import Dict

import numpy as np

__all__ = ['ENV', 'active', 'corrupt', 'CORRUPTIONS', 'RAISE_POINTS', 'InjectedFault',
           'raise_once', 'SlowFile']

ENV = 'RIEMANNIAN_PLANNER_FAULTS'

RAISE_POINTS = ('solver', 'model', 'logger', 'worker')

CORRUPTIONS = ('none', 'nan', 'inf', 'times', 'boundary', 'start_velocity', 'residual',
               'limits', 'missing')


def active(environ=os.environ) -> Dict[str, str]:
    """The faults named in the environment, {name: value}; raises ValueError on a bad entry."""
    out = {}
    for item in filter(None, (x.strip() for x in environ.get(ENV, '').split(';'))):
        name, _, value = item.partition('=')
        if name in ('log_write_delay', 'plan_delay', 'model_delay'):
            float(value)
        elif name == 'raise':
            bad = [k for k in value.split(',') if k not in RAISE_POINTS]
            if bad or not value:
                raise ValueError(f'{ENV}: unknown raise point {bad or value!r}; expected '
                                 f'{", ".join(RAISE_POINTS)}')
        elif name == 'corrupt_result':
            bad = [k for k in value.split(',') if k not in CORRUPTIONS]
            if bad or not value:
                raise ValueError(f'{ENV}: unknown corruption {bad or value!r}; expected '
                                 f'{", ".join(CORRUPTIONS)}')
        else:
            raise ValueError(f'{ENV}: unknown fault {name!r}')
        out[name] = value
    return out


class InjectedFault(RuntimeError):
    """The exception ``raise=POINT`` raises (a stand-in for any unexpected error there)."""


_fired = set()
_fired_lock = threading.Lock()


def raise_once(point: str, faults: Dict[str, str]):
    """Raise at ``point`` if ``faults`` name it and it has not fired in this process yet."""
    if not faults or point not in faults.get('raise', '').split(','):
        return
    with _fired_lock:
        if point in _fired:
            return
        _fired.add(point)
    if point == 'worker':
        raise SystemExit(f'injected fault: the planning worker exits ({ENV})')
    raise InjectedFault(f'injected fault at {point} ({ENV})')


def corrupt(result, kind: str, lower=None):
    """A copy of a PlanResult damaged in the way ``kind`` names (``none``: unchanged copy)."""
    b = copy.deepcopy(result)
    tr = b.trajectory
    if kind == 'nan':
        tr.tau[len(tr.t) // 2, 0] = np.nan
    elif kind == 'inf':
        tr.q[len(tr.t) // 3, -1] = np.inf
    elif kind == 'times':
        tr.t[len(tr.t) // 2] = tr.t[len(tr.t) // 2 - 1]
    elif kind == 'boundary':
        tr.q[-1, 0] += 1e-4
    elif kind == 'start_velocity':
        tr.v[0, -1] = 1e-3
    elif kind == 'residual':
        b.residual = 1e-5
    elif kind == 'limits':
        k = len(tr.t) // 4
        tr.q[k, -1] = (lower[-1] if lower is not None else tr.q[k, -1]) - 1.0
    elif kind == 'missing':
        b.trajectory = None
    elif kind != 'none':
        raise ValueError(f'unknown corruption {kind!r}')
    return b


class SlowFile:
    """A binary file whose writes go out in 4 KiB pieces, ``delay`` seconds apart."""

    PIECE = 4096

    def __init__(self, raw, delay: float):
        self._raw, self._delay = raw, float(delay)

    def write(self, data) -> int:
        view = memoryview(data)
        for i in range(0, len(view), self.PIECE):
            time.sleep(self._delay)
            self._raw.write(view[i:i + self.PIECE])
            self._raw.flush()
        return len(view)

    def __getattr__(self, name):
        return getattr(self._raw, name)
