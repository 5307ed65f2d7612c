r"""Joint limits as inequality constraints of the optimal control problem.

The robot's limits, per planning joint :math:`j`:

* position :math:`q^{lo}_j \le q_j \le q^{hi}_j` (URDF, narrowed by parameters);
* velocity :math:`|v_j| \le \bar v_j` (URDF ``velocity``);
* acceleration :math:`|\ddot q_j| \le \bar a_j` (only where a ``joint_limits.yaml`` gives one);
* effort :math:`|\tau_j| \le \bar\tau_j` (URDF ``effort``), on the inverse-dynamics torque with
  the planned gravity and friction.

Each finite limit is one constraint :math:`g_i(q, v, \ddot q) \ge 0`, written as a *relative*
margin (:math:`g = 1 - v_j/\bar v_j`, :math:`g = (q_j - q^{lo}_j)/(q^{hi}_j - q^{lo}_j)`, ...) so
that a barrier weighs every kind of limit alike and a violation reads as a fraction of its limit.

**The formulation (why a barrier).** Effort bounds are control bounds; velocity, position and
acceleration bounds are state (or mixed) constraints of order 1 and 2, whose exact Pontryagin
conditions carry measure-valued multipliers and junction conditions at every entry and exit of
a boundary arc: hard to shoot. The planner solves instead the *interior barrier* problem

.. math:: \min \int_0^T K(u, u) + \mu \sum_i \beta_\delta(g_i)\,dt

for a decreasing barrier weight :math:`\mu` (continuation), where :math:`\beta_\delta` is the
relaxed logarithmic barrier (J. Hauser and A. Saccon, "A barrier function method for the
optimization of trajectory functionals with constraints", CDC 2006): :math:`-\log g` for
:math:`g \ge \delta`, continued by the quadratic that matches it to second order below
:math:`\delta`, so it is finite everywhere and an infeasible initial path still has a cost.
Each barrier problem is an ordinary optimal control problem with a smooth running cost: its PMP
is the paper's Hamiltonian system with :math:`\mu\sum\beta` added to the running cost, and its
stationarity gives the multiplier of each constraint, :math:`\nu_i = \mu/g_i`, whose product with
the margin is :math:`\mu` everywhere. So the barrier's share of the cost bounds the
suboptimality: :math:`J_\mu - J^\star \le \mu T m` for :math:`m` constraints (the duality gap of
the central path), and the continuation stops once it is below a tolerance of the cost. The
constraints active at the optimum are those whose multiplier density :math:`\nu_i` does not
vanish as :math:`\mu \to 0`: where their margin is of the order of :math:`\mu/\nu`.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Optional, Sequence, Union

import casadi as ca
import numpy as np

from .exceptions import ModelError, UnknownJoint

__all__ = ['KINDS', 'JointLimits', 'read_joint_limits_yaml', 'load_joint_limits',
           'limits_of', 'relaxed_log_barrier',
           'constraint_margins', 'Violation', 'ActiveConstraint']

#: the kinds of limit, in the order of the constraint vector of :func:`constraint_margins`
KINDS = ('position', 'velocity', 'acceleration', 'effort')


def relaxed_log_barrier(g, delta):
    r""":math:`\beta_\delta(g)`: :math:`-\log g` for :math:`g \ge \delta`, else
    :math:`\tfrac12\big(((g - 2\delta)/\delta)^2 - 1\big) - \log\delta` (value, slope and
    curvature continuous at :math:`\delta`). CasADi or NumPy."""
    if isinstance(g, (ca.SX, ca.MX, ca.DM)):
        inside = -ca.log(ca.fmax(g, delta))
        outside = 0.5 * (((g - 2 * delta) / delta) ** 2 - 1) - ca.log(delta)
        return ca.if_else(g >= delta, inside, outside)
    g = np.asarray(g, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        inside = -np.log(np.maximum(g, delta))
    return np.where(g >= delta, inside, 0.5 * (((g - 2 * delta) / delta) ** 2 - 1)
                    - math.log(delta))


@dataclasses.dataclass(frozen=True)
class JointLimits:
    """The limits in force for the planning joints, in their order (``inf`` where none).

    Attributes:
        joint_names: the planning joints.
        lower, upper: position limits [rad or m].
        velocity, acceleration, effort: symmetric bounds on the absolute value.
    """

    joint_names: tuple
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    effort: np.ndarray
    #: the clearances held with the limits (:class:`~riemannian_planner.clearance.Clearance`:
    #: the robot's own link pairs and its workcell), or None
    clearance: Optional[object] = dataclasses.field(default=None, compare=False)

    def to_dict(self) -> dict:
        """JSON-ready: per joint, its finite limits (what the plan log records)."""
        out = {}
        for k, name in enumerate(self.joint_names):
            entry = {}
            for key, arr in (('min_position', self.lower), ('max_position', self.upper),
                             ('max_velocity', self.velocity),
                             ('max_acceleration', self.acceleration),
                             ('max_effort', self.effort)):
                if math.isfinite(arr[k]):
                    entry[key] = float(arr[k])
            out[name] = entry
        return out

    def same_as(self, other: 'JointLimits') -> bool:
        """The same limits and the same clearance constraints (their workcell may differ: it
        is an input of the functions, not part of them)."""
        same_clearance = (self.clearance is None and other.clearance is None) or (
            self.clearance is not None and self.clearance.same_structure(other.clearance))
        return same_clearance and tuple(self.joint_names) == tuple(other.joint_names) and all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in (
                'lower', 'upper', 'velocity', 'acceleration', 'effort'))

    def unlimited(self) -> str:
        """The planned joints without a velocity or effort limit, said in words ('' when
        every one has both): a URDF's absent or zero ``velocity``/``effort`` is no limit (as
        MoveIt reads it), which an answer that says every limit held should not hide."""
        parts = []
        for kind in ('velocity', 'effort'):
            names = [j for j, x in zip(self.joint_names, getattr(self, kind)) if np.isinf(x)]
            if names:
                parts.append(f'no {kind} limit on {", ".join(names)}')
        return ' and '.join(parts)

    def with_clearance(self, clearance) -> 'JointLimits':
        return dataclasses.replace(self, clearance=clearance)

    def label(self, k: int, kind: str) -> str:
        """What constraint (k, kind) is about: a joint, or a clearance's pair of bodies."""
        return self.clearance.label(k) if kind == 'clearance' else self.joint_names[k]

    def scene_arguments(self, penalty: float = 0.0) -> tuple:
        """The barrier functions' inputs after the limits' own: the workcell, if any (with
        the clearances' exact penalty weight)."""
        return (self.clearance.parameters(penalty),) if self.clearance is not None else ()

    @classmethod
    def from_dict(cls, joint_names, data: Mapping) -> 'JointLimits':
        """The inverse of :meth:`to_dict` for these joints (a limit not given: none)."""
        arrays = {key: np.full(len(joint_names), default) for key, default in (
            ('min_position', -np.inf), ('max_position', np.inf), ('max_velocity', np.inf),
            ('max_acceleration', np.inf), ('max_effort', np.inf))}
        for k, name in enumerate(joint_names):
            for key, value in (data.get(name) or {}).items():
                if key in arrays:
                    arrays[key][k] = float(value)
        return cls(tuple(joint_names), arrays['min_position'], arrays['max_position'],
                   arrays['max_velocity'], arrays['max_acceleration'], arrays['max_effort'])

    def constraints(self, effort: bool = True) -> list:
        """The finite constraints as (joint index, kind, side) with side -1 (lower) or +1."""
        out = []
        for k in range(len(self.joint_names)):
            if math.isfinite(self.lower[k]) and math.isfinite(self.upper[k]):
                out += [(k, 'position', -1), (k, 'position', 1)]
            elif math.isfinite(self.lower[k]):
                out.append((k, 'position', -1))
            elif math.isfinite(self.upper[k]):
                out.append((k, 'position', 1))
            for kind, arr in (('velocity', self.velocity), ('acceleration', self.acceleration),
                              ('effort', self.effort)):
                if kind == 'effort' and not effort:
                    continue
                if math.isfinite(arr[k]):
                    out += [(k, kind, -1), (k, kind, 1)]
        if self.clearance is not None:
            out += [(i, 'clearance', 1) for i in range(len(self.clearance.names))]
        return out


