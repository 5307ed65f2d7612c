r"""Clearances as smooth state constraints: what the optimiser sees of the geometry.

The exact shapes (:mod:`riemannian_planner.collision`) are not smooth functions of :math:`q`;
the barrier problems need :math:`C^2` margins. Each link's shapes are therefore covered by
spheres (:func:`cover_with_spheres`: slices along the shape's principal axis, each slice's
points inside one sphere), and the clearances are

.. math::

    g_\ell(q) = \frac{\operatorname{smin}_{s \in \ell,\, o}\big(\phi_o(c_s(q)) - r_s\big)
                - d_{\min}}{L}, \qquad
    g_{ab}(q) = \frac{\operatorname{smin}_{s \in a,\, s' \in b}\big(|c_s(q) - c_{s'}(q)|
                - r_s - r_{s'}\big) - d_{\min}}{L},

one per moving link :math:`\ell` against the whole workcell and one per self-collision pair
:math:`(a, b)`: :math:`c_s(q)` a sphere's centre by the model's forward kinematics,
:math:`\phi_o` a smooth signed distance of obstacle shape :math:`o` (a box or a cylinder, a
sphere being a box of no size rounded by its radius), :math:`d_{\min}` the clearance margin,
:math:`L` = :data:`SCALE` so that a margin is relative as the joint limits' are, and
:math:`\operatorname{smin}_k(x) = -k \log \sum_i e^{-x_i / k}` a soft minimum that is never
above the true minimum: a clearance held by the soft minimum is held by every sphere.

The workcell enters as a parameter vector (:meth:`Clearance.parameters`) of :data:`SLOTS`
shapes (more slots are built when a scene needs them), so obstacles added, moved and removed at
run time change the next plan without building any function again. The final word is the exact
check by coal (:class:`riemannian_planner.collision.CollisionChecker`).
"""
from __future__ import annotations

import math
import threading
from typing import List, Optional, Tuple

import casadi as ca
import numpy as np

from .collision import RobotGeometry, Scene, Shape
from .compiled.codegen import BufferedCall

__all__ = ['SCALE', 'SLOTS', 'cover_with_spheres', 'Clearance']

SCALE = 0.1        # [m]: a clearance margin of 1 is 10 cm
SLOTS = 2          # obstacle shapes the functions take, at least (powers of two above)
SMOOTH = 1e-4      # [m]: smoothing of |x| and max(x, 0) in the signed distances
#: per slot: rotation (9, column-major), position (3), half sizes (3), rounding radius (1),
#: cylinder flag (1)
PARAMS = 17
FAR = 1e3          # [m]: where an empty slot sits
MAX_SPHERES = 12   # per shape
PRUNE = 0.05      # [m]: sphere pairs of two links never this near are not terms
PRUNE_SAMPLES = 4096
MAX_ROWS = 1000    # margins at more rows than this are interpolated (Clearance.margins)
SLICES = 1.0       # slices per thickness of a shape along its axis


def _surface_points(shape: Shape) -> np.ndarray:
    """Points on (or in) the shape, dense enough for a sphere cover, in the parent frame."""
    if shape.kind == 'mesh':
        v, f = np.asarray(shape.vertices), np.asarray(shape.faces)
        # the vertices, and points inside every triangle (a triangle may span two slices)
        w = np.array([[1, 1, 1], [4, 1, 1], [1, 4, 1], [1, 1, 4], [1, 1, 0], [0, 1, 1],
                      [1, 0, 1]], dtype=float)
        w /= w.sum(axis=1, keepdims=True)
        local = np.vstack([v, np.einsum('pk,fkd->fpd', w, v[f]).reshape(-1, 3)])
    elif shape.kind == 'box':
        h = np.asarray(shape.size) / 2
        g = np.linspace(-1, 1, 9)
        X, Y, Z = np.meshgrid(g, g, g, indexing='ij')
        pts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
        local = pts[np.max(np.abs(pts), axis=1) == 1] * h
    elif shape.kind == 'cylinder':
        r, h = shape.size[0], shape.size[1] / 2
        ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        rings = [np.stack([r * np.cos(ang), r * np.sin(ang), np.full_like(ang, z)], axis=1)
                 for z in np.linspace(-h, h, 17)]
        local = np.vstack(rings + [np.zeros((1, 3)) + [0, 0, h], np.zeros((1, 3)) - [0, 0, h]])
    else:
        return np.zeros((0, 3))
    return local @ shape.pose[:3, :3].T + shape.pose[:3, 3]


