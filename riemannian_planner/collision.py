r"""The robot's collision geometry, its workcell, and the exact clearance check (coal).

Three things live here, in the order a plan needs them:

* :func:`read_collision_shapes` reads the URDF's ``<collision>`` elements (box, sphere, cylinder,
  mesh). A mesh is read only through :class:`MeshResolver`: ``package://pkg/...`` resolves in
  the directories a user allows (and an optional package lookup, the ament index in the node),
  a relative name resolves beside the URDF file, and nothing else is read. An unresolvable,
  oversized or malformed mesh is refused with its name (:class:`~.exceptions.ModelError`).
* :class:`Scene` is the workcell: named obstacles made of primitives posed in the robot's base
  frame, changed by ADD / REMOVE / MOVE as MoveIt's ``CollisionObject`` is, bounded in size,
  each shape validated (finite pose, positive sizes, known type).
* :class:`RobotGeometry` pairs the shapes with the planning model's frames, lists the
  self-collision pairs (every pair of links except adjacent or rigidly joined links and the
  pairs an SRDF's ``<disable_collisions>`` names), and :meth:`RobotGeometry.checker` builds a
  :class:`CollisionChecker` on pinocchio's geometry model with coal: signed distances on the
  exact shapes (meshes as BVH triangle models), checked along a trajectory densely enough that
  no point of the robot moves more than :attr:`CollisionChecker.STEP` between checks.

The smooth approximation that the optimiser sees is in :mod:`riemannian_planner.clearance`.
Links not moved by any planning joint are not checked against the workcell: nothing a plan does
changes their distance (a base bolted to its table touches it by design).

Size: the exact geometry is one concept in three steps (reading it, the workcell, the check),
whose types (Shape, Obstacle, Scene, Contact) each step uses; the smooth approximation is
apart (:mod:`.clearance`).
"""
from __future__ import annotations

import copy
import dataclasses
import math
import os
import xml.etree.ElementTree as ET
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import coal
import numpy as np
import pinocchio as pin

from .exceptions import InvalidRequest, ModelError

__all__ = ['PRIMITIVES', 'Shape', 'Obstacle', 'Scene', 'MeshResolver', 'read_collision_shapes',
           'read_srdf_disabled', 'RobotGeometry', 'CollisionChecker', 'Contact',
           'robot_geometry']

PRIMITIVES = ('box', 'sphere', 'cylinder')
MESH_EXTENSIONS = ('.stl', '.obj', '.ply')
MAX_MESH_BYTES = 20_000_000
MAX_MESH_TRIANGLES = 200_000
MAX_SIZE = 100.0  # [m]: larger obstacles are refused (a typo, or the world itself)
#: [m]: shapes posed farther than this from their frame's origin (along an axis) are refused
#: (a typo; from 1e154 m on, the distances overflow and every start is found in collision)
MAX_DISTANCE = 1e3


def pose_matrix(xyz=(0, 0, 0), rpy=None, quaternion=None, where: str = '') -> np.ndarray:
    """A 4x4 homogeneous pose from a translation and roll-pitch-yaw or a (x, y, z, w)
    quaternion (normalised; a zero or non-finite one is refused, naming ``where``: the
    object it poses)."""
    T = np.eye(4)
    T[:3, 3] = np.asarray(xyz, dtype=float)
    if quaternion is not None:
        qv = np.asarray(quaternion, dtype=float)
        norm = float(np.linalg.norm(qv)) if np.all(np.isfinite(qv)) else float('nan')
        if not (math.isfinite(norm) and norm > 1e-9):
            raise InvalidRequest(f'{where}: ' * bool(where) + f'orientation {qv.tolist()} is '
                                 'not a rotation quaternion', 'pose')
        x, y, z, w = qv / norm
        T[:3, :3] = pin.Quaternion(w, x, y, z).toRotationMatrix()
    elif rpy is not None:
        T[:3, :3] = pin.rpy.rpyToMatrix(*np.asarray(rpy, dtype=float))
    return T