_YAML_KEYS = {'velocity': ('has_velocity_limits', 'max_velocity'),
              'acceleration': ('has_acceleration_limits', 'max_acceleration'),
              'effort': ('has_effort_limits', 'max_effort')}
_YAML_IGNORED = {'has_jerk_limits', 'max_jerk', 'has_deceleration_limits', 'max_deceleration',
                 'has_soft_limits', 'k_position', 'k_velocity', 'soft_lower_limit',
                 'soft_upper_limit', 'angle_wraparound'}


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f'joint limits: {where} must be a number, got {value!r}')
    x = float(value)
    if not math.isfinite(x):
        raise ModelError(f'joint limits: {where} is not finite ({value!r})')
    return x


def _well_formed(entry: Mapping, joint: str):
    """Every flag of a joint's entry (``has_*``, ``angle_wraparound``) a boolean and every
    other value a finite number, those it ignores too (a flag given as the string "false"
    held that limit; a NaN max_jerk or min_position of a joint not planned went through)."""
    for key, value in entry.items():
        if str(key).startswith('has_') or key == 'angle_wraparound':
            if not isinstance(value, bool):
                raise ModelError(f'joint limits: {key} of {joint!r} must be true or false, '
                                 f'got {value!r}')
        else:
            _number(value, f'{key} of {joint!r}')


