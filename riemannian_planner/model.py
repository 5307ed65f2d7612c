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

__all__ = ['FrameDrag', 'RobotModel', 'load_urdf_text', 'check_urdf_text', 'bundled_urdf']

DEFAULT_GRAVITY = (0.0, 0.0, -9.81)

_CONFIG_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'config')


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


MAX_URDF_BYTES = 5_000_000
MAX_LINKS = 1000
MAX_PLANNING_JOINTS = 32


def load_urdf_text(urdf: str) -> str:
    """Return URDF XML from either XML text or a file path."""
    if urdf.lstrip().startswith('<'):
        return urdf
    if not os.path.isfile(urdf):
        raise ModelError(f'URDF file not found: {urdf}')
    if os.path.getsize(urdf) > MAX_URDF_BYTES:
        raise ModelError(f'URDF file {urdf} is larger than {MAX_URDF_BYTES} bytes')
    with open(urdf, 'r', encoding='utf-8') as f:
        return f.read()


def check_urdf_text(text: str) -> None:
    """Refuse hostile or absurd robot descriptions before any parser sees them.

    No document type declarations (they carry entity definitions: "billion laughs" bombs and
    external entities, which could make a parser read files), a bounded size, a bounded number
    of links. Nothing in a URDF makes this package read a file: pinocchio builds the kinematic
    and inertial model only, and meshes are never loaded.
    """
    if len(text) > MAX_URDF_BYTES:
        raise ModelError(f'the URDF is {len(text)} bytes, more than the {MAX_URDF_BYTES} allowed')
    head = text.lower()
    if '<!doctype' in head or '<!entity' in head:
        raise ModelError('the URDF contains a DOCTYPE or ENTITY declaration; entities are not '
                         'allowed in robot descriptions')
    import xml.etree.ElementTree as ET
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f'the URDF is not well-formed XML: {exc}') from None
    if root.tag != 'robot':
        raise ModelError(f'the URDF root element is <{root.tag}>, not <robot>')
    links = root.findall('link')
    if len(links) > MAX_LINKS:
        raise ModelError(f'the URDF has {len(links)} links, more than the {MAX_LINKS} allowed')
    for link in links:
        mass = link.find('inertial/mass')
        if mass is not None:
            try:
                value = float(mass.get('value', 'nan'))
            except ValueError:
                value = float('nan')
            if not math.isfinite(value) or value < 0:
                raise ModelError(f'link {link.get("name")!r} has mass {mass.get("value")!r}: '
                                 'masses must be finite and non-negative')
    children = {}
    for joint in root.findall('joint'):
        child = joint.find('child')
        if child is None:
            raise ModelError(f'joint {joint.get("name")!r} has no child link')
        name = child.get('link')
        if name in children:
            raise ModelError(f'link {name!r} is the child of two joints ({children[name]!r} and '
                             f'{joint.get("name")!r}): kinematic loops are not supported')
        children[name] = joint.get('name')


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


_AXES = {'X': np.array([1.0, 0, 0]), 'Y': np.array([0, 1.0, 0]), 'Z': np.array([0, 0, 1.0])}