@dataclasses.dataclass(frozen=True)
class Shape:
    """One collision shape: a primitive or a triangle mesh, posed in its parent's frame.

    Attributes:
        kind: 'box' (size: x, y, z lengths), 'sphere' (size: radius), 'cylinder' (size:
            radius, length along z) or 'mesh' (size: scale x, y, z).
        pose: 4x4 pose in the parent frame (a link, or the base frame for obstacles).
        vertices, faces: the mesh (scaled), or None for a primitive.
        source: where it came from (a link name and mesh file, or an obstacle id).
    """

    kind: str
    size: Tuple[float, ...]
    pose: np.ndarray
    vertices: Optional[np.ndarray] = None
    faces: Optional[np.ndarray] = None
    source: str = ''

    def __post_init__(self):
        where = self.source or 'a shape'
        if self.kind not in PRIMITIVES + ('mesh',):
            raise InvalidRequest(f'{where}: unknown shape type {self.kind!r}; known are '
                                 f'{", ".join(PRIMITIVES)} and mesh', 'type')
        expect = {'box': 3, 'sphere': 1, 'cylinder': 2, 'mesh': 3}[self.kind]
        size = tuple(float(x) for x in self.size)
        if len(size) != expect:
            raise InvalidRequest(f'{where}: a {self.kind} takes {expect} dimensions, got '
                                 f'{len(size)}', 'dimensions')
        if not all(math.isfinite(x) and 0 < x <= MAX_SIZE for x in size):
            raise InvalidRequest(f'{where}: the {self.kind} dimensions {list(size)} must be '
                                 f'finite, positive and at most {MAX_SIZE} m', 'dimensions')
        pose = np.asarray(self.pose, dtype=float)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise InvalidRequest(f'{where}: the pose is not finite', 'pose')
        if float(np.max(np.abs(pose[:3, 3]))) > MAX_DISTANCE:
            raise InvalidRequest(f'{where}: the {self.kind} is posed at '
                                 f'{pose[:3, 3].tolist()}, farther than {MAX_DISTANCE:g} m from '
                                 'its frame\'s origin along an axis', 'pose')
        object.__setattr__(self, 'size', size)
        object.__setattr__(self, 'pose', pose)

    def geometry(self, convex: bool = False):
        """The coal collision geometry of this shape (a mesh as its triangles, or with
        ``convex`` as its convex hull: a hull's distances are never above the mesh's)."""
        if self.kind == 'box':
            return coal.Box(*self.size)
        if self.kind == 'sphere':
            return coal.Sphere(self.size[0])
        if self.kind == 'cylinder':
            return coal.Cylinder(self.size[0], self.size[1])
        if convex:
            import trimesh
            hull = trimesh.Trimesh(self.vertices, self.faces, process=False).convex_hull
            points, triangles = coal.StdVec_Vec3s(), coal.StdVec_Triangle()
            for v in np.asarray(hull.vertices, dtype=float):
                points.append(v)
            for f in np.asarray(hull.faces, dtype=int):
                triangles.append(coal.Triangle(int(f[0]), int(f[1]), int(f[2])))
            return coal.Convex(points, triangles)
        bvh = coal.BVHModelOBBRSS()
        bvh.beginModel(len(self.faces), len(self.vertices))
        bvh.addVertices(np.asarray(self.vertices, dtype=float))
        bvh.addTriangles(np.asarray(self.faces, dtype=int))
        bvh.endModel()
        return bvh

    def points(self) -> np.ndarray:
        """Points whose convex hull holds the shape, in the parent frame (for bounds)."""
        if self.kind == 'mesh':
            local = np.asarray(self.vertices)
        elif self.kind == 'box':
            h = np.asarray(self.size) / 2
            local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1)
                              for sz in (-1, 1)]) * h
        elif self.kind == 'sphere':
            r = self.size[0]
            local = np.vstack([np.eye(3) * r, -np.eye(3) * r]) * math.sqrt(3)
        else:
            r, h = self.size[0] * math.sqrt(2), self.size[1] / 2
            local = np.array([[sx * r, sy * r, sz * h] for sx in (-1, 1) for sy in (-1, 1)
                              for sz in (-1, 1)])
        return local @ self.pose[:3, :3].T + self.pose[:3, 3]

    def to_dict(self) -> dict:
        if self.kind == 'mesh':
            raise InvalidRequest(f'{self.source}: meshes cannot be recorded', 'type')
        return dict(type=self.kind, dimensions=list(self.size),
                    pose=self.pose.tolist())


@dataclasses.dataclass(frozen=True)
class Obstacle:
    """A named object of the workcell: primitives posed in the robot's base frame, and the
    object's own pose there (``pose``, 4x4; None: the base frame's origin), which a MOVE
    replaces."""

    id: str
    shapes: Tuple[Shape, ...]
    pose: Optional[np.ndarray] = dataclasses.field(default=None, compare=False)

    def __post_init__(self):
        if not isinstance(self.id, str) or not self.id.strip():
            raise InvalidRequest('an obstacle needs a non-empty id', 'id')
        if not self.shapes:
            raise InvalidRequest(f'obstacle {self.id!r} has no shapes', 'primitives')
        object.__setattr__(self, 'shapes', tuple(self.shapes))

    @classmethod
    def from_dict(cls, data: dict) -> 'Obstacle':
        """From ``{id, shapes: [{type, dimensions, pose (4x4) | position, orientation
        (x, y, z, w)}]}`` (a parameters file, a log); a single shape may be given inline."""
        if not isinstance(data, dict) or 'id' not in data:
            raise InvalidRequest(f'an obstacle must be a mapping with an id, got {data!r}', 'id')
        oid = str(data['id'])
        shapes = data.get('shapes', [data] if 'type' in data else [])
        out = []
        for s in shapes:
            if not isinstance(s, dict):
                raise InvalidRequest(f'obstacle {oid!r}: a shape must be a mapping', 'shapes')
            if 'pose' in s:
                pose = np.asarray(s['pose'], dtype=float)
            else:
                pose = pose_matrix(s.get('position', (0, 0, 0)),
                                   quaternion=s.get('orientation', (0, 0, 0, 1)),
                                   where=f'obstacle {oid!r}')
            dims = s.get('dimensions', ())
            dims = [dims] if isinstance(dims, (int, float)) else list(dims)
            out.append(Shape(str(s.get('type', '')), tuple(dims), pose,
                             source=f'obstacle {oid!r}'))
        # An object given as one shape is posed by it: a MOVE replaces that pose. (One of
        # several shapes is posed in the base frame: a MOVE takes the base's origin as the
        # object's pose.)
        return cls(oid, tuple(out), out[0].pose if 'shapes' not in data and out else None)

    def to_dict(self) -> dict:
        return dict(id=self.id, shapes=[s.to_dict() for s in self.shapes])

    def moved(self, pose: np.ndarray) -> 'Obstacle':
        """The obstacle at the object pose ``pose`` (MoveIt's MOVE: the new object pose, not
        a displacement; the shapes keep their poses relative to the object)."""
        pose = np.asarray(pose, dtype=float)
        old = np.eye(4) if self.pose is None else self.pose
        step = pose @ np.linalg.inv(old)
        return Obstacle(self.id, tuple(dataclasses.replace(s, pose=step @ s.pose)
                                       for s in self.shapes), pose)