def read_joint_limits_yaml(data: Mapping, base: JointLimits,
                           other_joints: Union[Sequence[str], Mapping] = (),
                           locked: Optional[Mapping[str, float]] = None) -> JointLimits:
    """Narrow ``base`` (the URDF's limits) by MoveIt's ``joint_limits.yaml`` content.

    ``data`` is the parsed YAML: ``{'joint_limits': {joint: {has_velocity_limits: true,
    max_velocity: ..., has_acceleration_limits, max_acceleration, has_effort_limits,
    max_effort, has_position_limits, min_position, max_position}}}``. The top-level
    ``default_velocity_scaling_factor`` and ``default_acceleration_scaling_factor`` (in
    (0, 1]) scale the velocity and acceleration limits, as MoveIt's planners apply them to a
    request that gives no scaling of its own (MoveIt Setup Assistant writes 0.1: a MoveIt user
    expects motions at a tenth of the speed; accepted and ignored, they gave the full speed).
    A value may only narrow the URDF's: a
    wider one, an unknown joint, a negative, zero or non-finite value is refused by name
    (:class:`~riemannian_planner.exceptions.ModelError`). Entries of ``other_joints`` (joints
    of the robot that are not planned: a MoveIt file lists every joint) are checked for
    well-formed values and otherwise left alone, but a locked one (``locked``: their
    positions) must be inside the position limits the file gives it. Given as a mapping of
    their names to their URDF joints (:class:`~riemannian_planner.urdf.JointSpec`), a value
    of theirs wider than the URDF's is refused too: the file is wrong for the robot whichever
    joints are planned.
    """
    if not isinstance(data, Mapping):
        raise ModelError('joint limits: the file must be a mapping with a joint_limits entry')
    unknown_top = set(data) - {'joint_limits', 'default_velocity_scaling_factor',
                               'default_acceleration_scaling_factor'}
    if unknown_top:
        raise ModelError(f'joint limits: unknown top-level keys {sorted(unknown_top)}')
    scaling = {}
    for kind, key in (('velocity', 'default_velocity_scaling_factor'),
                      ('acceleration', 'default_acceleration_scaling_factor')):
        scaling[kind] = _number(data[key], key) if key in data else 1.0
        if not 0 < scaling[kind] <= 1:
            raise ModelError(f'joint limits: {key} must be in (0, 1], got {data[key]!r}')
    table = data.get('joint_limits') or {}
    if not isinstance(table, Mapping):
        raise ModelError('joint limits: joint_limits must map joint names to their limits')
    arrays = {kind: np.array(getattr(base, kind), dtype=float) for kind in _YAML_KEYS}
    lower, upper = np.array(base.lower, float), np.array(base.upper, float)
    names = list(base.joint_names)
    for joint, entry in table.items():
        if joint not in names and joint not in other_joints:
            raise UnknownJoint(str(joint), list(names) + list(other_joints))
        if not isinstance(entry, Mapping):
            raise ModelError(f'joint limits of {joint!r} must be a mapping')
        _well_formed(entry, joint)
        if joint not in names:
            for flag, key in list(_YAML_KEYS.values()):
                if entry.get(flag, False) and _number(entry.get(key), f'{key} of {joint!r}') <= 0:
                    raise ModelError(f'joint limits: {key} of {joint!r} must be positive')
            spec = other_joints.get(joint) if isinstance(other_joints, Mapping) else None
            if spec is not None:
                _within_urdf(entry, joint, spec)
            at = (locked or {}).get(joint)
            if at is not None and entry.get('has_position_limits', False) and not (
                    entry.get('min_position', -math.inf) <= at <=
                    entry.get('max_position', math.inf)):
                raise ModelError(f'joint limits: {joint!r} is locked at {at:g}, outside the '
                                 f'position limits [{entry.get("min_position", -math.inf):g}, '
                                 f'{entry.get("max_position", math.inf):g}] the file gives it')
            continue
        k = names.index(joint)
        known = {key for pair in _YAML_KEYS.values() for key in pair} | _YAML_IGNORED | {
            'has_position_limits', 'min_position', 'max_position'}
        extra = set(entry) - known
        if extra:
            raise ModelError(f'joint limits of {joint!r}: unknown keys {sorted(extra)}')
        for kind, (flag, key) in _YAML_KEYS.items():
            if not entry.get(flag, False):
                continue
            if key not in entry:
                raise ModelError(f'joint limits of {joint!r}: {flag} is true but {key} is '
                                 'missing')
            x = _number(entry[key], f'{key} of {joint!r}')
            if x <= 0:
                raise ModelError(f'joint limits: {key} of {joint!r} must be positive, got {x}')
            urdf = arrays[kind][k]
            _not_wider(x, urdf, key, joint)
            arrays[kind][k] = min(urdf, x)
        if entry.get('has_position_limits', False):
            lo, hi = _position_range(entry, joint, lower[k], upper[k])
            lower[k], upper[k] = max(lower[k], lo), min(upper[k], hi)
    return JointLimits(base.joint_names, lower, upper, arrays['velocity'] * scaling['velocity'],
                       arrays['acceleration'] * scaling['acceleration'], arrays['effort'])


