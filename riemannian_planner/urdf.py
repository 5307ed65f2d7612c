r"""The robot description as written: a URDF read and validated from its XML, before any model.

urdfdom (the parser inside pinocchio) silently drops or twists what it cannot use: an inertia
with ``iyy="nan"`` makes it drop the link's whole ``<inertial>``, inverted limits pass, a mimic
joint becomes an independent joint. This module therefore reads the XML a second time, with
yourdfpy (which parses it independently of urdfdom), and refuses a description whose numbers a
model could not be right with:

* joint types: ``revolute``, ``continuous``, ``prismatic`` (any axis) and ``fixed`` are
  supported; ``floating`` and ``planar`` joints are read, and the model holds them at their
  zero pose (:data:`HELD_TYPES`); any other type is refused by name;
* inertias: mass finite and :math:`\ge 0`, the rotational inertia finite, symmetric and
  positive semi-definite, the origins finite;
* limits: finite where given, ``lower < upper``, velocity and effort :math:`\ge 0`;
* mimic joints: the leader exists and moves, multiplier and offset finite, no cycles. A mimic
  joint is never planned: it moves as :math:`q_f = m\,q_l + b` with its (ultimate) leader.

Nothing here reads a file a URDF names: meshes are never loaded (yourdfpy gets a filename
handler that refuses every path).
"""
from __future__ import annotations

import dataclasses
import io
import math
import os
import xml.etree.ElementTree as ET
from typing import Dict, Optional, Tuple

import numpy as np

from .exceptions import ModelError, UnsupportedJoint

__all__ = ['MAX_URDF_BYTES', 'MAX_LINKS', 'JointSpec', 'Mimic', 'load_urdf_text',
           'check_urdf_text', 'read_joints']

MAX_URDF_BYTES = 5_000_000
MAX_LINKS = 1000

MOVABLE_TYPES = ('revolute', 'continuous', 'prismatic')
#: joints of several degrees of freedom (a mobile base's, a free object's): never planned,
#: held at their zero pose (the arm is planned in the frame they carry)
HELD_TYPES = ('floating', 'planar')
SUPPORTED_TYPES = MOVABLE_TYPES + ('fixed',) + HELD_TYPES


@dataclasses.dataclass(frozen=True)
class Mimic:
    r"""A mimic joint's coupling to its leader.

    :math:`q = \text{multiplier}\,q_{leader} + \text{offset}`.
    """

    leader: str
    multiplier: float
    offset: float