def _joint_kind(jmodel):
    """('revolute'|'prismatic', axis, is_continuous) for a pinocchio joint model."""
    name = jmodel.shortname()
    for prefix, kind in (('JointModelR', 'revolute'), ('JointModelP', 'prismatic')):
        if not name.startswith(prefix):
            continue
        rest = name[len(prefix):]
        if rest in _AXES:
            return kind, _AXES[rest], False
        if rest in ('evoluteUnaligned', 'rismaticUnaligned'):
            return kind, np.asarray(jmodel.extract().axis, dtype=float), False
        if rest.startswith('UB') and rest[2:] in _AXES:
            return 'revolute', _AXES[rest[2:]], True
        if rest == 'evoluteUnboundedUnaligned':
            return 'revolute', np.asarray(jmodel.extract().axis, dtype=float), True
    raise UnsupportedJoint('?', name)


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
        try:
            full = pin.buildModelFromXML(self.urdf_text)
        except Exception as exc:  # noqa: BLE001 - pinocchio raises bare RuntimeError/ValueError
            raise ModelError(f'pinocchio cannot parse the URDF: {exc}') from exc
        self.full_model = full
        movable = [full.names[i] for i in range(1, full.njoints)]
        for i in range(1, full.njoints):
            try:
                _joint_kind(full.joints[i])
            except UnsupportedJoint as exc:
                raise UnsupportedJoint(full.names[i], exc.kind) from None
        if joints is None:
            joints = movable
        joints = list(joints)
        if not joints:
            raise ModelError('no planning joints')
        if len(joints) > MAX_PLANNING_JOINTS:
            raise ModelError(f'{len(joints)} planning joints; at most {MAX_PLANNING_JOINTS} are '
                             'supported (lock the others)')
        if len(set(joints)) != len(joints):
            raise ModelError(f'duplicate planning joint names in {joints}')
        for name in joints:
            if name not in movable:
                raise UnknownJoint(name, movable)
        locked = dict(locked or {})
        for name in locked:
            if name not in movable:
                raise UnknownJoint(name, movable)
            if name in joints:
                raise ModelError(f'joint {name!r} is both planned and locked')
        self.joint_names = tuple(joints)
        self.locked = {name: float(locked.get(name, 0.0)) for name in movable
                       if name not in joints}
        self.gravity = np.asarray(gravity, dtype=float).reshape(3)
        self.frame_drag = frame_drag

        # Reduce to the planning joints (pinocchio merges locked bodies into their parents).
        q_ref = pin.neutral(full)
        for name, value in self.locked.items():
            jid = full.getJointId(name)
            kind, _, continuous = _joint_kind(full.joints[jid])
            iq = full.idx_qs[jid]
            if continuous:
                q_ref[iq:iq + 2] = (math.cos(value), math.sin(value))
            else:
                q_ref[iq] = value
        lock_ids = [full.getJointId(name) for name in self.locked]
        model = pin.buildReducedModel(full, lock_ids, q_ref) if lock_ids else full.copy()
        # buildReducedModel keeps the URDF order; the planning order may differ.
        self.model = model
        self._pin_joint = {model.names[i]: i for i in range(1, model.njoints)}
        self.n = len(self.joint_names)
        self._order = [self._pin_joint[name] for name in self.joint_names]
        self._kinds = {i: _joint_kind(model.joints[i]) for i in range(1, model.njoints)}

        self.lower = np.empty(self.n)
        self.upper = np.empty(self.n)
        self.velocity_limit = np.empty(self.n)
        self.effort_limit = np.empty(self.n)
        self.damping = np.empty(self.n)
        for k, name in enumerate(self.joint_names):
            jid = full.getJointId(name)
            kind, _, continuous = _joint_kind(full.joints[jid])
            iq, iv = full.idx_qs[jid], full.idx_vs[jid]
            if continuous:
                lo, hi = -np.inf, np.inf
            else:
                lo, hi = full.lowerPositionLimit[iq], full.upperPositionLimit[iq]
            # pinocchio fills absent limits with huge numbers; treat those as none.
            self.lower[k] = lo if abs(lo) < 1e10 else -np.inf
            self.upper[k] = hi if abs(hi) < 1e10 else np.inf
            vmax, emax = full.velocityLimit[iv], full.effortLimit[iv]
            self.velocity_limit[k] = vmax if 0 < vmax < 1e10 else np.inf
            self.effort_limit[k] = emax if 0 < emax < 1e10 else np.inf
            self.damping[k] = full.damping[iv]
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
            if not lo < hi:
                raise ModelError(f'limits of {name!r}: lower {lo} is not below upper {hi}')
            self.lower[k] = max(self.lower[k], float(lo))
            self.upper[k] = min(self.upper[k], float(hi))
            if not self.lower[k] < self.upper[k]:
                raise ModelError(f'limits of {name!r} do not overlap the URDF limits')
        if frame_drag is not None:
            if not (self.model.existFrame(frame_drag.frame)):
                raise ModelError(f'frame drag: unknown frame {frame_drag.frame!r}')
            if frame_drag.c_lin < 0 or frame_drag.c_ang < 0:
                raise ModelError('frame drag coefficients must be >= 0')
        self._check_inertias()
        self._build()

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
        M = pin.crba(self.model, self.model.createData(),
                    pin.neutral(self.model))
        if np.linalg.eigvalsh(0.5 * (M + M.T)).min() <= 0:
            raise ModelError('the mass matrix is singular: a planning joint moves no mass')

    # --- symbolic dynamics ------------------------------------------------------------------

    def _forward_pass(self, q, v, a, gravity):
        """RNEA forward pass over the reduced model. Returns per-joint (R, p, vel, acc, oR, op).

        ``q``, ``v``, ``a`` are in the planning order; gravity enters as a base acceleration.
        """
        model = self.model
        qi = {self._order[k]: k for k in range(self.n)}
        out = {0: dict(oR=ca.DM.eye(3), op=ca.DM.zeros(3), vl=ca.DM.zeros(3),
                       va=ca.DM.zeros(3), al=-ca.DM(gravity), aa=ca.DM.zeros(3))}
        for i in range(1, model.njoints):
            kind, axis, _ = self._kinds[i]
            k = qi[i]
            placement = model.jointPlacements[i]
            Rp, pp = ca.DM(placement.rotation), ca.DM(placement.translation)
            ax = ca.DM(axis)
            if kind == 'revolute':
                R, p = Rp @ _rotation(axis, q[k]), pp
                sl, sa = ca.DM.zeros(3), ax
            else:
                R, p = Rp, pp + Rp @ (ax * q[k])
                sl, sa = ax, ca.DM.zeros(3)
            par = out[model.parents[i]]
            vl, va = _act_inv_motion(R, p, par['vl'], par['va'])
            vl, va = vl + sl * v[k], va + sa * v[k]
            al, aa = _act_inv_motion(R, p, par['al'], par['aa'])
            cl, cA = _cross_motion(vl, va, sl * v[k], sa * v[k])
            al, aa = al + sl * a[k] + cl, aa + sa * a[k] + cA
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
        qi = {self._order[k]: k for k in range(self.n)}
        for i in range(model.njoints - 1, 0, -1):
            d = fw[i]
            tau[qi[i]] = ca.dot(d['sl'], f[i][0]) + ca.dot(d['sa'], f[i][1])
            parent = model.parents[i]
            if parent > 0:
                pl, pa = _act_force(d['R'], d['p'], f[i][0], f[i][1])
                f[parent][0] = f[parent][0] + pl
                f[parent][1] = f[parent][1] + pa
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
        for k, i in enumerate(self._order):
            iq = self.model.idx_qs[i]
            if self._kinds[i][2]:
                qp[iq:iq + 2] = (math.cos(q[k]), math.sin(q[k]))
            else:
                qp[iq] = q[k]
        return qp

    def to_pinocchio_velocity(self, v: np.ndarray) -> np.ndarray:
        """Planning-order velocity -> pinocchio velocity vector of the reduced model."""
        vp = np.zeros(self.model.nv)
        for k, i in enumerate(self._order):
            vp[self.model.idx_vs[i]] = v[k]
        return vp

    def from_pinocchio_velocity(self, vp: np.ndarray) -> np.ndarray:
        """Pinocchio velocity-space vector (e.g. torques) -> planning order."""
        return np.array([vp[self.model.idx_vs[i]] for i in self._order])

    @property
    def fingerprint(self) -> str:
        """Hash of everything the symbolic functions depend on (for the compiled-code cache)."""
        h = hashlib.sha256()
        h.update(self.urdf_text.encode())
        h.update(repr((self.joint_names, sorted(self.locked.items()), self.gravity.tolist(),
                       self.damping.tolist(), self.frame_drag)).encode())
        return h.hexdigest()[:16]