def cover_with_spheres(shape: Shape, max_spheres: int = MAX_SPHERES
                       ) -> List[Tuple[np.ndarray, float]]:
    """Spheres (centre in the parent frame, radius) whose union holds the shape.

    A sphere is itself. Other shapes are cut into slices along their principal axis, about as
    long as the shape is thick (at most ``max_spheres``); each slice's points lie in one sphere
    about their centroid, grown by the points' spacing.
    """
    if shape.kind == 'sphere':
        return [(shape.pose[:3, 3].copy(), float(shape.size[0]))]
    pts = _surface_points(shape)
    centre = pts.mean(axis=0)
    _, _, Vt = np.linalg.svd(pts - centre, full_matrices=False)
    axis = Vt[0]
    s = (pts - centre) @ axis
    across = np.linalg.norm((pts - centre) - s[:, None] * axis, axis=1)
    length, thickness = float(s.max() - s.min()), max(float(across.max()), 1e-6)
    count = int(min(max_spheres, max(1, math.ceil(SLICES * length / thickness))))
    edges = np.linspace(s.min(), s.max(), count + 1)
    pad = 1e-3 if shape.kind == 'mesh' else 0.0
    # Each slice takes the points up to one sampling gap beyond its ends: the surface between
    # the last points of two slices is in one of the two spheres.
    levels = np.unique(np.round(s, 9))
    gap = float(np.max(np.diff(levels))) if len(levels) > 1 else 0.0
    out = []
    for i in range(count):
        inside = (s >= edges[i] - gap - 1e-12) & (s <= edges[i + 1] + gap + 1e-12)
        if not inside.any():
            continue
        sub = pts[inside]
        c = sub.mean(axis=0)
        for k in range(1, 60):  # towards the smallest enclosing sphere (Badoiu-Clarkson)
            far = sub[np.argmax(np.linalg.norm(sub - c, axis=1))]
            c = c + (far - c) / (k + 1)
        out.append((c, float(np.max(np.linalg.norm(sub - c, axis=1))) + pad))
    return out


def _sabs(x):
    return ca.sqrt(x * x + SMOOTH * SMOOTH)


def _relu(x):
    return 0.5 * (x + ca.sqrt(x * x + SMOOTH * SMOOTH))


def _signed_distance(p, slot):
    """A smooth signed distance [m] of the point p to the obstacle shape of ``slot`` (PARAMS
    values): never far above the exact one (by about SMOOTH)."""
    R = ca.reshape(slot[0:9], 3, 3)
    c, h, rho, cyl = slot[9:12], slot[12:15], slot[15], slot[16]
    x = R.T @ (p - c)
    radial = ca.sqrt(x[0] * x[0] + x[1] * x[1] + SMOOTH * SMOOTH)
    d = ca.vertcat((1 - cyl) * (_sabs(x[0]) - h[0]) + cyl * (radial - h[0]),
                   (1 - cyl) * (_sabs(x[1]) - h[1]) - cyl * FAR,
                   _sabs(x[2]) - h[2])
    outside = ca.sqrt(_relu(d[0]) ** 2 + _relu(d[1]) ** 2 + _relu(d[2]) ** 2
                      + SMOOTH * SMOOTH) - SMOOTH
    # min(max_i d_i, 0), smoothly: inside a shape every d_i < 0
    m01 = 0.5 * (d[0] + d[1] + ca.sqrt((d[0] - d[1]) ** 2 + SMOOTH * SMOOTH))
    m012 = 0.5 * (m01 + d[2] + ca.sqrt((m01 - d[2]) ** 2 + SMOOTH * SMOOTH))
    inside = -_relu(-m012)
    return outside + inside - rho - 2 * SMOOTH


def _reachable_sphere_pairs(model, geometry, spheres, centres, q) -> dict:
    """Per self-collision pair of links, the pairs of their spheres that come within PRUNE
    of each other somewhere in PRUNE_SAMPLES configurations (uniform within the position
    limits, or a full turn): the others are left out of the optimiser's terms."""
    links = [lk for lk in geometry.links if spheres[lk]]
    flat = [centres[lk][i] for lk in links for i in range(len(spheres[lk]))]
    if not flat or not geometry.pairs:
        return {pair: [] for pair in geometry.pairs}
    f = ca.Function('centres', [q], [ca.horzcat(*flat)])
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(model.lower), model.lower, -np.pi)
    hi = np.where(np.isfinite(model.upper), model.upper, np.pi)
    Q = lo + (hi - lo) * rng.random((PRUNE_SAMPLES, model.n))
    C = np.asarray(f.map(PRUNE_SAMPLES)(Q.T)).reshape(3, PRUNE_SAMPLES, len(flat))
    index, k = {}, 0
    for lk in links:
        index[lk] = list(range(k, k + len(spheres[lk])))
        k += len(spheres[lk])
    out = {}
    for a, b in geometry.pairs:
        kept = []
        for i, ia in enumerate(index.get(a, [])):
            for j, ib in enumerate(index.get(b, [])):
                d = np.linalg.norm(C[:, :, ia] - C[:, :, ib], axis=0).min()
                if d - spheres[a][i][1] - spheres[b][j][1] < PRUNE:
                    kept.append((i, j))
        out[(a, b)] = kept
    return out


