r"""Robot model: a URDF turned into the data of the paper's optimal control system.

The paper's system is the data :math:`(Q, G, K, V, D)`: the configuration manifold of the planning
joints, the mass metric :math:`G = M(q)`, the cost metric :math:`K`, the potential energy
:math:`V(q)` and the drag tensor :math:`D(q)`. This module builds :math:`M`, :math:`V`,
:math:`\nabla V` and :math:`D` (and the inverse-dynamics torque) as CasADi functions.

Which library does what:

* **pinocchio** parses the URDF (it is the field's reference for rigid-body dynamics) and locks
  the joints that are not planned (``buildReducedModel``, which merges their bodies into their
  parents). The PyPI ``pin`` has no ``pinocchio.casadi``, so the symbolic dynamics here are
  written out from the reduced model's data (joint placements, axes, inertias) with the recursive
  Newton-Euler algorithm, and checked against pinocchio's ``rnea``/``crba`` in the tests.
* **yourdfpy** is not needed here: pinocchio reads limits and ``<dynamics damping>`` itself. The
  figures use yourdfpy for link geometry.

Spatial vectors follow pinocchio: motion ``(linear, angular)``, force ``(force, torque)``,
expressed in the local joint frame.

Size: the recursive Newton-Euler algorithm on CasADi symbols, the URDF reduction (locked and mimic
joints) and the model's validation belong to one model object; the XML-side checks live in
:mod:`riemannian_planner.urdf`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from typing import Mapping, Optional, Sequence

import casadi as ca
import numpy as np
import pinocchio as pin

from .exceptions import ModelError, UnknownJoint, UnsupportedJoint
from .urdf import (HELD_TYPES, MAX_LINKS, MAX_URDF_BYTES, check_urdf_text, load_urdf_text,
                   read_joints)

__all__ = ['FrameDrag', 'RobotModel', 'load_urdf_text', 'check_urdf_text', 'bundled_urdf',
           'MAX_PLANNING_JOINTS', 'MAX_LINKS', 'MAX_URDF_BYTES']

DEFAULT_GRAVITY = (0.0, 0.0, -9.81)

_CONFIG_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config')


def bundled_srdf(name: str) -> str:
    """Path of the SRDF shipped beside a bundled URDF (``config/srdf``), or ''."""
    path = os.path.join(os.path.dirname(os.path.dirname(bundled_urdf(name))), 'srdf',
                        f'{name}.srdf')
    return path if os.path.isfile(path) else ''


def default_srdf(urdf_text: str) -> str:
    """The SRDF that goes with a robot description when nobody gives one: a bundled robot's
    own (``config/srdf``), else ''."""
    for name in ('ur5', 'two_link'):
        try:
            if urdf_text == load_urdf_text(bundled_urdf(name)):
                return bundled_srdf(name)
        except (ModelError, FileNotFoundError):
            continue
    return ''


def bundled_urdf(name: str) -> str:
    """Path of a URDF shipped in ``config/urdf`` (``'ur5'``, ``'two_link'``)."""
    candidates = [os.path.join(_CONFIG_DIR, 'urdf', f'{name}.urdf')]
    try:  # an installed (non-editable) package keeps config/ under share/
        from ament_index_python.packages import get_package_share_directory
        candidates.append(os.path.join(get_package_share_directory('riemannian_planner'),
                                       'config', 'urdf', f'{name}.urdf'))
    except Exception:  # noqa: BLE001 - ament index absent or package not indexed
        pass
    import sys
    candidates.append(os.path.join(sys.prefix, 'share', 'riemannian_planner', 'config', 'urdf',
                                   f'{name}.urdf'))
    for path in candidates:
        if os.path.isfile(path):
            return path
    raise ModelError(f'no bundled URDF named {name!r} (looked in {candidates[0]})')


# Planning joints at most: the symbolic functions' size grows like n^3 to n^4 with the joints of
# a serial chain (the shooting field's Jacobian: 0.52 M instructions at 12 joints, 2.7 M at 20,
# 10.5 M at 30), and so do their build time and memory (see MODEL_BUDGET in the README).
MAX_PLANNING_JOINTS = 20


@dataclasses.dataclass(frozen=True)
class FrameDrag:
    r"""Viscous drag at a frame: :math:`D = c_{lin} J_{lin}^T J_{lin} + c_{ang} J_{ang}^T J_{ang}`.

    Attributes:
        frame: name of a URDF link or joint frame.
        c_lin: linear drag coefficient [N s/m].
        c_ang: angular drag coefficient [N m s/rad].
    """

    frame: str
    c_lin: float
    c_ang: float = 0.0


# --- spatial algebra on CasADi symbols (pinocchio's ordering: linear first) -----------------

def _skew(w):
    return ca.vertcat(ca.horzcat(0, -w[2], w[1]),
                      ca.horzcat(w[2], 0, -w[0]),
                      ca.horzcat(-w[1], w[0], 0))


def _rotation(axis: np.ndarray, angle):
    """Rodrigues' formula for a unit axis (numeric) and a symbolic angle."""
    a = np.asarray(axis, dtype=float)
    k = ca.DM(np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]]))
    return ca.DM.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


