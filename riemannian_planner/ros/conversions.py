"""Conversions between ROS messages and the solver core (no mathematics here).

Joint-name handling of a request (documented in the README):

* the start and goal ``JointState`` name the joints of their positions; order is free;
* every planning joint must be present; names must be unique; the ``position`` array must have
  one entry per name; ``velocity`` may be empty (zero) or have one entry per name;
* a named joint that is not planned but locked is checked against its locked position (within
  ``lock_tolerance``) and an error names it if it differs; names the model does not have at all
  are an error (a typo must not be ignored silently).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from builtin_interfaces.msg import Duration
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..exceptions import InvalidRequest
from ..limits import violations
from ..sampling import quintic_interpolation
from ..search import wrap_angle
from ..model import RobotModel
from ..result import PlanResult

__all__ = ['joint_state_to_vectors', 'result_to_joint_trajectory', 'duration_msg',
           'check_trajectory']


def _finite_list(values, what: str, field: str) -> np.ndarray:
    arr = np.asarray(list(values), dtype=float)
    bad = ~np.isfinite(arr)
    if np.any(bad):
        raise InvalidRequest(f'{what} contains a non-finite value (NaN or inf) at index '
                             f'{int(np.flatnonzero(bad)[0])}', field)
    return arr


def joint_state_to_vectors(msg, model: RobotModel, which: str, lock_tolerance: float = 1e-3):
    """Positions and velocities of the planning joints from a ``sensor_msgs/JointState``.

    Args:
        msg: the JointState.
        model: the planning model (its joint names, locked joints).
        which: 'start' or 'goal' (for the messages and the error field).

    Returns:
        (q, v), each shape (n,), in the model's joint order.

    Raises:
        InvalidRequest with ``field == which``.
    """
    names = list(msg.name)
    if len(set(names)) != len(names):
        dup = sorted({x for x in names if names.count(x) > 1})
        raise InvalidRequest(f'{which} state names joint(s) more than once: {", ".join(dup)}',
                             which)
    if len(msg.position) != len(names):
        raise InvalidRequest(f'{which} state has {len(names)} names but {len(msg.position)} '
                             f'positions', which)
    if len(msg.velocity) not in (0, len(names)):
        raise InvalidRequest(f'{which} state has {len(names)} names but {len(msg.velocity)} '
                             f'velocities (give none or one per name)', which)
    pos = _finite_list(msg.position, f'{which} position', which)
    vel = _finite_list(msg.velocity, f'{which} velocity', which) if len(msg.velocity) \
        else np.zeros(len(names))
    index = {name: i for i, name in enumerate(names)}
    followers = []
    for name in names:
        if name in model.joint_names:
            continue
        if name in model.mimic:  # checked against its leader below
            followers.append(name)
            continue
        if name in model.locked:
            locked = model.locked[name]
            if abs(pos[index[name]] - locked) > lock_tolerance:
                raise InvalidRequest(
                    f'{which} state puts locked joint {name!r} at {pos[index[name]]:.6g}, but '
                    f'it is locked at {locked:.6g} (tolerance {lock_tolerance:g})', which)
            continue
        spec = getattr(model, 'joint_specs', {}).get(name)
        if spec is not None and spec.type == 'fixed':
            raise InvalidRequest(f'{which} state names fixed joint {name!r}, which does not '
                                 'move: leave it out', which)
        if name in getattr(model, 'held_at_zero', ()):
            raise InvalidRequest(f'{which} state names {spec.type} joint {name!r}, which the '
                                 'model holds at its zero pose: leave it out', which)
        known = list(model.joint_names) + list(model.locked) + list(model.mimic)
        raise InvalidRequest(f'{which} state names unknown joint {name!r}; the robot has '
                             f'{", ".join(known)}', which)
    missing = [j for j in model.joint_names if j not in index]
    if missing:
        raise InvalidRequest(f'{which} state lacks planning joint(s) {", ".join(missing)}',
                             which)
    q = np.array([pos[index[j]] for j in model.joint_names])
    v = np.array([vel[index[j]] for j in model.joint_names])
    for name in followers:
        mim = model.mimic[name]
        leader = q[model.joint_names.index(mim.leader)] if mim.leader in model.joint_names \
            else model.locked[mim.leader]
        expected = mim.multiplier * leader + mim.offset
        if abs(pos[index[name]] - expected) > lock_tolerance:
            raise InvalidRequest(
                f'{which} state puts mimic joint {name!r} at {pos[index[name]]:.6g}, but it '
                f'follows {mim.leader!r} at {expected:.6g} ({mim.multiplier:g} x '
                f'{mim.leader} + {mim.offset:g}; tolerance {lock_tolerance:g})', which)
    return q, v


def duration_msg(seconds: float) -> Duration:
    sec = math.floor(seconds)
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Duration(sec=int(sec), nanosec=nanosec)


def result_to_joint_trajectory(result: PlanResult, with_effort: bool) -> JointTrajectory:
    """A ``JointTrajectory`` that joint_trajectory_controller executes as is.

    ``header.stamp`` zero (start now), the model's joint order, positions, velocities and
    accelerations on every point (so the controller interpolates with quintics), effort only when
    asked (the controller rejects effort unless it commands effort).
    """
    traj = result.trajectory
    msg = JointTrajectory()
    msg.joint_names = list(result.joint_names)
    for k in range(len(traj.t)):
        p = JointTrajectoryPoint()
        p.positions = [float(x) for x in traj.q[k]]
        p.velocities = [float(x) for x in traj.v[k]]
        p.accelerations = [float(x) for x in traj.a[k]]
        if with_effort:
            p.effort = [float(x) for x in traj.tau[k]]
        p.time_from_start = duration_msg(float(traj.t[k]))
        msg.points.append(p)
    return msg


def check_trajectory(result: PlanResult, model: RobotModel, start: np.ndarray,
                     goal: np.ndarray, tol: float = 1e-6,
                     residual_tol: float = 1e-8, limits=None, checker=None) -> Optional[str]:
    """The checks a user would make before executing; returns None or what failed.

    Boundary conditions, finite values, strictly increasing times, position limits at every
    sample, and the solver's own residual; with ``limits`` (a JointLimits) and a result that
    held them, every sample's position, velocity, acceleration and effort within them (to
    1e-9 of the limit); with ``checker`` (a collision.CollisionChecker), the clearances on the
    exact geometry along the controller's interpolation, no point of the robot moving more than
    5 mm between two checks.
    """
    traj = result.trajectory
    n = model.n
    if traj is None:
        return 'no trajectory'
    for name in ('t', 'q', 'v', 'a', 'tau'):
        if not np.all(np.isfinite(getattr(traj, name))):
            return f'non-finite values in {name}'
    if np.any(np.diff(traj.t) <= 0):
        return 'sample times are not strictly increasing'
    if not result.residual <= residual_tol:
        return f'solver residual {result.residual:.3g} above {residual_tol:g}'
    end = traj.q[-1] - goal[:n]
    c = model.continuous  # a continuous joint reaches its goal modulo 2 pi
    end[c] = wrap_angle(end[c])
    errors = [np.abs(traj.q[0] - start[:n]).max(), np.abs(traj.v[0] - start[n:]).max(),
              np.abs(end).max(), np.abs(traj.v[-1] - goal[n:]).max()]
    if max(errors) > tol:
        return f'boundary conditions violated by {max(errors):.3g}'
    lo = np.min(traj.q - model.lower, axis=0)
    hi = np.min(model.upper - traj.q, axis=0)
    for k, name in enumerate(model.joint_names):
        if lo[k] < -1e-9 or hi[k] < -1e-9:
            return f'joint {name!r} leaves its position limits'
    if limits is not None and result.limits_enforced:
        # The clearances by the exact check below, not by the optimiser's spheres.
        constraints = [c for c in limits.constraints(effort=result.cost_kind != 'euclidean')
                       if c[1] != 'clearance']
        found = violations(limits, constraints, traj.t, traj.q, traj.v, traj.a, traj.tau,
                           tolerance=1e-9)
        if found:
            return 'the trajectory exceeds the ' + found[0].describe()
        if len(traj.t) > 1:
            # What the controller executes: its quintic interpolation of the points, at three
            # times inside every interval (positions, velocities, accelerations).
            tm = (traj.t[:-1, None] + np.diff(traj.t)[:, None] * np.array([0.25, 0.5, 0.75])
                  ).ravel()
            qi, vi, ai = quintic_interpolation(traj.t, traj.q, traj.v, traj.a, tm)
            kinematic = [c for c in constraints if c[1] != 'effort']
            found = violations(limits, kinematic, tm, qi, vi, ai, np.zeros_like(qi),
                               tolerance=1e-9)
            if found:
                return ("the controller's interpolation between the points exceeds the "
                        + found[0].describe())
    if checker is not None and result.limits_enforced:
        contact = checker.check(traj.t, traj.q, lambda t: quintic_interpolation(
            traj.t, traj.q, traj.v, traj.a, t)[0])
        if contact is not None:
            return 'collision: ' + contact.describe(checker.margin)
    return None