class Scene:
    """The workcell: obstacles by id, in the robot's base frame, at most ``max_objects``."""

    ADD, REMOVE, MOVE = 0, 1, 2

    def __init__(self, obstacles: Iterable[Obstacle] = (), max_objects: int = 32):
        self.max_objects = int(max_objects)
        self.obstacles: Dict[str, Obstacle] = {}
        for o in obstacles:
            self.add(o)

    def copy(self) -> 'Scene':
        return Scene(self.obstacles.values(), self.max_objects)

    def add(self, obstacle: Obstacle) -> None:
        """Add an obstacle, or replace the one with its id (as MoveIt's ADD does). At most
        ``max_objects`` objects, and as many shapes in all: the optimiser's functions take
        one slot per shape (a scene of 32 objects of 32 spheres each had them built for 1024
        shapes, and the next plan waited 94 s)."""
        if obstacle.id not in self.obstacles and len(self.obstacles) >= self.max_objects:
            raise InvalidRequest(f'the scene holds {len(self.obstacles)} objects, the most '
                                 f'allowed (max_scene_objects); {obstacle.id!r} not added',
                                 'scene')
        shapes = len(obstacle.shapes) + sum(len(o.shapes) for k, o in self.obstacles.items()
                                            if k != obstacle.id)
        if shapes > self.max_objects:
            raise InvalidRequest(f'obstacle {obstacle.id!r} would bring the scene to {shapes} '
                                 f'shapes (primitives), more than the {self.max_objects} '
                                 'allowed (max_scene_objects, which bounds the shapes too); '
                                 'not added', 'scene')
        self.obstacles[obstacle.id] = obstacle

    def remove(self, oid: str) -> None:
        if oid not in self.obstacles:
            raise InvalidRequest(f'no obstacle {oid!r} in the scene to remove; it holds '
                                 f'{sorted(self.obstacles) or "nothing"}', 'id')
        del self.obstacles[oid]

    def move(self, oid: str, pose: np.ndarray) -> None:
        if oid not in self.obstacles:
            raise InvalidRequest(f'no obstacle {oid!r} in the scene to move', 'id')
        self.obstacles[oid] = self.obstacles[oid].moved(pose)

    def clear(self) -> None:
        self.obstacles.clear()

    def merged(self, extra: Iterable[Obstacle]) -> 'Scene':
        """This scene with a request's own obstacles added to it. They only add: one with
        the id of a workcell object (or of another of the request's) is refused, since
        replacing it would plan through the object it stands for. A request's obstacles have
        at most ``max_objects`` shapes in all, as the workcell (the optimiser's functions
        take a slot per shape, built before the plan: a request of 500 boxes took 29 s to
        be refused, and the next plain plan timed out)."""
        extra = list(extra)
        count = sum(len(o.shapes) for o in extra)
        if count > self.max_objects:
            raise InvalidRequest(f'the request carries {count} obstacle shapes (primitives), '
                                 f'more than the {self.max_objects} allowed '
                                 '(max_scene_objects, which bounds a request\'s obstacles as '
                                 'it bounds the workcell); not planned', 'obstacles')
        out = Scene(self.obstacles.values(),
                    max(self.max_objects, len(self.shapes)) + sum(len(o.shapes) for o in extra))
        for o in extra:
            if o.id in out.obstacles:
                where = ('the workcell' if o.id in self.obstacles
                         else "the request's obstacles")
                raise InvalidRequest(f'the request obstacle {o.id!r} has the id of an object '
                                     f'already in {where}; a request\'s obstacles add to the '
                                     f'workcell and never replace its objects: give it another '
                                     f'id', 'obstacles')
            out.add(o)
        return out

    @property
    def shapes(self) -> List[Shape]:
        return [s for o in self.obstacles.values() for s in o.shapes]

    def to_list(self) -> list:
        return [o.to_dict() for o in self.obstacles.values()]

    @classmethod
    def from_list(cls, data, max_objects: int = 32) -> 'Scene':
        if not isinstance(data, (list, tuple)):
            raise InvalidRequest('a scene must be a list of obstacles', 'scene')
        return cls([Obstacle.from_dict(d) for d in data], max_objects)

    def __len__(self):
        return len(self.obstacles)


