"""The workcell over ROS: CollisionObject messages to and from the core's obstacles, the
scene's ADD / REMOVE / MOVE as MoveIt applies them, and markers for RViz and Foxglove."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Iterable, List, Optional

import numpy as np
import pinocchio as pin
from geometry_msgs.msg import Point, Pose
from shape_msgs.msg import SolidPrimitive
from visualization_msgs.msg import Marker, MarkerArray

from ..collision import Obstacle, Scene, Shape, pose_matrix
from ..exceptions import InvalidRequest
from riemannian_planner_interfaces.msg import CollisionObject

__all__ = ['obstacle_from_msg', 'request_obstacle', 'obstacle_to_msg', 'apply_objects',
           'scene_markers', 'path_markers', 'markers_frame', 'root_link', 'end_effector_frame']

_TYPES = {SolidPrimitive.BOX: 'box', SolidPrimitive.SPHERE: 'sphere',
          SolidPrimitive.CYLINDER: 'cylinder'}
_NAMES = {v: k for k, v in _TYPES.items()}


def _pose(p: Pose, where: str) -> np.ndarray:
    q = p.orientation
    if not all(np.isfinite([p.position.x, p.position.y, p.position.z])):
        _bad(where)
    return pose_matrix((p.position.x, p.position.y, p.position.z),
                       quaternion=(q.x, q.y, q.z, q.w), where=where)


def _bad(where):
    raise InvalidRequest(f'{where}: the pose is not finite', 'pose')


def _check_frame(msg: CollisionObject, base_frame: str):
    frame = msg.header.frame_id.lstrip('/')
    if frame not in ('', base_frame):
        raise InvalidRequest(f'obstacle {msg.id!r}: unknown frame {msg.header.frame_id!r}; '
                             f'poses are in the base frame {base_frame!r}', 'frame_id')


def obstacle_from_msg(msg: CollisionObject, base_frame: str) -> Obstacle:
    """The core obstacle of an ADD message (shapes posed in the base frame)."""
    _check_frame(msg, base_frame)
    where = f'obstacle {msg.id!r}'
    if len(msg.primitive_poses) != len(msg.primitives):
        raise InvalidRequest(f'{where}: {len(msg.primitives)} primitives but '
                             f'{len(msg.primitive_poses)} primitive poses', 'primitive_poses')
    base = _pose(msg.pose, where)
    shapes = []
    for i, (prim, pose) in enumerate(zip(msg.primitives, msg.primitive_poses)):
        kind = _TYPES.get(prim.type)
        if kind is None:
            raise InvalidRequest(f'{where}: primitive {i} has type {prim.type}; BOX, SPHERE '
                                 'and CYLINDER are supported', 'type')
        dims = list(prim.dimensions)
        if kind == 'cylinder':
            if len(dims) != 2:
                raise InvalidRequest(f'{where}: a CYLINDER takes (height, radius), got {dims}',
                                     'dimensions')
            dims = [dims[1], dims[0]]   # shape_msgs: (height, radius); the core: (radius, length)
        with np.errstate(over='ignore', invalid='ignore'):  # non-finite: refused by Shape
            placed = base @ _pose(pose, f'{where} primitive {i}')
        shapes.append(Shape(kind, tuple(dims), placed, source=f'{where} primitive {i}'))
    return Obstacle(msg.id, tuple(shapes), base)


def request_obstacle(msg: CollisionObject, base_frame: str) -> Obstacle:
    """The core obstacle of one of a request's own obstacles: an ADD, for that request alone
    (a REMOVE or MOVE there has nothing to act on, and was added as if it were an ADD)."""
    op = _byte(msg.operation)
    if op != _byte(CollisionObject.ADD):
        raise InvalidRequest(f'request obstacle {msg.id!r}: operation {op}; a request\'s '
                             'obstacles are added for that request alone: give ADD (0)',
                             'obstacles')
    return obstacle_from_msg(msg, base_frame)


def obstacle_to_msg(obstacle: Obstacle, base_frame: str) -> CollisionObject:
    msg = CollisionObject(id=obstacle.id, operation=CollisionObject.ADD)
    msg.header.frame_id = base_frame
    for s in obstacle.shapes:
        dims = list(s.size) if s.kind != 'cylinder' else [s.size[1], s.size[0]]
        msg.primitives.append(SolidPrimitive(type=_NAMES[s.kind], dimensions=dims))
        msg.primitive_poses.append(_pose_msg(s.pose))
    return msg


def _pose_msg(T: np.ndarray) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(x) for x in T[:3, 3])
    q = pin.Quaternion(T[:3, :3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (
        float(q.x), float(q.y), float(q.z), float(q.w))
    return p


def apply_objects(scene: Scene, objects: Iterable[CollisionObject], base_frame: str) -> Scene:
    """A copy of ``scene`` with every message's operation applied in order (the scene itself
    is left alone: all or none). Raises InvalidRequest naming the object."""
    out = scene.copy()
    objects = list(objects)
    for msg in objects:
        op = _byte(msg.operation)
        if op == _byte(CollisionObject.ADD):
            obstacle = obstacle_from_msg(msg, base_frame)
            try:
                out.add(obstacle)
            except InvalidRequest as exc:
                if len(objects) == 1:
                    raise
                # (the count in the message is the call's own, part way: say both)
                raise InvalidRequest(f'this call of {len(objects)} objects would bring the '
                                     f'scene of {len(scene.obstacles)} objects beyond '
                                     f'{out.max_objects} objects or shapes (max_scene_objects)'
                                     f' at {obstacle.id!r}; it is applied all or none: none '
                                     'applied', exc.field) from exc
        elif op == _byte(CollisionObject.REMOVE):
            if msg.id not in out.obstacles and len(objects) > 1:
                # (the scene as it was: the call's earlier objects are not applied either)
                raise InvalidRequest(f'no obstacle {msg.id!r} to remove in the scene of '
                                     f'{sorted(scene.obstacles) or "nothing"} or among this '
                                     f"call's earlier objects; it is applied all or none: "
                                     'none applied', 'id')
            out.remove(msg.id)
        elif op == _byte(CollisionObject.MOVE):
            _check_frame(msg, base_frame)
            out.move(msg.id, _pose(msg.pose, f'obstacle {msg.id!r}'))
        else:
            raise InvalidRequest(f'obstacle {msg.id!r}: unknown operation {op} (ADD 0, '
                                 'REMOVE 1, MOVE 3)', 'operation')
    return out


def _byte(value) -> int:
    """A message byte (rclpy gives bytes of length 1) as an int."""
    return value if isinstance(value, int) else ord(value)


def _shape_marker(shape: Shape, frame: str, ns: str, mid: int, color) -> Marker:
    m = Marker(ns=ns, id=mid, action=Marker.ADD)
    m.header.frame_id = frame
    m.pose = _pose_msg(shape.pose)
    if shape.kind == 'box':
        m.type = Marker.CUBE
        m.scale.x, m.scale.y, m.scale.z = shape.size
    elif shape.kind == 'sphere':
        m.type = Marker.SPHERE
        m.scale.x = m.scale.y = m.scale.z = 2 * shape.size[0]
    else:
        m.type = Marker.CYLINDER
        m.scale.x = m.scale.y = 2 * shape.size[0]
        m.scale.z = shape.size[1]
    m.color.r, m.color.g, m.color.b, m.color.a = color
    return m


def scene_markers(scene: Scene, frame: str) -> MarkerArray:
    """The workcell's shapes as markers (namespace 'scene'; a DELETEALL first)."""
    out = MarkerArray(markers=[Marker(action=Marker.DELETEALL, ns='scene')])
    k = 0
    for o in scene.obstacles.values():
        for s in o.shapes:
            out.markers.append(_shape_marker(s, frame, 'scene', k, (0.6, 0.4, 0.2, 0.6)))
            k += 1
    return out