def _not_wider(x: float, urdf: float, key: str, joint: str) -> None:
    if x > urdf * (1 + 1e-12):
        raise ModelError(f'joint limits: {key} of {joint!r} is {x:g}, wider than the URDF limit '
                         f'{urdf:g}: a joint_limits.yaml may only narrow the URDF')


def _position_range(entry: Mapping, joint: str, lower: float, upper: float) -> tuple:
    """The position limits an entry gives (each defaults to the URDF's ``lower``/``upper``),
    refused when wider than those or empty."""
    lo = _number(entry['min_position'], f'min_position of {joint!r}') \
        if 'min_position' in entry else lower
    hi = _number(entry['max_position'], f'max_position of {joint!r}') \
        if 'max_position' in entry else upper
    if lo < lower - 1e-12 or hi > upper + 1e-12:
        raise ModelError(f'joint limits: the position limits [{lo:g}, {hi:g}] of {joint!r} are '
                         f'wider than the URDF\'s [{lower:g}, {upper:g}]: a joint_limits.yaml '
                         'may only narrow the URDF')
    if not lo < hi:
        raise ModelError(f'joint limits of {joint!r}: min_position {lo:g} is not below '
                         f'max_position {hi:g}')
    return lo, hi


def _within_urdf(entry: Mapping, joint: str, spec) -> None:
    """A joint_limits.yaml entry of a joint that is not planned may only narrow its URDF
    joint ``spec`` (velocity, effort, position; the URDF gives no acceleration)."""
    for kind in ('velocity', 'effort'):
        flag, key = _YAML_KEYS[kind]
        if entry.get(flag, False) and key in entry:
            _not_wider(_number(entry[key], f'{key} of {joint!r}'), float(getattr(spec, kind)),
                       key, joint)
    if entry.get('has_position_limits', False):
        _position_range(entry, joint, spec.lower, spec.upper)