class MeshResolver:
    """Where a URDF's mesh names may lead, and nowhere else.

    Args:
        urdf_dir: the URDF file's directory (relative names resolve here, and must stay inside
            it), or '' for a URDF given as text.
        package_dirs: directories holding packages: ``package://pkg/x`` is ``D/pkg/x``.
        package_lookup: optional ``pkg -> share directory`` (the ament index); may raise
            LookupError.
    """

    def __init__(self, urdf_dir: str = '', package_dirs: Sequence[str] = (),
                 package_lookup: Optional[Callable[[str], str]] = None):
        self.urdf_dir = os.path.realpath(urdf_dir) if urdf_dir else ''
        self.package_dirs = [os.path.realpath(d) for d in package_dirs]
        self.package_lookup = package_lookup

    def resolve(self, name: str) -> str:
        """The path of the mesh ``name``, or ModelError saying why not."""
        if name.startswith('package://'):
            rest = name[len('package://'):]
            pkg, _, rel = rest.partition('/')
            roots = [os.path.join(d, pkg) for d in self.package_dirs]
            if self.package_lookup is not None:
                try:
                    roots.append(os.path.realpath(self.package_lookup(pkg)))
                except (LookupError, ValueError, OSError):
                    pass
            for root in roots:
                path = os.path.realpath(os.path.join(root, rel))
                if _inside(path, root) and os.path.isfile(path):
                    return path
            raise ModelError(f'mesh {name!r}: package {pkg!r} is not found in the allowed '
                             f'mesh directories ({", ".join(self.package_dirs) or "none"})'
                             + (' or the ament index' if self.package_lookup else ''))
        if name.startswith('file://') or os.path.isabs(name) or '://' in name:
            raise ModelError(f'mesh {name!r}: only package:// names and names relative to the '
                             'URDF file are read')
        if not self.urdf_dir:
            raise ModelError(f'mesh {name!r}: a relative mesh name needs the URDF as a file')
        path = os.path.realpath(os.path.join(self.urdf_dir, name))
        if not _inside(path, self.urdf_dir):
            raise ModelError(f'mesh {name!r} leads outside the URDF\'s directory')
        if not os.path.isfile(path):
            raise ModelError(f'mesh {name!r} is not found beside the URDF')
        return path

    def load(self, name: str, scale=(1.0, 1.0, 1.0)) -> Tuple[np.ndarray, np.ndarray]:
        """(vertices, faces) of the mesh ``name``, scaled; refused by name when it cannot be
        resolved, is too large or is not a triangle mesh."""
        import trimesh  # the mesh reader that yourdfpy uses; only needed for meshes

        path = self.resolve(name)
        ext = os.path.splitext(path)[1].lower()
        if ext not in MESH_EXTENSIONS:
            raise ModelError(f'mesh {name!r}: format {ext or "(none)"} is not read; use '
                             f'{", ".join(MESH_EXTENSIONS)}')
        size = os.path.getsize(path)
        if size > MAX_MESH_BYTES:
            raise ModelError(f'mesh {name!r} is {size} bytes, more than {MAX_MESH_BYTES}')
        try:
            with open(path, 'rb') as f:  # a file object: trimesh resolves no side files
                mesh = trimesh.load(f, file_type=ext[1:], force='mesh', process=False)
            vertices = np.asarray(mesh.vertices, dtype=float)
            faces = np.asarray(mesh.faces, dtype=np.int64)
        except Exception as exc:  # noqa: BLE001 - trimesh raises many types on bad files
            raise ModelError(f'mesh {name!r} cannot be read: {exc}') from None
        if len(faces) == 0 or vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ModelError(f'mesh {name!r} holds no triangles')
        if len(faces) > MAX_MESH_TRIANGLES:
            raise ModelError(f'mesh {name!r} has {len(faces)} triangles, more than '
                             f'{MAX_MESH_TRIANGLES}')
        if not np.all(np.isfinite(vertices)) or faces.min() < 0 or \
                faces.max() >= len(vertices):
            raise ModelError(f'mesh {name!r} is malformed (non-finite vertices or bad faces)')
        return vertices * np.asarray(scale, dtype=float), faces


def _inside(path: str, root: str) -> bool:
    return os.path.commonpath([path, os.path.realpath(root)]) == os.path.realpath(root)


def _numbers(text: Optional[str], count: int, default, where: str) -> list:
    if text is None:
        return list(default)
    try:
        vals = [float(x) for x in text.split()]
    except ValueError:
        raise ModelError(f'{where}: {text!r} is not {count} numbers') from None
    if len(vals) != count or not all(math.isfinite(x) for x in vals):
        raise ModelError(f'{where}: {text!r} is not {count} finite numbers')
    return vals