def _act_inv_motion(R, p, lin, ang):
    """Motion expressed in the parent frame -> child frame, for child pose (R, p) in parent."""
    return R.T @ (lin - ca.cross(p, ang)), R.T @ ang


def _act_force(R, p, f, n):
    """Force in the child frame -> parent frame."""
    Rf = R @ f
    return Rf, ca.cross(p, Rf) + R @ n


def _cross_motion(vl, va, ml, ma):
    return ca.cross(va, ml) + ca.cross(vl, ma), ca.cross(va, ma)


def _cross_force(vl, va, fl, fa):
    return ca.cross(va, fl), ca.cross(va, fa) + ca.cross(vl, fl)


def _inertia_apply(mass, com, Ic, vl, va):
    """Spatial inertia (about the joint frame) applied to a motion: the momentum (force)."""
    f = mass * (vl - ca.cross(com, va))
    n = Ic @ va + ca.cross(com, f)
    return f, n


def _joint_kind(model, i: int):
    """('revolute'|'prismatic', unit axis, is_continuous) of joint ``i`` of a pinocchio model.

    The axis is read from the joint's motion subspace :math:`S` (linear, angular), which every
    one-degree-of-freedom joint model has, aligned or not, bounded or not (pinocchio's Python
    bindings expose ``axis`` on some joint models only).
    """
    jmodel = model.joints[i]
    name = jmodel.shortname()
    if jmodel.nv != 1 or jmodel.nq not in (1, 2) or 'Mimic' in name or 'Helical' in name:
        raise UnsupportedJoint(model.names[i], name)
    data = jmodel.createData()
    jmodel.calc(data, pin.neutral(model))
    S = np.asarray(data.S, dtype=float).reshape(6)
    lin, ang = S[:3], S[3:]
    if np.linalg.norm(ang) > 1e-12 and np.linalg.norm(lin) < 1e-12:
        return 'revolute', ang / np.linalg.norm(ang), jmodel.nq == 2
    if np.linalg.norm(lin) > 1e-12 and np.linalg.norm(ang) < 1e-12 and jmodel.nq == 1:
        return 'prismatic', lin / np.linalg.norm(lin), False
    raise UnsupportedJoint(model.names[i], name)