def constraint_margins(limits: JointLimits, constraints: Sequence[tuple], q, v, a, tau,
                       shrink=0.0):
    r"""The relative margins :math:`g_i \ge 0` of ``constraints`` (from
    :meth:`JointLimits.constraints`) at one point (CasADi) or at many (NumPy rows).

    ``shrink`` (one value, one per constraint, or for NumPy rows one per constraint and row,
    shape (constraints, rows)) narrows the limits by that fraction (of the position range, or
    of the bound), so a solution held inside the narrowed limits at its constraint points has
    room between them.
    """
    symbolic = isinstance(q, (ca.SX, ca.MX))
    if not isinstance(shrink, (ca.SX, ca.MX)) and np.ndim(shrink) < 2:
        shrink = np.broadcast_to(np.asarray(shrink, dtype=float), (len(constraints),))
    out = []
    clear = None
    if any(c[1] == 'clearance' for c in constraints):
        if symbolic:
            raise ValueError('clearances enter the barrier term by term '
                             '(direct.barrier_point_functions), not as margins')
        clear = limits.clearance.margins(q)
    for i, (k, kind, side) in enumerate(constraints):
        if kind == 'clearance':
            g = clear[:, k]
        elif kind == 'position':
            lo, hi = limits.lower[k], limits.upper[k]
            width = hi - lo if math.isfinite(hi - lo) else 1.0
            x = q[k] if symbolic else q[:, k]
            g = (x - lo) / width if side < 0 else (hi - x) / width
        else:
            bound = getattr(limits, kind)[k]
            x = {'velocity': v, 'acceleration': a, 'effort': tau}[kind]
            x = x[k] if symbolic else x[:, k]
            g = 1 + x / bound if side < 0 else 1 - x / bound
        out.append(g - shrink[i])
    if symbolic:
        return ca.vertcat(*out) if out else ca.SX(0, 1)
    return np.stack(out, axis=1) if out else np.zeros((len(q), 0))


@dataclasses.dataclass(frozen=True)
class Violation:
    """The largest excess of one limit: joint, kind ('velocity', ...), by how much (a fraction
    of the limit, or of the position range), at which time [s]."""

    joint: str
    kind: str
    excess: float
    time: float

    def describe(self) -> str:
        if self.kind == 'clearance':
            from .clearance import SCALE
            return f'{self.joint} clearance (short by {self.excess * SCALE * 1e3:.3g} mm at ' \
                   f't = {self.time:.3g} s)'
        return f'{self.joint} {self.kind} (exceeded by {self.excess:.3g} of its limit at ' \
               f't = {self.time:.3g} s)'


@dataclasses.dataclass(frozen=True)
class ActiveConstraint:
    """A limit that the trajectory rides on: joint, kind, side ('lower'/'upper' for positions,
    '-'/'+' for the others), and the time intervals [s] where its margin is below the
    tolerance."""

    joint: str
    kind: str
    side: str
    intervals: tuple

    def to_dict(self) -> dict:
        return dict(joint=self.joint, kind=self.kind, side=self.side,
                    intervals=[list(map(float, iv)) for iv in self.intervals])


def violations(limits: JointLimits, constraints, t, q, v, a, tau,
               tolerance: float = 1e-9) -> list:
    """One :class:`Violation` per constraint exceeded by more than ``tolerance`` on the samples
    (relative to the limit), largest first."""
    return violations_from_margins(limits, constraints, t,
                                   constraint_margins(limits, constraints, q, v, a, tau),
                                   tolerance)


def violations_from_margins(limits: JointLimits, constraints, t, g,
                            tolerance: float = 1e-9) -> list:
    """:func:`violations` from the margins ``g`` (samples, constraints) at the times t."""
    out = {}
    for i, (k, kind, side) in enumerate(constraints):
        worst = int(np.argmin(g[:, i]))
        excess = -float(g[worst, i])
        if excess > tolerance:
            key = (k, kind)
            if key not in out or out[key].excess < excess:
                out[key] = Violation(limits.label(k, kind), kind, excess, float(t[worst]))
    return sorted(out.values(), key=lambda x: -x.excess)