def read_collision_shapes(urdf_text: str, resolver: MeshResolver) -> Dict[str, List[Shape]]:
    """The ``<collision>`` shapes of every link, posed in the link frame."""
    root = ET.fromstring(urdf_text)
    out: Dict[str, List[Shape]] = {}
    for link in root.findall('link'):
        name = link.get('name')
        for i, col in enumerate(link.findall('collision')):
            where = f'link {name!r} collision {i}'
            origin = col.find('origin')
            xyz = _numbers(origin.get('xyz') if origin is not None else None, 3, (0, 0, 0),
                           f'{where} origin xyz')
            rpy = _numbers(origin.get('rpy') if origin is not None else None, 3, (0, 0, 0),
                           f'{where} origin rpy')
            geom = col.find('geometry')
            if geom is None or len(geom) != 1:
                raise ModelError(f'{where}: <geometry> must hold exactly one shape')
            g = geom[0]
            pose = pose_matrix(xyz, rpy=rpy)
            try:
                if g.tag == 'box':
                    shape = Shape('box', _numbers(g.get('size'), 3, (), f'{where} box size'),
                                  pose, source=name)
                elif g.tag == 'sphere':
                    shape = Shape('sphere', _numbers(g.get('radius'), 1, (), f'{where} radius'),
                                  pose, source=name)
                elif g.tag == 'cylinder':
                    shape = Shape('cylinder',
                                  _numbers(g.get('radius'), 1, (), f'{where} radius')
                                  + _numbers(g.get('length'), 1, (), f'{where} length'),
                                  pose, source=name)
                elif g.tag == 'mesh':
                    fname = g.get('filename') or ''
                    scale = _numbers(g.get('scale'), 3, (1, 1, 1), f'{where} mesh scale')
                    vertices, faces = resolver.load(fname, scale)
                    shape = Shape('mesh', [abs(s) for s in scale], pose, vertices, faces,
                                  source=f'{name} ({fname})')
                else:
                    raise ModelError(f'{where}: unknown geometry <{g.tag}>')
            except InvalidRequest as exc:
                raise ModelError(f'{where}: {exc}') from None
            out.setdefault(name, []).append(shape)
    return out


def read_srdf_disabled(srdf: str) -> set:
    """The link pairs of an SRDF's ``<disable_collisions>``, as frozensets (text or a path)."""
    if not srdf:
        return set()
    text = srdf
    if not srdf.lstrip().startswith('<'):
        if not os.path.isfile(srdf):
            raise ModelError(f'SRDF file not found: {srdf}')
        if os.path.getsize(srdf) > 5_000_000:
            raise ModelError(f'SRDF file {srdf} is too large')
        with open(srdf, encoding='utf-8') as f:
            text = f.read()
    if '<!doctype' in text.lower() or '<!entity' in text.lower():
        raise ModelError('the SRDF contains a DOCTYPE or ENTITY declaration')
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f'the SRDF is not well-formed XML: {exc}') from None
    out = set()
    for d in root.iter('disable_collisions'):
        a, b = d.get('link1'), d.get('link2')
        if not a or not b:
            raise ModelError('an SRDF <disable_collisions> needs link1 and link2')
        out.add(frozenset((a, b)))
    return out


def robot_geometry(model, srdf: str = '', mesh_directories: Sequence[str] = (),
                   urdf_dir: str = '', package_lookup: Optional[Callable[[str], str]] = None
                   ) -> Optional['RobotGeometry']:
    """The collision geometry of a model (None when its URDF has no ``<collision>``): meshes
    resolve through ``package://`` in ``mesh_directories`` and ``package_lookup``, or beside
    the URDF file (``urdf_dir``); an SRDF (text or path) disables its pairs."""
    geometry = RobotGeometry(model, srdf=srdf, resolver=MeshResolver(
        urdf_dir, mesh_directories, package_lookup))
    return geometry if geometry.links else None


@dataclasses.dataclass(frozen=True)
class Contact:
    """The closest approach below the clearance margin: the two bodies, their signed distance
    [m] (negative: penetration), at which time [s]."""

    body_a: str
    body_b: str
    distance: float
    time: float = 0.0
    #: the distance the check required of this pair [m] (its margin; a stricter checker's
    #: may be more: :meth:`CollisionChecker.stricter`), or None (not from a check)
    required: Optional[float] = None

    def describe(self, margin: float = 0.0) -> str:
        what = (f'penetrate by {-self.distance * 1000:.1f} mm' if self.distance < 0 else
                f'come within {self.distance * 1000:.1f} mm (margin {margin * 1000:.1f} mm)')
        return f'{self.body_a} and {self.body_b} {what} at t = {self.time:.3f} s'


