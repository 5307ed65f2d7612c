r"""The output samples: points whose interpolation by the controller is the planned motion.

joint_trajectory_controller (ros2_controllers) interpolates between the points it receives; when
a point gives positions, velocities and accelerations it uses, per segment, the quintic
polynomial that matches all three at both ends. A fixed number of points, whatever the duration,
lets that interpolation drift from the plan between them (a 50 s plan at 101 points reached 0.13
rad off the plan). :func:`output_times` chooses evenly spaced points, as many as the requested
count or more, such that the quintic interpolation of the planned motion's samples stays within a
tolerance of the plan at every instant of a dense check grid (and, given a check, holds every
limit there too).
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

__all__ = ['quintic_interpolation', 'output_times']


def quintic_interpolation(t_knots, q, v, a, t):
    """The piecewise quintic through (q, v, a) at the knot times, evaluated at the times t:
    (q, v, a) at t, each (len(t), n). Per segment, as joint_trajectory_controller builds it."""
    t_knots = np.asarray(t_knots, dtype=float)
    t = np.asarray(t, dtype=float)
    k = np.clip(np.searchsorted(t_knots, t, side='right') - 1, 0, len(t_knots) - 2)
    h = (t_knots[k + 1] - t_knots[k])[:, None]
    s = (t - t_knots[k])[:, None]
    p0, v0, a0 = q[k], v[k], a[k]
    p1, v1, a1 = q[k + 1], v[k + 1], a[k + 1]
    # Coefficients of p0 + v0 s + a0 s^2 / 2 + c3 s^3 + c4 s^4 + c5 s^5 (the standard
    # quintic Hermite solution).
    c3 = (20 * (p1 - p0) - (8 * v1 + 12 * v0) * h - (3 * a0 - a1) * h ** 2) / (2 * h ** 3)
    c4 = (30 * (p0 - p1) + (14 * v1 + 16 * v0) * h + (3 * a0 - 2 * a1) * h ** 2) / (2 * h ** 4)
    c5 = (12 * (p1 - p0) - 6 * (v1 + v0) * h - (a0 - a1) * h ** 2) / (2 * h ** 5)
    qs = p0 + v0 * s + 0.5 * a0 * s ** 2 + c3 * s ** 3 + c4 * s ** 4 + c5 * s ** 5
    vs = v0 + a0 * s + 3 * c3 * s ** 2 + 4 * c4 * s ** 3 + 5 * c5 * s ** 4
    as_ = a0 + 6 * c3 * s + 12 * c4 * s ** 2 + 20 * c5 * s ** 3
    return qs, vs, as_


def output_times(motion: Callable, duration: float, samples: int, tolerance: float = 1e-3,
                 check: Optional[Callable] = None, max_samples: int = 100_000,
                 per_interval: int = 8, breaks=()):
    """Output times, ``samples`` evenly spaced ones or more (and the ``breaks``), whose quintic
    interpolation stays within ``tolerance`` [rad or m] of the plan at a dense check grid
    (``per_interval`` points in every output interval), and passes ``check(t, q, v, a)`` (True:
    within every limit) there.

    ``breaks``: times that are always output points: a piecewise quintic plan (the direct
    method's B-spline) given its knots is reproduced exactly by the controller's quintic
    interpolation. ``motion(t) -> (q, v, a)`` evaluates the plan at any times. Returns
    (times, error, ok): the interpolation's largest position error, and whether both
    conditions hold (False only at ``max_samples``).
    """
    T = float(duration)
    count = max(2, int(samples))
    breaks = np.asarray(breaks, dtype=float)
    while True:
        t_knots = np.linspace(0.0, T, count)
        if breaks.size:
            # Evenly spaced points closer than 1 % of the spacing to a break are dropped.
            spacing = T / (count - 1)
            near = np.min(np.abs(t_knots[:, None] - breaks[None, :]), axis=1) < 0.01 * spacing
            keep = ~near
            keep[[0, -1]] = True
            t_knots = np.unique(np.concatenate([t_knots[keep], np.clip(breaks, 0.0, T)]))
        # The check grid: per_interval evenly spaced points inside every output interval.
        frac = np.arange(per_interval + 1) / per_interval
        t = np.unique((t_knots[:-1, None] + np.diff(t_knots)[:, None] * frac[None]).ravel())
        qk, vk, ak = motion(t_knots)
        q_ref = motion(t)[0]
        qi, vi, ai = quintic_interpolation(t_knots, qk, vk, ak, t)
        error = float(np.max(np.abs(qi - q_ref))) if len(t) else 0.0
        ok = error <= tolerance and (check is None or check(t, qi, vi, ai))
        if ok or count >= max_samples:
            return t_knots, error, ok
        count = min(max_samples, 2 * count - 1)