class RobotModel:
    r"""The planning model of a robot arm, built once per URDF and settings.

    Args:
        urdf: URDF XML text or a path to a URDF file.
        joints: names of the planning joints, in the order of :math:`q`; default: every
            movable joint of the URDF.
        locked: positions [rad or m] of the joints that are not planned (default 0).
        gravity: gravity vector in the world frame [m/s^2].
        friction: joint viscous friction [N m s/rad] per planning joint name, overriding the
            URDF's ``<dynamics damping>``; a single float sets every joint.
        frame_drag: optional drag at a frame (:class:`FrameDrag`).
        limits: per-joint position limits ``{name: (lower, upper)}`` that narrow the URDF's.

    Attributes:
        n: number of planning joints.
        joint_names: their names, the order of every vector of this model.
        lower, upper: position limits, shape (n,) [rad or m].
        velocity_limit, effort_limit: URDF limits, shape (n,); ``inf`` where absent.
        damping: joint viscous friction, shape (n,) [N m s/rad].
        full_model, model: pinocchio models, full and reduced to the planning joints.
    """

    def __init__(self, urdf: str, joints: Optional[Sequence[str]] = None,
                 locked: Optional[Mapping[str, float]] = None,
                 gravity: Sequence[float] = DEFAULT_GRAVITY,
                 friction: Optional[Mapping[str, float] | float] = None,
                 frame_drag: Optional[FrameDrag] = None,
                 limits: Optional[Mapping[str, tuple]] = None):
        self.urdf_text = load_urdf_text(urdf)
        check_urdf_text(self.urdf_text)
        #: every URDF joint as its XML states it (validated independently of urdfdom)
        self.joint_specs: dict = read_joints(self.urdf_text)
        try:
            full = pin.buildModelFromXML(self.urdf_text)
        except Exception as exc:  # noqa: BLE001 - pinocchio raises bare RuntimeError/ValueError
            raise ModelError(f'pinocchio cannot parse the URDF: {exc}') from exc
        self.full_model = full
        specs = self.joint_specs
        for i in range(1, full.njoints):
            if full.names[i] not in specs:
                raise ModelError(f'pinocchio made a joint {full.names[i]!r} that the URDF does '
                                 'not have')
            if specs[full.names[i]].type not in HELD_TYPES:
                _joint_kind(full, i)
        #: floating and planar joints: held at their zero pose (urdf.HELD_TYPES)
        self.held_at_zero = tuple(name for name in full.names[1:]
                                  if specs[name].type in HELD_TYPES)
        # Mimic joints are never planned: they move with their (ultimate) leader.
        self.mimic = {name: specs[name].mimic for name in full.names[1:]
                      if specs[name].mimic is not None}
        movable = [name for name in full.names[1:] if name not in self.mimic
                   and name not in self.held_at_zero]
        if joints is None:
            joints = movable
        joints = list(joints)
        if not joints:
            raise ModelError('no planning joints')
        if len(joints) > MAX_PLANNING_JOINTS:
            raise ModelError(f'{len(joints)} planning joints; at most {MAX_PLANNING_JOINTS} are '
                             'supported (the symbolic functions grow like n^3 to n^4 in time and '
                             'memory): lock the others')
        if len(set(joints)) != len(joints):
            raise ModelError(f'duplicate planning joint names in {joints}')
        for name in list(joints) + list(locked or {}):
            if name in self.mimic:
                raise ModelError(f'joint {name!r} is a mimic joint of '
                                 f'{self.mimic[name].leader!r}: it moves with its leader and is '
                                 'neither planned nor locked on its own')
        for name in list(joints) + list(locked or {}):
            if name in self.held_at_zero:
                raise UnsupportedJoint(name, specs[name].type, held=True)
        for name in joints:
            if name not in movable:
                raise UnknownJoint(name, movable)
        locked = dict(locked or {})
        for name in locked:
            if name not in movable:
                raise UnknownJoint(name, movable)
            if name in joints:
                raise ModelError(f'joint {name!r} is both planned and locked')
        for name, value in locked.items():
            if not math.isfinite(float(value)):
                raise ModelError(f'locked joint {name!r} has a non-finite position {value}')
        self.joint_names = tuple(joints)
        self.locked = {name: float(locked.get(name, 0.0)) for name in movable
                       if name not in joints}
        self.gravity = np.asarray(gravity, dtype=float).reshape(3)
        if not np.all(np.isfinite(self.gravity)):
            raise ModelError(f'gravity must be finite, got {self.gravity.tolist()}')
        self.frame_drag = frame_drag

        # Reduce to the planning joints and their mimic followers (pinocchio merges locked
        # bodies into their parents).
        held = dict(self.locked)
        for name, mim in self.mimic.items():
            if mim.leader in self.locked:
                held[name] = mim.multiplier * self.locked[mim.leader] + mim.offset
        q_ref = pin.neutral(full)
        for name, value in held.items():
            jid = full.getJointId(name)
            iq = full.idx_qs[jid]
            if _joint_kind(full, jid)[2]:
                q_ref[iq:iq + 2] = (math.cos(value), math.sin(value))
            else:
                q_ref[iq] = value
        lock_ids = [full.getJointId(name) for name in list(held) + list(self.held_at_zero)]
        model = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else full.copy()
        # buildReducedModel keeps the URDF order; the planning order may differ.
        self.model = model
        self.n = len(self.joint_names)
        index = {name: k for k, name in enumerate(self.joint_names)}
        #: reduced-model joint id -> (planning index k, multiplier, offset): its coordinate is
        #: multiplier * q[k] + offset (1, 0 for a planning joint; a mimic follower's coupling)
        self._coord = {}
        for i in range(1, model.njoints):
            name = model.names[i]
            if name in index:
                self._coord[i] = (index[name], 1.0, 0.0)
            else:
                mim = self.mimic[name]
                self._coord[i] = (index[mim.leader], mim.multiplier, mim.offset)
        self._pin_joint = {model.names[i]: i for i in range(1, model.njoints)}
        self._order = [self._pin_joint[name] for name in self.joint_names]
        self._kinds = {i: _joint_kind(model, i) for i in range(1, model.njoints)}
        #: each planning joint's unit of position: 'm' (prismatic) or 'rad'
        self.units = tuple('m' if self._kinds[i][0] == 'prismatic' else 'rad'
                           for i in self._order)

        self.lower = np.empty(self.n)
        self.upper = np.empty(self.n)
        self.velocity_limit = np.empty(self.n)
        self.effort_limit = np.empty(self.n)
        self.damping = np.empty(self.n)
        for k, name in enumerate(self.joint_names):
            spec = specs[name]
            self.lower[k], self.upper[k] = spec.lower, spec.upper
            self.velocity_limit[k], self.effort_limit[k] = spec.velocity, spec.effort
            self.damping[k] = spec.damping
        # A follower's limits narrow its leader's range; its friction acts through the coupling
        # (tau_f = d_f m v, generalised force m tau_f).
        for name, mim in self.mimic.items():
            if mim.leader not in index:
                continue
            k, m, spec = index[mim.leader], mim.multiplier, specs[name]
            if m != 0:
                bounds = sorted(((spec.lower - mim.offset) / m, (spec.upper - mim.offset) / m))
                self.lower[k] = max(self.lower[k], bounds[0])
                self.upper[k] = min(self.upper[k], bounds[1])
                self.velocity_limit[k] = min(self.velocity_limit[k], spec.velocity / abs(m))
            self.damping[k] += m * m * spec.damping
            if not self.lower[k] < self.upper[k]:
                raise ModelError(f'the limits of mimic joint {name!r} leave its leader '
                                 f'{mim.leader!r} no range to move in')
        if friction is not None:
            if isinstance(friction, (int, float)):
                self.damping[:] = float(friction)
            else:
                for name, value in friction.items():
                    if name not in self.joint_names:
                        raise UnknownJoint(name, self.joint_names)
                    self.damping[self.joint_names.index(name)] = float(value)
        if np.any(self.damping < 0) or not np.all(np.isfinite(self.damping)):
            raise ModelError(f'joint friction must be finite and >= 0, got {self.damping}')
        for name, (lo, hi) in (limits or {}).items():
            if name not in self.joint_names:
                raise UnknownJoint(name, self.joint_names)
            k = self.joint_names.index(name)
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ModelError(f'limits of {name!r} must be finite, got [{lo}, {hi}]')
            if not lo < hi:
                raise ModelError(f'limits of {name!r}: lower {lo} is not below upper {hi}')
            self.lower[k] = max(self.lower[k], float(lo))
            self.upper[k] = min(self.upper[k], float(hi))
            if not self.lower[k] < self.upper[k]:
                raise ModelError(f'limits of {name!r} do not overlap the URDF limits')
        #: planning joints whose angle wraps (continuous joints: no position limits)
        self.continuous = np.array([self._kinds[self._pin_joint[name]][2] and
                                    not np.isfinite(self.lower[k]) and
                                    not np.isfinite(self.upper[k])
                                    for k, name in enumerate(self.joint_names)], dtype=bool)
        if frame_drag is not None:
            if not (self.model.existFrame(frame_drag.frame)):
                raise ModelError(f'frame drag: unknown frame {frame_drag.frame!r}')
            if frame_drag.c_lin < 0 or frame_drag.c_ang < 0:
                raise ModelError('frame drag coefficients must be >= 0')
        self._check_inertias()
        self._build()
        self._check_mass_matrix()

    # --- validation -----------------------------------------------------------------------

    def _check_inertias(self):
        for i in range(1, self.model.njoints):
            inertia = self.model.inertias[i]
            name = self.model.names[i]
            if not np.isfinite(inertia.mass) or inertia.mass < 0:
                raise ModelError(f'body of joint {name!r} has mass {inertia.mass}')
            eig = np.linalg.eigvalsh(inertia.inertia)
            if not np.all(np.isfinite(eig)) or eig.min() < -1e-12:
                raise ModelError(f'body of joint {name!r} has a rotational inertia that is not '
                                 f'positive semi-definite (eigenvalues {eig})')

    #: configurations at which the mass matrix is checked, and the relative eigenvalue below
    #: which it counts as singular (the smallest over the bundled and example-robot-data arms'
    #: ranges is above 1e-4 of the largest).
    MASS_SAMPLES = 256
    SINGULAR_RATIO = 1e-9

    def mass_matrix_samples(self, count: int, seed: int = 0) -> np.ndarray:
        """Configurations over the joint ranges, shape (count, n), biased to special angles.

        Each joint takes, with probability 1/2, one of its limits, 0, +-pi/2 or +-pi (within
        its range; the mechanisms' singular configurations lie there: aligned axes, folded
        links), else a uniform value in its range (continuous joints: [-pi, pi]; unbounded
        prismatic joints: [-1, 1] m).
        """
        rng = np.random.default_rng(seed)
        lo = np.where(np.isfinite(self.lower), self.lower, -math.pi)
        hi = np.where(np.isfinite(self.upper), self.upper, math.pi)
        Q = rng.uniform(lo, hi, size=(count, self.n))
        for k in range(self.n):
            special = [x for x in (lo[k], hi[k], 0.0, math.pi / 2, -math.pi / 2, math.pi,
                                   -math.pi) if lo[k] <= x <= hi[k]]
            pick = rng.random(count) < 0.5
            Q[pick, k] = rng.choice(special, size=int(pick.sum()))
        Q[0] = np.clip(0.0, lo, hi)
        return Q

    def _check_mass_matrix(self):
        r"""The mass matrix must be positive definite over the joint ranges, not only at one pose.

        Checked at :attr:`MASS_SAMPLES` configurations (:meth:`mass_matrix_samples`), then
        refined by a local minimisation of its smallest eigenvalue from the worst sample;
        singular means :math:`\lambda_{min}(M) \le` :attr:`SINGULAR_RATIO` times the largest
        diagonal entry met.
        """
        Q = self.mass_matrix_samples(self.MASS_SAMPLES)
        Ms = np.asarray(self.mass_matrix.map(len(Q))(Q.T)).reshape(self.n, len(Q), self.n)
        Ms = Ms.transpose(1, 0, 2)
        diag = np.einsum('kii->ki', Ms)
        scale = max(float(np.max(np.abs(diag))), 1e-300)
        for k, name in enumerate(self.joint_names):
            if np.all(diag[:, k] <= self.SINGULAR_RATIO * scale):
                raise ModelError(f'the mass matrix is singular: planning joint {name!r} moves no '
                                 'mass or inertia (zero masses beyond it?)')

        def ratio(M):
            return float(np.linalg.eigvalsh(0.5 * (M + M.T)).min()) / scale

        values = np.array([ratio(M) for M in Ms])
        worst = int(np.argmin(values))
        q_worst, r_worst = Q[worst], values[worst]
        if r_worst > self.SINGULAR_RATIO:
            import scipy.optimize
            lo = np.where(np.isfinite(self.lower), self.lower, -math.pi)
            hi = np.where(np.isfinite(self.upper), self.upper, math.pi)
            res = scipy.optimize.minimize(
                lambda q: ratio(np.asarray(self.mass_matrix(q))), q_worst, method='Powell',
                bounds=list(zip(lo, hi)), options=dict(maxfev=40 * self.n, xtol=1e-6))
            if res.fun < r_worst:
                q_worst, r_worst = res.x, float(res.fun)
        if not r_worst > self.SINGULAR_RATIO:
            q_txt = ', '.join(f'{n}={v:.4g}' for n, v in zip(self.joint_names, q_worst))
            raise ModelError(f'the mass matrix is singular (relative eigenvalue {r_worst:.3g}) '
                             f'at the configuration {q_txt}, inside the joint ranges: the '
                             'dynamics cannot be planned there')

    # --- symbolic dynamics ------------------------------------------------------------------

    def _forward_pass(self, q, v, a, gravity):
        """RNEA forward pass over the reduced model. Returns per-joint (R, p, vel, acc, oR, op).

        ``q``, ``v``, ``a`` are in the planning order; gravity enters as a base acceleration. A
        mimic follower's coordinate is ``multiplier * q[leader] + offset`` (its rates scale by
        the multiplier).
        """
        model = self.model
        out = {0: dict(oR=ca.DM.eye(3), op=ca.DM.zeros(3), vl=ca.DM.zeros(3),
                       va=ca.DM.zeros(3), al=-ca.DM(gravity), aa=ca.DM.zeros(3))}
        for i in range(1, model.njoints):
            kind, axis, _ = self._kinds[i]
            k, mult, offset = self._coord[i]
            if (mult, offset) == (1.0, 0.0):
                qk, vk, ak = q[k], v[k], a[k]
            else:
                qk, vk, ak = mult * q[k] + offset, mult * v[k], mult * a[k]
            placement = model.jointPlacements[i]
            Rp, pp = ca.DM(placement.rotation), ca.DM(placement.translation)
            ax = ca.DM(axis)
            if kind == 'revolute':
                R, p = Rp @ _rotation(axis, qk), pp
                sl, sa = ca.DM.zeros(3), ax
            else:
                R, p = Rp, pp + Rp @ (ax * qk)
                sl, sa = ax, ca.DM.zeros(3)
            par = out[model.parents[i]]
            vl, va = _act_inv_motion(R, p, par['vl'], par['va'])
            vl, va = vl + sl * vk, va + sa * vk
            al, aa = _act_inv_motion(R, p, par['al'], par['aa'])
            cl, cA = _cross_motion(vl, va, sl * vk, sa * vk)
            al, aa = al + sl * ak + cl, aa + sa * ak + cA
            out[i] = dict(R=R, p=p, vl=vl, va=va, al=al, aa=aa, sl=sl, sa=sa,
                          oR=par['oR'] @ R, op=par['op'] + par['oR'] @ p)
        return out

    def _rnea(self, q, v, a, gravity):
        model = self.model
        fw = self._forward_pass(q, v, a, gravity)
        f = {}
        for i in range(1, model.njoints):
            I = model.inertias[i]
            m, c, Ic = float(I.mass), ca.DM(I.lever), ca.DM(I.inertia)
            d = fw[i]
            fl, fa = _inertia_apply(m, c, Ic, d['al'], d['aa'])
            hl, ha = _inertia_apply(m, c, Ic, d['vl'], d['va'])
            xl, xa = _cross_force(d['vl'], d['va'], hl, ha)
            f[i] = [fl + xl, fa + xa]
        tau = [None] * self.n
        followers = []
        for i in range(model.njoints - 1, 0, -1):
            d = fw[i]
            k, mult, offset = self._coord[i]
            t = ca.dot(d['sl'], f[i][0]) + ca.dot(d['sa'], f[i][1])
            if (mult, offset) == (1.0, 0.0) and tau[k] is None:
                tau[k] = t
            else:  # a mimic follower: its torque acts on its leader through the multiplier
                followers.append((k, mult * t))
            parent = model.parents[i]
            if parent > 0:
                pl, pa = _act_force(d['R'], d['p'], f[i][0], f[i][1])
                f[parent][0] = f[parent][0] + pl
                f[parent][1] = f[parent][1] + pa
        for k, t in followers:
            tau[k] = tau[k] + t
        return ca.vertcat(*tau)

    def _potential(self, q):
        """Potential energy V(q) = -sum_i m_i g . c_i [J] (zero at the world origin)."""
        fw = self._forward_pass(q, ca.SX.zeros(self.n), ca.SX.zeros(self.n), np.zeros(3))
        V = 0
        for i in range(1, self.model.njoints):
            I = self.model.inertias[i]
            com_world = fw[i]['op'] + fw[i]['oR'] @ ca.DM(I.lever)
            V = V - float(I.mass) * ca.dot(ca.DM(self.gravity), com_world)
        return V

    def _frame_pose_velocity(self, q, v, frame: str):
        """World position of a frame, its rotation, and its velocity in its own coordinates."""
        fid = self.model.getFrameId(frame)
        fr = self.model.frames[fid]
        fw = self._forward_pass(q, v, ca.SX.zeros(self.n), np.zeros(3))
        jd = fw[fr.parentJoint]
        Rf, pf = ca.DM(fr.placement.rotation), ca.DM(fr.placement.translation)
        lin, ang = _act_inv_motion(Rf, pf, jd['vl'], jd['va'])
        pos = jd['op'] + jd['oR'] @ pf
        return pos, jd['oR'] @ Rf, lin, ang

    def _build(self):
        self._kinematics = {}  # drawing functions, built on first use
        n = self.n
        q, v, a = ca.SX.sym('q', n), ca.SX.sym('v', n), ca.SX.sym('a', n)
        tau = self._rnea(q, v, a, self.gravity)
        self.inverse_dynamics = ca.Function(
            'inverse_dynamics', [q, v, a], [tau], ['q', 'v', 'a'], ['tau'])
        tau0 = self._rnea(q, ca.SX.zeros(n), a, np.zeros(3))
        self.mass_matrix = ca.Function(
            'mass_matrix', [q], [ca.jacobian(tau0, a)], ['q'], ['M'])
        self.gravity_torque = ca.Function(
            'gravity_torque', [q], [self._rnea(q, ca.SX.zeros(n), ca.SX.zeros(n), self.gravity)],
            ['q'], ['grad_V'])
        self.bias = ca.Function(
            'bias', [q, v], [self._rnea(q, v, ca.SX.zeros(n), self.gravity)], ['q', 'v'], ['b'])
        self.coriolis = ca.Function(
            'coriolis', [q, v], [self._rnea(q, v, ca.SX.zeros(n), np.zeros(3))], ['q', 'v'],
            ['c'])
        self.potential = ca.Function('potential', [q], [self._potential(q)], ['q'], ['V'])
        D_frame = ca.SX.zeros(n, n)
        if self.frame_drag is not None:
            _, _, lin, ang = self._frame_pose_velocity(q, v, self.frame_drag.frame)
            J_lin, J_ang = ca.jacobian(lin, v), ca.jacobian(ang, v)
            D_frame = self.frame_drag.c_lin * (J_lin.T @ J_lin) \
                + self.frame_drag.c_ang * (J_ang.T @ J_ang)
        self.frame_drag_tensor = ca.Function('frame_drag_tensor', [q], [D_frame], ['q'], ['D'])
        self.drag_tensor = ca.Function('drag_tensor', [q], [D_frame + np.diag(self.damping)],
                                       ['q'], ['D'])
        for f in (self.inverse_dynamics, self.mass_matrix, self.gravity_torque, self.bias,
                  self.coriolis, self.potential, self.frame_drag_tensor, self.drag_tensor):
            assert not f.has_free()

    # --- numeric helpers --------------------------------------------------------------------

    def frame_position(self, frame: str):
        """CasADi function q -> world position [m] of a frame (built once per frame)."""
        key = ('position', frame)
        if key not in self._kinematics:
            q = ca.SX.sym('q', self.n)
            pos, _, _, _ = self._frame_pose_velocity(q, ca.SX.zeros(self.n), frame)
            self._kinematics[key] = ca.Function(f'position_{frame}', [q], [pos], ['q'], ['p'])
        return self._kinematics[key]

    def joint_positions(self):
        """CasADi function q -> 3 x njoints world positions of the joint frames (for drawing)."""
        if 'joints' not in self._kinematics:
            q = ca.SX.sym('q', self.n)
            fw = self._forward_pass(q, ca.SX.zeros(self.n), ca.SX.zeros(self.n), np.zeros(3))
            pts = ca.horzcat(*[fw[i]['op'] for i in range(self.model.njoints)])
            self._kinematics['joints'] = ca.Function('joint_positions', [q], [pts], ['q'],
                                                     ['points'])
        return self._kinematics['joints']

    def to_pinocchio(self, q: np.ndarray) -> np.ndarray:
        """Planning-order joint vector -> pinocchio configuration of the reduced model."""
        qp = pin.neutral(self.model)
        for i, (k, mult, offset) in self._coord.items():
            iq, value = self.model.idx_qs[i], mult * q[k] + offset
            if self._kinds[i][2]:
                qp[iq:iq + 2] = (math.cos(value), math.sin(value))
            else:
                qp[iq] = value
        return qp

    def to_pinocchio_velocity(self, v: np.ndarray) -> np.ndarray:
        """Planning-order velocity (or acceleration) -> pinocchio's of the reduced model."""
        vp = np.zeros(self.model.nv)
        for i, (k, mult, _) in self._coord.items():
            vp[self.model.idx_vs[i]] = mult * v[k]
        return vp

    def from_pinocchio_velocity(self, vp: np.ndarray) -> np.ndarray:
        """Pinocchio generalised forces (e.g. torques) of the reduced model -> planning order.

        A mimic follower's force acts on its leader through the coupling: the transpose of
        :meth:`to_pinocchio_velocity`'s map.
        """
        out = np.zeros(self.n)
        for i, (k, mult, _) in self._coord.items():
            out[k] += mult * vp[self.model.idx_vs[i]]
        return out

    @property
    def fingerprint(self) -> str:
        """Hash of everything the symbolic functions depend on (for the compiled-code cache)."""
        h = hashlib.sha256()
        h.update(self.urdf_text.encode())
        h.update(repr((self.joint_names, sorted(self.locked.items()), self.gravity.tolist(),
                       self.damping.tolist(), self.frame_drag)).encode())
        return h.hexdigest()[:16]