class RobotGeometry:
    """The collision shapes of a planning model's links and its self-collision pairs.

    Args:
        model: the :class:`~riemannian_planner.model.RobotModel`.
        shapes: link -> shapes (:func:`read_collision_shapes`); default: read from the model's
            URDF through ``resolver``.
        srdf: SRDF text or path whose ``<disable_collisions>`` pairs are not checked.
        resolver: the :class:`MeshResolver` for meshes (default: none may be read).
    """

    def __init__(self, model, shapes: Optional[Dict[str, List[Shape]]] = None, srdf: str = '',
                 resolver: Optional[MeshResolver] = None):
        self.model = model
        if shapes is None:
            shapes = read_collision_shapes(model.urdf_text, resolver or MeshResolver())
        red = model.model
        self.links: List[str] = []
        self.frames: Dict[str, int] = {}
        for link in shapes:
            if not red.existFrame(link):
                continue  # a link the reduced model merged away keeps its frame; else skip
            self.links.append(link)
            self.frames[link] = red.getFrameId(link)
        self.shapes = {link: list(shapes[link]) for link in self.links}
        self.disabled = read_srdf_disabled(srdf)
        unknown = {x for pair in self.disabled for x in pair} - set(self._urdf_links())
        if unknown:
            raise ModelError(f'the SRDF disables collisions of unknown links {sorted(unknown)}')
        joint_of = {link: red.frames[self.frames[link]].parentJoint for link in self.links}
        #: links that a planning joint moves (only these are checked against the workcell)
        self.moving = [link for link in self.links if joint_of[link] != 0]
        adjacent = self._adjacent_links()
        self.pairs: List[Tuple[str, str]] = []
        for i, a in enumerate(self.links):
            for b in self.links[i + 1:]:
                if joint_of[a] == joint_of[b] or frozenset((a, b)) in adjacent or \
                        frozenset((a, b)) in self.disabled:
                    continue  # rigidly joined, adjacent, or disabled by the SRDF
                self.pairs.append((a, b))

    def _urdf_links(self) -> List[str]:
        return [lk.get('name') for lk in ET.fromstring(self.model.urdf_text).findall('link')]

    def _adjacent_links(self) -> set:
        root = ET.fromstring(self.model.urdf_text)
        return {frozenset((j.find('parent').get('link'), j.find('child').get('link')))
                for j in root.findall('joint')}

    def checker(self, scene: Optional[Scene] = None, margin: float = 0.01) -> 'CollisionChecker':
        return CollisionChecker(self, scene or Scene(), margin)

    def link_placement(self, link: str) -> pin.SE3:
        fr = self.model.model.frames[self.frames[link]]
        return fr.placement