def active_constraints(limits: JointLimits, constraints, t, q, v, a, tau,
                       tolerance: float = 1e-3) -> list:
    """The constraints whose relative margin is below ``tolerance`` somewhere, with the time
    intervals where it is."""
    return active_from_margins(limits, constraints, t,
                               constraint_margins(limits, constraints, q, v, a, tau), tolerance)


def active_from_margins(limits: JointLimits, constraints, t, g,
                        tolerance: float = 1e-3) -> list:
    """:func:`active_constraints` from the margins g (samples, constraints) at the times t."""
    t = np.asarray(t, dtype=float)
    out = []
    for i, (k, kind, side) in enumerate(constraints):
        near = g[:, i] < tolerance
        if not near.any():
            continue
        edges = np.flatnonzero(np.diff(np.concatenate([[0], near.astype(int), [0]])))
        intervals = tuple((float(t[b]), float(t[e - 1])) for b, e in zip(edges[::2],
                                                                         edges[1::2]))
        label = ('lower' if side < 0 else 'upper') if kind == 'position' else \
            ('-' if side < 0 else '+')
        out.append(ActiveConstraint(limits.label(k, kind), kind, label, intervals))
    return out


def limits_of(model, acceleration: Optional[np.ndarray] = None) -> JointLimits:
    """The URDF limits of a :class:`~riemannian_planner.model.RobotModel` (as narrowed by its
    parameters), with no acceleration limits unless given."""
    n = model.n
    acc = np.full(n, np.inf) if acceleration is None else np.asarray(acceleration, float)
    return JointLimits(tuple(model.joint_names), np.array(model.lower, float),
                       np.array(model.upper, float), np.array(model.velocity_limit, float),
                       acc, np.array(model.effort_limit, float))


#: the largest joint_limits.yaml read [bytes] (MoveIt's for a 7-joint arm: about 2 KiB)
MAX_LIMITS_BYTES = 1 << 20


def _read_limits_file(path: str) -> str:
    """A joint_limits.yaml's text; ModelError for what is not a regular file (a FIFO would
    block the reader, a device never end) or holds more than MAX_LIMITS_BYTES."""
    import os
    import stat
    try:
        info = os.stat(path)
        if not stat.S_ISREG(info.st_mode):
            raise ModelError(f'joint limits: {path!r} is not a regular file')
        if info.st_size > MAX_LIMITS_BYTES:
            raise ModelError(f'joint limits: {path!r} holds {info.st_size} bytes, more than '
                             f'the {MAX_LIMITS_BYTES} a joint_limits.yaml may')
        with open(path, 'rb') as f:
            data = f.read(MAX_LIMITS_BYTES + 1)
    except OSError as exc:
        raise ModelError(f'joint limits: cannot read {path!r}: {exc}') from exc
    if len(data) > MAX_LIMITS_BYTES:
        raise ModelError(f'joint limits: {path!r} holds more than {MAX_LIMITS_BYTES} bytes')
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise ModelError(f'joint limits: {path!r} is not UTF-8 text: {exc}') from exc


def load_joint_limits(model, path: str = '', text: Optional[str] = None) -> JointLimits:
    """The limits in force for a model: its URDF limits (as its parameters narrowed them),
    narrowed by a MoveIt ``joint_limits.yaml`` file (``path``) or its text. Joints of the
    URDF that are not planned may appear in the file. Raises ModelError naming the problem."""
    base = limits_of(model)
    if not path and text is None:
        return base
    import yaml  # PyYAML (rclpy's dependency)
    if text is None:
        text = _read_limits_file(path)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ModelError(f'joint limits: {path or "the text"} is not YAML: {exc}') from exc
    others = {name: spec for name, spec in getattr(model, 'joint_specs', {}).items()
              if name not in model.joint_names}
    return read_joint_limits_yaml(data or {}, base, others, getattr(model, 'locked', None))