def path_markers(points: np.ndarray, frame: str, ok: bool = True,
                 stamp=None) -> MarkerArray:
    """The planned end-effector path, a line strip (namespace 'planned_path')."""
    m = Marker(ns='planned_path', id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
    m.header.frame_id = frame
    if stamp is not None:
        m.header.stamp = stamp
    m.pose.orientation.w = 1.0
    m.scale.x = 0.005
    m.color.r, m.color.g, m.color.b, m.color.a = (0.1, 0.8, 0.2, 1.0) if ok else \
        (0.9, 0.1, 0.1, 1.0)
    m.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in points]
    return MarkerArray(markers=[m])


def markers_frame(model) -> str:
    """The base frame of a model: its URDF's root link."""
    return root_link(model.urdf_text)


def root_link(urdf_text: str) -> str:
    root = ET.fromstring(urdf_text)
    children = {j.find('child').get('link') for j in root.findall('joint')}
    links: List[str] = [lk.get('name') for lk in root.findall('link')]
    roots = [lk for lk in links if lk not in children]
    return roots[0] if roots else 'world'


def end_effector_frame(model) -> Optional[str]:
    """The last frame of the chain (the frame of the URDF's deepest link)."""
    frames = [f.name for f in model.model.frames if f.type == pin.BODY]
    return frames[-1] if frames else None