class CollisionChecker:
    """Signed distances on the exact shapes, by coal through pinocchio's geometry model.

    The pairs are the robot's self-collision pairs and every moving link against every
    obstacle shape. :meth:`check` walks a trajectory densely enough that no point of the robot
    moves more than :attr:`STEP` between two checked configurations.
    """

    STEP = 0.005  # [m]: the most any point of the robot moves between two checks

    def __init__(self, geometry: RobotGeometry, scene: Scene, margin: float,
                 convex: bool = False):
        if not (math.isfinite(margin) and margin >= 0):
            raise InvalidRequest(f'the clearance margin must be finite and >= 0, got {margin}',
                                 'clearance')
        self.geometry, self.scene, self.margin = geometry, scene, float(margin)
        self._pair_margin = None   # per pair, when stricter than the margin (stricter())
        # (the obstacles stay as they are in the convex checker: only the links' meshes
        # have hulls)
        self._convex_shapes = convex or not any(
            s.kind == 'mesh' for link in geometry.links for s in geometry.shapes[link])
        model = geometry.model.model
        gm = pin.GeometryModel()
        self._body = []  # geometry object index -> body name
        link_objects: Dict[str, List[int]] = {}
        for link in geometry.links:
            fid = geometry.frames[link]
            fr = model.frames[fid]
            for j, shape in enumerate(geometry.shapes[link]):
                placement = fr.placement * pin.SE3(shape.pose)
                obj = pin.GeometryObject(f'{link}/{j}', fr.parentJoint, fid, placement,
                                         shape.geometry(convex))
                link_objects.setdefault(link, []).append(gm.addGeometryObject(obj))
                self._body.append(link)
        obstacle_objects = []
        for o in scene.obstacles.values():
            for j, shape in enumerate(o.shapes):
                obj = pin.GeometryObject(f'{o.id}/{j}', 0, 0, pin.SE3(shape.pose),
                                         shape.geometry())
                obstacle_objects.append(gm.addGeometryObject(obj))
                self._body.append(o.id)
        for a, b in geometry.pairs:
            for i in link_objects[a]:
                for j in link_objects[b]:
                    gm.addCollisionPair(pin.CollisionPair(i, j))
        for link in geometry.moving:
            for i in link_objects[link]:
                for j in obstacle_objects:
                    gm.addCollisionPair(pin.CollisionPair(i, j))
        self.geometry_model = gm
        self._owner_of_pair = {}   # constraint names -> each pair's constraint index
        self._new_data(np.full(len(gm.collisionPairs), self.margin))
        # bounding radius of each moving link's shapes about its frame (for the step rule)
        self._radius = {}
        for link in geometry.links:
            pts = np.vstack([s.points() for s in geometry.shapes[link]])
            self._radius[link] = float(np.max(np.linalg.norm(pts, axis=1)))

    @property
    def convex(self) -> 'CollisionChecker':
        """The same pairs with every mesh as its convex hull: distances never above these
        (a link's hull holds it), 20-100 times faster on the UR5's meshes."""
        if not hasattr(self, '_convex'):
            self._convex = CollisionChecker(self.geometry, self.scene, self.margin, convex=True)
        return self._convex

    def stricter(self, extra: np.ndarray) -> 'CollisionChecker':
        """The same check, each pair held ``extra`` [m] (one value per pair, >= 0) farther
        than the margin: a motion that a sampled check passes may come nearer between its
        samples, so the plan is verified with room to spare before the final check at the
        margin (whose samples are other times). Shares the shapes (no geometry is built)."""
        extra = np.asarray(extra, dtype=float)
        if extra.shape != (self.pair_count,) or not np.all(extra >= 0):
            raise ValueError(f'stricter: one non-negative value per pair '
                             f'({self.pair_count}), got shape {extra.shape}')
        out = copy.copy(self)
        out.__dict__.pop('_convex', None)   # (its own, with its own data, if ever asked)
        out._new_data(self.margin + extra)
        out._pair_margin = self.margin + extra
        out._owner_of_pair = {}
        return out

    def _new_data(self, margins: np.ndarray) -> None:
        """Fresh pinocchio data for the geometry model, each pair's collision test at its
        distance in ``margins`` [m]."""
        self.data = self.geometry.model.model.createData()
        self.geometry_data = pin.GeometryData(self.geometry_model)
        for request, m in zip(self.geometry_data.collisionRequests, margins):
            # coal reports a collision when the distance is below the security margin: the
            # boolean test (early exits in the BVH) is ~40x faster than the distances
            request.security_margin = float(m)
            request.enable_contact = False

    def pair_owners(self, names: Sequence[str]) -> np.ndarray:
        """Per pair, the index in ``names`` of its clearance constraint (``'<link>/scene'``
        or ``'<a>/<b>'``), or -1."""
        names = tuple(names)
        if self._owner_of_pair.get(names) is None:
            index = {n: i for i, n in enumerate(names)}
            self._owner_of_pair[names] = np.array([index.get(
                f'{self._body[p.first]}/scene' if self._body[p.second] in self.scene.obstacles
                else f'{self._body[p.first]}/{self._body[p.second]}', -1)
                for p in self.geometry_model.collisionPairs], dtype=int)
        return self._owner_of_pair[names]

    def constraint_distances(self, q: np.ndarray, names: Sequence[str],
                             near: Optional[np.ndarray] = None, within=None) -> np.ndarray:
        """Exact distances [m] per clearance constraint (``'<link>/scene'``: the link to the
        nearest obstacle; ``'<a>/<b>'``: two links) at the rows of q: (rows, len(names)).
        Only where ``near`` (rows, len(names)) is True; inf elsewhere.

        ``within`` [m] (one value, or one per constraint): a pair whose convex hulls are at
        least this far apart is not measured on its meshes, and its hulls' distance stands, a
        lower bound of its meshes' (a mesh is never nearer than its hull). A link near one
        obstacle of three is measured on its mesh against that one alone (the meshes' pairs
        took 0.8 ms each, the hulls' 15 us, on the UR5 among a table and two boxes)."""
        model = self.geometry.model
        q = np.atleast_2d(q)
        names = tuple(names)
        owner = self.pair_owners(names)
        screen = self.convex if within is not None and not self._convex_shapes else None
        if screen is not None:
            limit = np.broadcast_to(np.asarray(within, dtype=float), (len(names),))
        out = np.full((len(q), len(names)), np.inf)
        owned = owner >= 0
        for r, x in enumerate(q):
            pairs = np.flatnonzero(owned & near[r][np.maximum(owner, 0)]) if near is not None \
                else np.flatnonzero(owned)
            if not len(pairs):
                continue
            qp = model.to_pinocchio(np.asarray(x, dtype=float))
            pin.updateGeometryPlacements(model.model, self.data, self.geometry_model,
                                         self.geometry_data, qp)
            if screen is not None:
                pin.updateGeometryPlacements(model.model, screen.data, screen.geometry_model,
                                             screen.geometry_data, qp)
            for k in pairs:
                k = int(k)
                d = math.inf
                if screen is not None:
                    pin.computeDistance(screen.geometry_model, screen.geometry_data, k)
                    d = screen.geometry_data.distanceResults[k].min_distance
                if screen is None or not d >= limit[owner[k]]:   # (NaN: measured)
                    pin.computeDistance(self.geometry_model, self.geometry_data, k)
                    d = self.geometry_data.distanceResults[k].min_distance
                if d < out[r, owner[k]]:
                    out[r, owner[k]] = d
        return out

    @property
    def pair_count(self) -> int:
        return len(self.geometry_model.collisionPairs)

    def distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance [m] of every pair at the planning configuration q."""
        model = self.geometry.model
        qp = model.to_pinocchio(np.asarray(q, dtype=float))
        pin.updateGeometryPlacements(model.model, self.data, self.geometry_model,
                                     self.geometry_data, qp)
        pin.computeDistances(self.geometry_model, self.geometry_data)
        return np.array([r.min_distance for r in self.geometry_data.distanceResults])

    def closest(self, q: np.ndarray, time: float = 0.0) -> Optional[Contact]:
        """The closest pair at q, or None when there are no pairs."""
        if not self.pair_count:
            return None
        d = self.distances(q)
        i = int(np.argmin(d))
        pair = self.geometry_model.collisionPairs[i]
        return Contact(self._body[pair.first], self._body[pair.second], float(d[i]), time)

    def violation(self, q: np.ndarray, time: float = 0.0) -> Optional[Contact]:
        """The closest pair nearer than the margin at q, or None."""
        if not self.pair_count:
            return None
        model = self.geometry.model
        qp = model.to_pinocchio(np.asarray(q, dtype=float))
        pin.updateGeometryPlacements(model.model, self.data, self.geometry_model,
                                     self.geometry_data, qp)
        if not pin.computeCollisions(self.geometry_model, self.geometry_data, False):
            return None
        best = None
        margin = self._pair_margin
        for k, res in enumerate(self.geometry_data.collisionResults):
            if res.isCollision():
                pin.computeDistance(self.geometry_model, self.geometry_data, k)
                d = float(self.geometry_data.distanceResults[k].min_distance)
                required = self.margin if margin is None else float(margin[k])
                if d < required and (best is None or d - required < best[1] - best[2]):
                    best = (k, d, required)
        if best is None:
            return None
        pair = self.geometry_model.collisionPairs[best[0]]
        return Contact(self._body[pair.first], self._body[pair.second], best[1], time,
                       required=best[2])

    def _motion_bound(self, qs: np.ndarray) -> np.ndarray:
        """An upper bound on how far any point of the robot moves between consecutive rows."""
        model = self.geometry.model
        pos, rot = [], []
        for q in qs:
            pin.framesForwardKinematics(model.model, self.data, model.to_pinocchio(q))
            pos.append([self.data.oMf[self.geometry.frames[lk]].translation.copy()
                        for lk in self.geometry.moving])
            rot.append([self.data.oMf[self.geometry.frames[lk]].rotation.copy()
                        for lk in self.geometry.moving])
        if not self.geometry.moving:
            return np.zeros(max(0, len(qs) - 1))
        pos, rot = np.array(pos), np.array(rot)
        dp = np.linalg.norm(np.diff(pos, axis=0), axis=2)
        rel = np.einsum('tlji,tljk->tlik', rot[:-1], rot[1:])
        angle = np.arccos(np.clip((np.trace(rel, axis1=2, axis2=3) - 1) / 2, -1, 1))
        radius = np.array([self._radius[lk] for lk in self.geometry.moving])
        return np.max(dp + angle * radius, axis=1)

    def check(self, t: np.ndarray, q: np.ndarray,
              interpolate: Optional[Callable[[np.ndarray], np.ndarray]] = None
              ) -> Optional[Contact]:
        """The first configuration of the trajectory nearer than the margin, or None.

        ``t``, ``q``: samples (rows of q in planning order). Between two samples that a point
        of the robot may move more than :attr:`STEP` apart, ``interpolate(times)`` (default:
        linear in q) gives the configurations in between, checked too.
        """
        if not self.pair_count:
            return None
        t = np.asarray(t, dtype=float)
        q = np.atleast_2d(np.asarray(q, dtype=float))
        # The samples first: only the motion before the first one nearer than the margin can
        # hold an earlier contact.
        end, first = len(t), None
        for i in range(len(t)):
            first = self.violation(q[i], t[i])
            if first is not None:
                end = i + 1
                break
        times, rows, sample = self._dense(t[:end], q[:end], interpolate)
        for tt, qq in zip(times[~sample], rows[~sample]):   # the samples were checked above
            c = self.violation(qq, tt)
            if c is not None:
                return c
        return first

    def _dense(self, t: np.ndarray, q: np.ndarray, interpolate) -> tuple:
        """The samples, and between two of them that a point of the robot may move more than
        STEP apart the configurations in between, in time order: (times, rows, whether each
        row is one of the samples). The sub-steps of a curved motion may still be too long:
        their count is doubled there (up to 4096). ``interpolate`` is called once per round
        for every segment still to do (a spline's motion builds its basis once per call:
        called per segment, that was most of the check's time on the two-link arm)."""
        bound = self._motion_bound(q)
        counts = np.where(bound > self.STEP, np.ceil(bound / self.STEP), 1).astype(int)
        todo = [i for i in range(len(t) - 1) if counts[i] > 1]
        inner = {}
        while todo:
            times = [np.linspace(t[i], t[i + 1], counts[i] + 1)[1:-1] for i in todo]
            if interpolate is not None:
                flat = np.asarray(interpolate(np.concatenate(times)), dtype=float)
                flat = flat.reshape(-1, q.shape[1])
                parts = np.split(flat, np.cumsum([len(x) for x in times])[:-1])
            else:
                parts = [q[i] + ((x - t[i]) / (t[i + 1] - t[i]))[:, None] * (q[i + 1] - q[i])
                         for i, x in zip(todo, times)]
            again = []
            for i, x, qs in zip(todo, times, parts):
                steps = self._motion_bound(np.vstack([q[i], qs, q[i + 1]]))
                if np.max(steps) <= self.STEP * 1.0001 or counts[i] >= 4096:
                    inner[i] = (x, qs)
                else:
                    counts[i] *= 2
                    again.append(i)
            todo = again
        out_t, out_q, out_s = [], [], []
        for i in range(len(t)):
            out_t.append(t[i:i + 1])
            out_q.append(q[i:i + 1])
            out_s.append([True])
            if i in inner:
                out_t.append(inner[i][0])
                out_q.append(inner[i][1])
                out_s.append(np.zeros(len(inner[i][0]), dtype=bool))
        return np.concatenate(out_t), np.vstack(out_q), np.concatenate(out_s)