def _slot(shape: Shape) -> np.ndarray:
    """The PARAMS values of an obstacle shape (a mesh obstacle: its bounding box)."""
    R, c = shape.pose[:3, :3], shape.pose[:3, 3]
    if shape.kind == 'box':
        h, rho, cyl = np.asarray(shape.size) / 2, 0.0, 0.0
    elif shape.kind == 'sphere':
        h, rho, cyl = np.zeros(3), shape.size[0], 0.0
    elif shape.kind == 'cylinder':
        h, rho, cyl = np.array([shape.size[0], 0.0, shape.size[1] / 2]), 0.0, 1.0
    else:
        lo, hi = shape.vertices.min(axis=0), shape.vertices.max(axis=0)
        c = c + R @ ((lo + hi) / 2)
        h, rho, cyl = (hi - lo) / 2, 0.0, 0.0
    return np.concatenate([R.ravel(order='F'), c, h, [rho, cyl]])


def _empty_slot() -> np.ndarray:
    return np.concatenate([np.eye(3).ravel(), [FAR, FAR, FAR], [0, 0, 0], [0, 0]])


class Clearance:
    """The clearance constraints of a robot in a workcell (see the module docstring).

    Args:
        geometry: the robot's :class:`~riemannian_planner.collision.RobotGeometry`.
        scene: the workcell (:class:`~riemannian_planner.collision.Scene`).
        margin: the clearance margin [m].
        slots: obstacle shapes the functions take (default: the scene's, rounded up to a
            power of two, at least SLOTS).

    Attributes:
        names: one per constraint: ``'<link>/scene'`` then ``'<link a>/<link b>'``.
        spheres: link -> [(centre in the link frame, radius)].
    """

    def __init__(self, geometry: RobotGeometry, scene: Optional[Scene] = None,
                 margin: float = 0.01, slots: Optional[int] = None, _shared=None):
        self.geometry = geometry
        self.scene = scene if scene is not None else Scene()
        self.margin = float(margin)
        need = max(len(self.scene.shapes), 1)
        if _shared is not None and (slots or _shared['slots']) >= need:
            self._shared = _shared
        else:
            count = slots or SLOTS
            while count < need:
                count *= 2
            self._shared = self._build(geometry, count)
        self.slots = self._shared['slots']
        self.names = self._shared['names']
        self.spheres = self._shared['spheres']

    # --- structure (built once per robot and slot count) -------------------------------------

    @staticmethod
    def _build(geometry: RobotGeometry, slots: int) -> dict:
        model = geometry.model
        spheres = {link: [s for shape in geometry.shapes[link]
                          for s in cover_with_spheres(shape)] for link in geometry.links}
        q = ca.SX.sym('q', model.n)
        # then the margin [m] and the exact penalty's weight (direct.barrier_point_functions)
        scene = ca.SX.sym('scene', slots * PARAMS + 2)
        fw = model._forward_pass(q, ca.SX.zeros(model.n), ca.SX.zeros(model.n), np.zeros(3))
        red = model.model
        # The terms are written in the spheres' centres C (symbols), C(q) apart: the
        # barrier's derivatives go through the chain rule (direct.barrier_point_functions).
        fk, centres, flat_q, flat_c = {}, {}, [], []
        for link in geometry.links:
            fr = red.frames[geometry.frames[link]]
            jd = fw[fr.parentJoint]
            Rf, pf = ca.DM(fr.placement.rotation), ca.DM(fr.placement.translation)
            fk[link] = [jd['op'] + jd['oR'] @ (pf + Rf @ ca.DM(c)) for c, _ in spheres[link]]
            centres[link] = [ca.SX.sym(f'c_{link}_{i}', 3) for i in range(len(spheres[link]))]
            flat_q += fk[link]
            flat_c += centres[link]
        names, terms, owner = [], [], []
        margin = scene[slots * PARAMS]
        for link in geometry.moving:
            names.append(f'{link}/scene')
            for c, (_, r) in zip(centres[link], spheres[link]):
                for k in range(slots):
                    terms.append(_signed_distance(c, scene[k * PARAMS:(k + 1) * PARAMS]) - r)
                    owner.append(len(names) - 1)
        near = _reachable_sphere_pairs(model, geometry, spheres, fk, q)
        for a, b in geometry.pairs:
            kept = [(i, j) for i, j in near[(a, b)]]
            if not kept:
                continue  # never within PRUNE of each other: the exact check still checks
            names.append(f'{a}/{b}')
            for i, j in kept:
                ra, rb = spheres[a][i][1], spheres[b][j][1]
                terms.append(ca.sqrt(ca.sumsqr(centres[a][i] - centres[b][j])
                                     + SMOOTH * SMOOTH) - ra - rb)
                owner.append(len(names) - 1)
        t = (ca.vertcat(*terms) - margin) / SCALE if terms else ca.SX(0, 1)
        C = ca.vertcat(*flat_c) if flat_c else ca.SX(0, 1)
        Cq = ca.vertcat(*flat_q) if flat_q else ca.SX(0, 1)
        of_centres = ca.Function('clearance_of_centres', [C, scene], [t], ['C', 'scene'], ['g'])
        centre_fn = ca.Function('sphere_centres', [q], [Cq], ['q'], ['C'])
        function = ca.Function('clearance_terms', [q, scene], [of_centres(Cq, scene)],
                               ['q', 'scene'], ['g'])
        owner = np.array(owner, dtype=int)
        starts = np.flatnonzero(np.r_[True, np.diff(owner) != 0]) if len(owner) else owner
        return dict(slots=slots, names=tuple(names), spheres=spheres, q=q, scene=scene,
                    function=function, of_centres=of_centres, centres=centre_fn,
                    owner=owner, starts=starts, maps=threading.local())

    def with_scene(self, scene: Scene, margin: Optional[float] = None) -> 'Clearance':
        """The same constraints in another workcell (no function is built again unless the
        scene needs more slots)."""
        return Clearance(self.geometry, scene, self.margin if margin is None else margin,
                         _shared=self._shared)

    def same_structure(self, other: Optional['Clearance']) -> bool:
        return other is not None and other._shared is self._shared

    # --- values ---------------------------------------------------------------------------

    def parameters(self, penalty: float = 0.0) -> np.ndarray:
        """The scene vector the functions take: one slot per obstacle shape, then the
        margin and the weight of the barrier functions' exact penalty."""
        shapes = self.scene.shapes
        rows = [_slot(s) for s in shapes] + [_empty_slot()] * (self.slots - len(shapes))
        return np.concatenate(rows + [[self.margin, penalty]])

    def symbolic_terms(self, q) -> ca.SX:
        """The terms' margins (one per pair of a sphere and an obstacle shape or another
        sphere) as expressions of q (SX) and of :attr:`scene_symbol`."""
        return self._shared['function'](q, self.scene_symbol)

    @property
    def centres(self) -> ca.Function:
        """q -> the spheres' centres, stacked (3 per sphere) [m]."""
        return self._shared['centres']

    @property
    def of_centres(self) -> ca.Function:
        """(centres, scene) -> the terms' relative margins."""
        return self._shared['of_centres']

    @property
    def owner(self) -> np.ndarray:
        """The constraint (index into :attr:`names`) of each term."""
        return self._shared['owner']

    @property
    def scene_symbol(self) -> ca.SX:
        return self._shared['scene']

    def margins(self, q: np.ndarray) -> np.ndarray:
        """The relative margins at the rows of q: (rows, constraints)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if not self.names:
            return np.zeros((len(q), 0))
        if len(q) > MAX_ROWS:
            # Many rows are a dense time grid (the constrained search's check samples, 0.25 ms
            # apart): every stride-th row, the margins linear in between. A clearance bends
            # little over a few milliseconds, and the exact check has the last word.
            stride = int(math.ceil(len(q) / MAX_ROWS))
            keep = np.unique(np.concatenate([np.arange(0, len(q), stride), [len(q) - 1]]))
            coarse = self.margins(q[keep])
            rows = np.arange(len(q))
            return np.stack([np.interp(rows, keep, coarse[:, k])
                             for k in range(coarse.shape[1])], axis=1)
        # Per thread (a BufferedCall is not thread-safe): the DM conversions of a plain call
        # took 40 % of it (222 terms of the 6-joint UR5 at 1000 rows: 64 ms, 37 ms so).
        local = self._shared['maps']
        maps = getattr(local, 'calls', None)
        if maps is None:
            maps = local.calls = {}
        count = len(q)
        if count not in maps:
            if len(maps) > 16:
                maps.clear()
            maps[count] = BufferedCall(self._shared['function'].map(count))
        terms = maps[count](q.T, self.parameters())[0].T
        return np.minimum.reduceat(terms, self._shared['starts'], axis=1)

    def label(self, k: int) -> str:
        return self.names[k]

    def to_dict(self) -> dict:
        return dict(margin=self.margin, scene=self.scene.to_list())