@dataclasses.dataclass(frozen=True)
class JointSpec:
    """One URDF joint as the XML states it.

    Attributes:
        name, type: the joint's name and URDF type.
        axis: unit axis in the joint frame, shape (3,).
        lower, upper: position limits [rad or m]; -inf/inf where the URDF gives none.
        velocity, effort: limits [rad/s or m/s, N m or N]; inf where absent or 0.
        damping: ``<dynamics damping>`` [N m s/rad or N s/m].
        mimic: the coupling to the ultimate (non-mimic) leader, or None.
    """

    name: str
    type: str
    axis: Tuple[float, float, float]
    lower: float
    upper: float
    velocity: float
    effort: float
    damping: float
    mimic: Optional[Mimic] = None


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
    of links, no link the child of two joints.
    """
    if len(text) > MAX_URDF_BYTES:
        raise ModelError(f'the URDF is {len(text)} bytes, more than the {MAX_URDF_BYTES} allowed')
    head = text.lower()
    if '<!doctype' in head or '<!entity' in head:
        raise ModelError('the URDF contains a DOCTYPE or ENTITY declaration; entities are not '
                         'allowed in robot descriptions')
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f'the URDF is not well-formed XML: {exc}') from None
    if root.tag != 'robot':
        raise ModelError(f'the URDF root element is <{root.tag}>, not <robot>')
    links = root.findall('link')
    if len(links) > MAX_LINKS:
        raise ModelError(f'the URDF has {len(links)} links, more than the {MAX_LINKS} allowed')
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


def _refuse_files(fname: str) -> str:
    raise ModelError(f'the URDF names the file {fname!r}; robot descriptions may not make the '
                     'planner read files')


def _finite(values, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ModelError(f'{what} is not finite: {arr.tolist()}')
    return arr


def _check_inertial(link) -> None:
    inertial = link.inertial
    if inertial is None:
        return
    mass = inertial.mass
    if mass is None or not math.isfinite(float(mass)) or float(mass) < 0:
        raise ModelError(f'link {link.name!r} has mass {mass!r}: masses must be finite and '
                         'non-negative')
    if inertial.origin is not None:
        _finite(inertial.origin, f'the inertial origin of link {link.name!r}')
    if inertial.inertia is None:
        return
    I = _finite(inertial.inertia, f'the inertia of link {link.name!r}')
    eig = np.linalg.eigvalsh(0.5 * (I + I.T))
    if eig.min() < -1e-12 * max(1.0, abs(eig).max()):
        raise ModelError(f'link {link.name!r} has a rotational inertia that is not positive '
                         f'semi-definite (eigenvalues {np.round(eig, 12).tolist()})')


def _resolve_mimic(name: str, raw: Dict[str, object], types: Dict[str, str]) -> Mimic:
    """Follow mimic chains to the first joint that is not a mimic joint."""
    multiplier, offset, seen, current = 1.0, 0.0, [name], name
    while raw.get(current) is not None:
        m = raw[current]
        leader = m.joint
        mult = 1.0 if m.multiplier is None else float(m.multiplier)
        off = 0.0 if m.offset is None else float(m.offset)
        if not (math.isfinite(mult) and math.isfinite(off)):
            raise ModelError(f'mimic joint {current!r}: multiplier {mult} and offset {off} must '
                             'be finite')
        if leader not in types:
            raise ModelError(f'mimic joint {current!r} follows {leader!r}, which is not a joint '
                             'of the URDF')
        if types[leader] not in MOVABLE_TYPES:
            raise ModelError(f'mimic joint {current!r} follows {leader!r}, a {types[leader]} '
                             'joint that does not move')
        if leader in seen:
            raise ModelError(f'mimic joints {" -> ".join(seen + [leader])} form a cycle')
        # q_current = mult * q_leader + off, q_leader = (its own chain)
        multiplier, offset = multiplier * mult, offset + multiplier * off
        seen.append(leader)
        current = leader
    return Mimic(current, multiplier, offset)


def _limits(j) -> Tuple[float, float, float, float]:
    """(lower, upper, velocity, effort) of a movable joint's ``<limit>``, validated: absent or
    continuous position limits are -inf/inf, absent or zero velocity and effort limits inf."""
    lim = j.limit
    lower, upper = -math.inf, math.inf
    if j.type != 'continuous':
        if any(x is not None and not math.isfinite(float(x)) for x in (lim.lower, lim.upper)):
            raise ModelError(f'joint {j.name!r} has non-finite position limits '
                             f'(lower {lim.lower}, upper {lim.upper})')
        if lim.lower is not None and lim.upper is not None:
            lower, upper = float(lim.lower), float(lim.upper)
            if not lower < upper:
                raise ModelError(f'joint {j.name!r} has inverted or empty position limits: '
                                 f'lower {lower:g} is not below upper {upper:g}')
    rates = []
    for what, x in (('velocity', lim.velocity), ('effort', lim.effort)):
        if x is None:  # absent: no limit
            rates.append(math.inf)
            continue
        x = float(x)
        if not math.isfinite(x) or x < 0:
            raise ModelError(f'joint {j.name!r} has {what} limit {x:g}: limits must be finite '
                             'and non-negative')
        rates.append(x if x > 0 else math.inf)
    return lower, upper, rates[0], rates[1]


def read_joints(text: str) -> Dict[str, JointSpec]:
    """Every joint of a URDF (XML text, already passed :func:`check_urdf_text`), validated.

    Returns:
        ``{name: JointSpec}`` in document order.

    Raises:
        UnsupportedJoint: an unknown joint type (naming the joint).
        ModelError: anything a correct model could not be built from (naming it).
    """
    import yourdfpy  # the URDF reader independent of urdfdom
    try:
        robot = yourdfpy.URDF.load(io.BytesIO(text.encode('utf-8')), build_scene_graph=False,
                                   build_collision_scene_graph=False, load_meshes=False,
                                   load_collision_meshes=False,
                                   filename_handler=_refuse_files).robot
    except ModelError:
        raise
    except Exception as exc:  # noqa: BLE001 - yourdfpy raises ValueError, KeyError, lxml errors
        raise ModelError(f'the URDF cannot be read: {type(exc).__name__}: {exc}') from None
    for link in robot.links:
        _check_inertial(link)
    types = {j.name: j.type for j in robot.joints}
    raw_mimic = {j.name: j.mimic for j in robot.joints}
    out = {}
    for j in robot.joints:
        if j.type not in SUPPORTED_TYPES:
            raise UnsupportedJoint(j.name, j.type)
        if j.origin is not None:
            _finite(j.origin, f'the origin of joint {j.name!r}')
        lower, upper, velocity, effort = -math.inf, math.inf, math.inf, math.inf
        axis = (1.0, 0.0, 0.0)
        if j.type in MOVABLE_TYPES:
            a = _finite(j.axis if j.axis is not None else (1.0, 0.0, 0.0),
                        f'the axis of joint {j.name!r}')
            if np.linalg.norm(a) < 1e-9:
                raise ModelError(f'joint {j.name!r} has a zero axis')
            axis = tuple((a / np.linalg.norm(a)).tolist())
            if j.limit is not None:
                lower, upper, velocity, effort = _limits(j)
        damping = 0.0
        if j.dynamics is not None and j.dynamics.damping is not None:
            damping = float(j.dynamics.damping)
            if not math.isfinite(damping) or damping < 0:
                raise ModelError(f'joint {j.name!r} has damping {damping:g}: it must be finite '
                                 'and non-negative')
        mimic = None
        if j.mimic is not None and j.type in MOVABLE_TYPES:
            mimic = _resolve_mimic(j.name, raw_mimic, types)
        out[j.name] = JointSpec(j.name, j.type, axis, lower, upper, velocity, effort, damping,
                                mimic)
    return out
