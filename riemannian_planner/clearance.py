r"""Clearances as smooth state constraints: what the optimiser sees of the geometry.

The exact shapes (:mod:`riemannian_planner.collision`) are not smooth functions of :math:`q`;
the barrier problems need :math:`C^2` margins. Each link's shapes are therefore covered by
spheres (:func:`cover_with_spheres`: slices along the shape's principal axis, each slice's
points inside one sphere; a sphere within :data:`AXIS` of its link's revolute joint axis is
centred on it, :func:`onto_joint_axes`), and the clearances are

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
import os
import threading
from typing import List, Optional, Tuple

import casadi as ca
import numpy as np
import pinocchio as pin

from .collision import RobotGeometry, Scene, Shape
from .compiled.codegen import BufferedCall
from .compiled.vectorised import VectorFunction

__all__ = ['SCALE', 'SLOTS', 'REACH', 'cover_with_spheres', 'onto_joint_axes', 'Clearance',
           'ClearanceBarrier']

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
AXIS = 0.005       # [m]: a sphere this near its link's revolute joint axis is centred on it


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


def onto_joint_axes(geometry: RobotGeometry, spheres: dict, within: float = AXIS) -> dict:
    """The spheres (link -> [(centre in the link frame, radius)]) with every centre that lies
    within ``within`` [m] of its link's revolute joint axis moved onto the axis, its radius
    grown by the distance moved: the grown sphere holds the old one, so the cover still holds
    the link.

    Why: a sphere a few millimetres off its joint's axis makes the clearance depend, weakly,
    on that joint's angle. For the last wrist of an arm (the UR5's wrist_3_link: spheres 0.9
    and 3.6 mm off the axis of wrist_3_joint) turning that joint costs almost no effort, so a
    barrier solve near a binding clearance finds a nearly flat and non-convex direction: it
    turns the wrist to win a millimetre. On two random scenes (bench/collision.py
    --random-scenes --seed 3, requests 6 and 8) every barrier solve from the fifth weight on
    stopped at its iteration limit along that direction, out of the wrist's velocity limit,
    and both requests timed out at 30 s; centred, they answer in 12 and 8 s.
    """
    red = geometry.model.model
    out = {}
    for link, items in spheres.items():
        fr = red.frames[geometry.frames[link]]
        axis = None
        if fr.parentJoint != 0:
            joint = red.joints[fr.parentJoint]
            data = joint.createData()
            joint.calc(data, pin.neutral(red))
            S = np.asarray(data.S).reshape(6, -1)
            if S.shape[1] == 1 and np.abs(S[:3, 0]).max() < 1e-12 and \
                    np.linalg.norm(S[3:, 0]) > 0:
                axis = S[3:, 0] / np.linalg.norm(S[3:, 0])   # through the joint frame's origin
        if axis is None:   # not a revolute joint (or the base): as they are
            out[link] = list(items)
            continue
        R, p = fr.placement.rotation, fr.placement.translation
        moved = []
        for c, r in items:
            x = p + R @ c                  # in the joint's frame
            on = (x @ axis) * axis
            e = float(np.linalg.norm(x - on))
            if 0.0 < e <= within:
                c, r = R.T @ (on - p), r + e
            moved.append((np.asarray(c, dtype=float), float(r)))
        out[link] = moved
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
        spheres = onto_joint_axes(geometry, {
            link: [s for shape in geometry.shapes[link] for s in cover_with_spheres(shape)]
            for link in geometry.links})
        q = ca.SX.sym('q', model.n)
        # then the margin [m] and the exact penalty's weight (direct.barrier_point_functions)
        scene = ca.SX.sym('scene', slots * PARAMS + 2)
        fw = model._forward_pass(q, ca.SX.zeros(model.n), ca.SX.zeros(model.n), np.zeros(3))
        red = model.model
        # The terms are written in the spheres' centres C (symbols), C(q) apart: the
        # barrier's derivatives go through the chain rule (direct.barrier_point_functions).
        fk, centres, flat_q, flat_c, first = {}, {}, [], [], {}
        for link in geometry.links:
            first[link] = len(flat_c)
            fr = red.frames[geometry.frames[link]]
            jd = fw[fr.parentJoint]
            Rf, pf = ca.DM(fr.placement.rotation), ca.DM(fr.placement.translation)
            fk[link] = [jd['op'] + jd['oR'] @ (pf + Rf @ ca.DM(c)) for c, _ in spheres[link]]
            centres[link] = [ca.SX.sym(f'c_{link}_{i}', 3) for i in range(len(spheres[link]))]
            flat_q += fk[link]
            flat_c += centres[link]
        names, terms, owner = [], [], []
        # per term: its sphere, the other sphere (self-collision) or -1, its obstacle slot
        # or -1 (ClearanceBarrier evaluates the derivatives of the near terms alone)
        term_a, term_b, term_slot = [], [], []
        margin = scene[slots * PARAMS]
        for link in geometry.moving:
            names.append(f'{link}/scene')
            for i, (c, (_, r)) in enumerate(zip(centres[link], spheres[link])):
                for k in range(slots):
                    terms.append(_signed_distance(c, scene[k * PARAMS:(k + 1) * PARAMS]) - r)
                    owner.append(len(names) - 1)
                    term_a.append(first[link] + i)
                    term_b.append(-1)
                    term_slot.append(k)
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
                term_a.append(first[a] + i)
                term_b.append(first[b] + j)
                term_slot.append(-1)
        t = (ca.vertcat(*terms) - margin) / SCALE if terms else ca.SX(0, 1)
        C = ca.vertcat(*flat_c) if flat_c else ca.SX(0, 1)
        Cq = ca.vertcat(*flat_q) if flat_q else ca.SX(0, 1)
        of_centres = ca.Function('clearance_of_centres', [C, scene], [t], ['C', 'scene'], ['g'])
        centre_fn = ca.Function('sphere_centres', [q], [Cq], ['q'], ['C'])
        function = ca.Function('clearance_terms', [q, scene], [of_centres(Cq, scene)],
                               ['q', 'scene'], ['g'])
        owner = np.array(owner, dtype=int)
        starts = np.flatnonzero(np.r_[True, np.diff(owner) != 0]) if len(owner) else owner
        # The pieces of the sparse barrier (ClearanceBarrier): the centres with their
        # Jacobian, the kinematics' curvature weighted by a gradient in the centres, and one
        # signed distance's gradient in its point (the same for every sphere and slot).
        spheres_flat = [r for lk in geometry.links for _, r in spheres[lk]]
        margin_in = ca.SX.sym('margin')
        Jc = ca.jacobian(Cq, q) if flat_q else ca.SX(0, model.n)
        kinematics = ca.Function('clearance_kinematics', [q], [ca.densify(Cq), ca.densify(Jc)],
                                 ['q'], ['C', 'Jc'])
        weight = ca.SX.sym('w', Cq.shape[0])
        curvature = ca.Function('clearance_curvature', [q, weight],
                                [ca.densify(ca.hessian(ca.dot(weight, Cq), q)[0])],
                                ['q', 'w'], ['H'])
        p, slot = ca.SX.sym('p', 3), ca.SX.sym('slot', PARAMS)
        sd = _signed_distance(p, slot)
        distance = ca.Function('clearance_distance', [p, slot],
                               [sd, ca.densify(ca.gradient(sd, p))], ['p', 'slot'], ['d', 'g'])
        distance_value = ca.Function('clearance_distance_value', [p, slot], [sd],
                                     ['p', 'slot'], ['d'])
        # The screen (the symbolic writing of ClearanceBarrier._screen, its cross-check in the
        # tests): per obstacle term a lower bound of its relative margin (the distance
        # of its sphere's centre to the axis-aligned box around the shape, in the L-infinity
        # way: boxes, 6 per slot, from ClearanceBarrier._boxes), per self-collision term its
        # relative margin itself. A few instructions a term where the signed distance takes
        # about a hundred.
        boxes = ca.SX.sym('boxes', 6 * slots)
        screen = []
        for t_, (a_, b_, k_) in enumerate(zip(term_a, term_b, term_slot)):
            c = flat_c[a_]
            if k_ >= 0:
                m, e = boxes[6 * k_:6 * k_ + 3], boxes[6 * k_ + 3:6 * k_ + 6]
                d = ca.fabs(c - m) - e
                screen.append(ca.fmax(ca.fmax(d[0], d[1]), d[2]) - float(spheres_flat[a_]))
            else:
                screen.append(ca.sqrt(ca.sumsqr(c - flat_c[b_]) + SMOOTH * SMOOTH)
                              - float(spheres_flat[a_]) - float(spheres_flat[b_]))
        screen = ca.Function(
            'clearance_screen', [C, boxes, margin_in],
            [(ca.vertcat(*screen) - margin_in) / SCALE if screen else ca.SX(0, 1)],
            ['C', 'boxes', 'margin'], ['g'])
        return dict(slots=slots, names=tuple(names), spheres=spheres, q=q, scene=scene,
                    function=function, of_centres=of_centres, centres=centre_fn,
                    owner=owner, starts=starts, maps=threading.local(),
                    term_a=np.array(term_a, dtype=int), term_b=np.array(term_b, dtype=int),
                    term_slot=np.array(term_slot, dtype=int),
                    radii=np.array([r for lk in geometry.links for _, r in spheres[lk]]),
                    kinematics=kinematics, curvature=curvature,
                    distance=distance, distance_value=distance_value, screen=screen,
                    vector=None, vector_lock=threading.Lock())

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
        compiled = self._shared['vector']   # (once a ClearanceBarrier has had it built)
        if compiled is not None:
            return self._sparse_margins(q)
        if count not in maps:
            if len(maps) > 16:
                maps.clear()
            maps[count] = BufferedCall(self._shared['function'].map(count))
        terms = maps[count](q.T, self.parameters())[0].T
        return np.minimum.reduceat(terms, self._shared['starts'], axis=1)

    #: instructions of the sparse barrier's pieces up to which they are built as vector code
    #: (the 6-joint UR5: 5 000, whatever the scene, the screen being NumPy's): above, CasADi's
    #: own C code, built in seconds
    VECTOR_LIMIT = 12_000
    PIECES = ('centres', 'kinematics', 'curvature', 'distance', 'distance_value')

    def _sparse_margins(self, q) -> np.ndarray:
        """:meth:`margins` by the sparse barrier's screen: per constraint, the exact minimum
        of its terms, evaluating only the terms whose screen bound is below a margin one of
        its terms reaches (the others cannot be the minimum)."""
        barrier = getattr(self._shared['maps'], 'screener', None)
        if barrier is None or barrier.clearance is not self:
            barrier = self._shared['maps'].screener = ClearanceBarrier(self, np.zeros(
                len(self.names), dtype=int), vector=True)   # (compiled: already built)
        scene = self.parameters()
        count = len(q)
        C = barrier._call('centres', count)(q.T)[0]
        x = barrier._screen(C, scene)
        shared = self._shared
        a, k, owner, starts = shared['term_a'], shared['term_slot'], shared['owner'], \
            shared['starts']
        exact = np.broadcast_to(k < 0, x.shape).copy()
        Cp = C.T.reshape(count, -1, 3)

        def evaluate(mask):
            p, t = np.nonzero(mask)
            if len(t):
                d = barrier._distances(Cp[p, a[t]], scene, k[t], False)[0]
                x[p, t] = (d - shared['radii'][a[t]] - self.margin) / SCALE
                exact[p, t] = True
        # the least bound of each constraint's terms, exactly; then every term below the
        # least exact margin of its constraint
        least = np.minimum.reduceat(x, starts, axis=1)
        evaluate(~exact & (x <= least[:, owner]))
        upper = np.minimum.reduceat(np.where(exact, x, np.inf), starts, axis=1)
        evaluate(~exact & (x < upper[:, owner]))
        return np.minimum.reduceat(np.where(exact, x, np.inf), starts, axis=1)

    def vector_functions(self, quick: bool = True) -> dict:
        """The sparse barrier's functions compiled (:class:`ClearanceBarrier`; on first use,
        from the disk cache when there): vector code up to VECTOR_LIMIT instructions, else
        CasADi's generated code (:meth:`margins` then uses them too). ``quick``: built at
        normal priority (a caller waits).

        Raises:
            CompileError: no compiler, or it failed.
        """
        shared = self._shared
        with shared['vector_lock']:
            if shared['vector'] is None:
                from .compiled.codegen import compile_functions
                from .compiled.vectorised import compile_vectorised
                pieces = {name: shared[name] for name in self.PIECES}
                if sum(f.n_instructions() for f in pieces.values()) <= self.VECTOR_LIMIT:
                    built = dict(compile_vectorised(pieces, quick=quick))
                else:
                    built = compile_functions(pieces)
                shared['vector'] = built
            return shared['vector']

    def label(self, k: int) -> str:
        return self.names[k]

    def to_dict(self) -> dict:
        return dict(margin=self.margin, scene=self.scene.to_list())


#: [m]: a term whose margin is this far beyond the clearance margin has no barrier (the
#: sparse barrier's reach: ClearanceBarrier)
REACH = 0.05


def _assemble(p, a, b, ga, gb, d1, d2, Jc, grad, H, GC):
    """NumPy's :func:`_assembly_library`: Jc (3 spheres, N, n); grad, H and GC added to."""
    Ja = Jc.reshape(-1, 3, *Jc.shape[1:])        # (spheres, 3, N, n)
    Jq = np.einsum('ki,kin->kn', ga, Ja[a, :, p])
    pair = np.flatnonzero(b >= 0)
    if len(pair):
        Jq[pair] += np.einsum('ki,kin->kn', gb[pair], Ja[b[pair], :, p[pair]])
    np.add.at(grad, p, d1[:, None] * Jq)
    np.add.at(H, p, d2[:, None, None] * Jq[:, :, None] * Jq[:, None, :])
    spheres = Ja.shape[0]
    GC3 = GC.reshape(len(GC), spheres, 3)
    np.add.at(GC3, (p, a), d1[:, None] * ga)
    if len(pair):
        np.add.at(GC3, (p[pair], b[pair]), d1[pair, None] * gb[pair])


_ASSEMBLY_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'compiled',
                                'clearance_assembly.c')
_assembly_lock = threading.Lock()
_assembly_fns = None


def _assembly_library():
    """The C helpers of the sparse barrier, compiled once per machine into the compile cache:
    ``(assemble, screen, candidates, barrier)``, the near terms' gradients and Hessians, the
    screen, the screen's candidates within the reach, and all of it with the exact margins
    and the barrier's terms in one pass (what a plan runs); or None
    without a compiler (then NumPy's :func:`_assemble` and :meth:`ClearanceBarrier._screen`:
    the same sums and bounds)."""
    global _assembly_fns
    with _assembly_lock:
        if _assembly_fns is None:
            import ctypes

            from .compiled.banded import load_c_helper
            from .compiled.codegen import CompileError
            try:
                lib = load_c_helper(_ASSEMBLY_SOURCE, 'rpc', '-O2')
                assemble, screen, candidates, fused = (
                    lib.clearance_assemble, lib.clearance_screen, lib.clearance_candidates,
                    lib.clearance_barrier)
                assemble.restype = screen.restype = None
                candidates.restype = fused.restype = ctypes.c_long
                assemble.argtypes = [ctypes.c_long] * 4 + [ctypes.c_void_p] * 11
                common = [ctypes.c_long] * 2 + [ctypes.c_void_p] * 6 + \
                    [ctypes.c_double] * 4 + [ctypes.c_void_p]
                screen.argtypes = common + [ctypes.c_void_p]
                candidates.argtypes = common + [ctypes.c_void_p, ctypes.c_long,
                                                ctypes.c_double] + [ctypes.c_void_p] * 3
                L, D, P = ctypes.c_long, ctypes.c_double, ctypes.c_void_p
                fused.argtypes = [L, L] + [P] * 7 + [L] + [D] * 5 + [P, P, L] + [D] * 5 + \
                    [P, L, L] + [P] * 5
                _assembly_fns = (assemble, screen, candidates, fused)
            except (CompileError, OSError, AttributeError):
                _assembly_fns = False
        return _assembly_fns or None


def _keep_nan(L, C):
    """L, NaN at the points whose centres are not finite (a screen of NaN finds no term
    near, where the dense formulation's cost is NaN)."""
    bad = ~np.isfinite(C).all(axis=0)
    if bad.any():
        L[bad] = np.nan
    return L


def _barrier_terms(x, mu_b, delta, rho):
    """psi(x) = mu_b beta_delta(x) + rho sp(-x)^2 and its first two derivatives (NumPy; the
    dense formulation's, :func:`riemannian_planner.direct.barrier_point_functions`)."""
    from .direct import PENALTY_WIDTH
    inside = x >= delta
    xs = np.where(inside, x, delta)
    b = np.where(inside, -np.log(xs), 0.5 * (((x - 2 * delta) / delta) ** 2 - 1)
                 - math.log(delta))
    b1 = np.where(inside, -1.0 / xs, (x - 2 * delta) / delta ** 2)
    b2 = np.where(inside, 1.0 / xs ** 2, 1.0 / delta ** 2)
    w2 = PENALTY_WIDTH ** 2
    r = np.sqrt(x * x + w2)
    sp, sp1, sp2 = 0.5 * (r - x), 0.5 * (x / r - 1.0), 0.5 * w2 / r ** 3
    return (mu_b * b + rho * sp * sp, mu_b * b1 + 2 * rho * sp * sp1,
            mu_b * b2 + 2 * rho * (sp1 * sp1 + sp * sp2))


class ClearanceBarrier:
    r"""The clearances' share of the barrier problems' running cost, evaluated sparsely.

    The dense formulation (:func:`riemannian_planner.direct.barrier_point_functions` with
    ``clearances=True``) puts every term's barrier :math:`\psi(x)`, :math:`x` the term's
    relative margin less its constraint's shrink, into the per-point functions with its
    derivatives: on the 6-joint UR5 among a table and two boxes, 118 000 of the barrier point
    function's 149 000 instructions, although at a configuration only 13 to 24 of its 222
    terms come within 3 to 10 cm of anything. Here each term's barrier is truncated at the
    reach :math:`R` (:data:`REACH`, relative):

    .. math::

        \psi_R(x) = \psi(x) - \psi(R) - \psi'(R)(x - R) - \tfrac12\psi''(R)(x - R)^2
        \quad (x < R), \qquad \psi_R(x) = 0 \quad (x \ge R),

    which is :math:`C^2`, convex where :math:`\psi` is (:math:`\psi''` decreases), and zero
    with its derivatives beyond the reach: only the terms within it are differentiated. The
    duality-gap bound of the continuation holds as before: for the logarithm the multiplier
    :math:`\lambda = -\mu_b\psi_R'(x)` gives :math:`\lambda x = \mu_b(1 - x/R)^2 \le \mu_b`.

    Per point: the spheres' centres and their Jacobian, every term's value (compiled code),
    then, for the terms within the reach, their gradients in the centres (one signed
    distance's gradient for all spheres and slots, or a self-collision pair's by hand), and
    the Hessian :math:`J^T \operatorname{diag}(\psi_R'') J` plus the kinematics' curvature
    weighted by the gradient in the centres, as the dense formulation has it. Compiled, all
    but the kinematics and its curvature is one pass of C per call (:meth:`_fused`: the
    screen, the signed distances and their gradients by hand, the barrier, the chain rule),
    which halved the derivatives' time and cut the values' by two thirds against NumPy's
    writing with the same compiled pieces (6-joint UR5 among three obstacles, 330 points).
    ``reach=None`` gives the dense formulation's values (no truncation; every term), for the
    tests.

    Args:
        clearance: the :class:`Clearance` (its structure: the scene is an input).
        shrink_index: per clearance constraint, its entry in the barrier's ``shrink`` (one
            value per constraint, or a column per point).
        reach: the truncation [m] beyond the margin, or None.
        vector: use the compiled functions of :meth:`Clearance.vector_functions` (vector
            code, or CasADi's C code for large ones) and the C assembly.
    """

    def __init__(self, clearance: 'Clearance', shrink_index, reach: Optional[float] = REACH,
                 vector: bool = False):
        self.clearance = clearance
        self._shared = clearance._shared
        self._term_shrink = np.asarray(shrink_index, dtype=int)[self._shared['owner']]
        self.reach = None if reach is None else float(reach) / SCALE
        self._vector = clearance.vector_functions() if vector else None
        self.compiled = self._vector is not None
        self._local = threading.local()

    def _call(self, name: str, count: int):
        calls = getattr(self._local, 'calls', None)
        if calls is None:
            calls = self._local.calls = {}
        key = (name, count)
        call = calls.get(key)
        if call is None:
            if len(calls) > 96:   # the oldest map goes (dicts keep their order)
                calls.pop(next(iter(calls)))
            f = self._shared[name] if self._vector is None else self._vector[name]
            call = calls[key] = (f.map(count) if isinstance(f, VectorFunction)
                                 else BufferedCall(f.map(count)))
        return call

    #: [m]: the screen's allowance for the smoothing of the signed distances (a smooth
    #: distance is never below the exact one by more than 3.5 SMOOTH)
    SLACK = 10 * SMOOTH

    def _boxes(self, scene: np.ndarray) -> np.ndarray:
        """Per slot of the scene vector, the centre and half sizes of an axis-aligned box
        around its shape, grown by SLACK (6 per slot)."""
        return self._slot_boxes(scene)[0].reshape(-1)

    def _slot_boxes(self, scene: np.ndarray):
        """(the boxes of :meth:`_boxes`, (slots, 6); per slot whether it holds a shape, as
        uint8: an empty slot sits at FAR), once per scene and thread."""
        key = scene.tobytes()
        cached = getattr(self._local, 'boxes', None)
        if cached is not None and cached[0] == key:
            return cached[1]
        slots = self._shared['slots']
        out = np.zeros((slots, 6))
        for k in range(slots):
            v = scene[k * PARAMS:(k + 1) * PARAMS]
            R, c, h, rho, cyl = v[0:9].reshape(3, 3, order='F'), v[9:12], v[12:15], v[15], v[16]
            half = np.array([h[0], h[0], h[2]]) if cyl > 0.5 else h
            out[k, :3], out[k, 3:] = c, np.abs(R) @ half + rho + self.SLACK
        used = np.ascontiguousarray(np.abs(out[:, :3]).max(axis=1) < 0.5 * FAR, dtype=np.uint8)
        self._local.boxes = (key, (out, used))
        return out, used

    def _library(self):
        """The C helpers (:func:`_assembly_library`) for a compiled barrier, else None
        (NumPy's writing of the same)."""
        return _assembly_library() if self._vector is not None else None

    def _screen(self, C, scene) -> np.ndarray:
        """The screen at the centres C (3 spheres, N): (N, terms), per obstacle term a lower
        bound of its relative margin (the L-infinity distance of its sphere's centre to the
        box of :meth:`_boxes` around its shape; FAR / SCALE for an empty slot), per self-collision
        term its relative margin. (NumPy: its cost grows with the scene's shapes, not with its
        slots, and no code is built per slot count.)"""
        library = self._library()
        if library is not None:   # the same in C, in one pass
            args, keep = self._screen_arguments(C, scene)
            x = np.empty((args[0], args[1]))
            library[1](*args, x.ctypes.data)
            return x
        shared = self._shared
        count = C.shape[1]
        radii, margin = shared['radii'], scene[-2]
        a, b, k = shared['term_a'], shared['term_b'], shared['term_slot']
        boxes, used = self._slot_boxes(scene)
        used = used.astype(bool)
        Cp = C.T.reshape(count, -1, 3)
        x = np.full((count, len(a)), FAR / SCALE)
        obstacle = np.flatnonzero((k >= 0) & used[np.maximum(k, 0)])
        if len(obstacle):
            box = boxes[k[obstacle]]
            d = np.abs(Cp[:, a[obstacle]] - box[:, :3]) - box[:, 3:]
            x[:, obstacle] = (d.max(axis=2) - radii[a[obstacle]] - margin) / SCALE
        pair = np.flatnonzero(k < 0)
        if len(pair):
            diff = Cp[:, a[pair]] - Cp[:, b[pair]]
            x[:, pair] = (np.sqrt(np.einsum('pki,pki->pk', diff, diff) + SMOOTH * SMOOTH)
                          - radii[a[pair]] - radii[b[pair]] - margin) / SCALE
        return x

    def _screen_index(self):
        """The terms' spheres and slots (int64) and the spheres' radii, for the C helpers,
        once per thread."""
        index = self._local.__dict__.get('screen_index')
        if index is None:
            shared = self._shared
            index = self._local.screen_index = tuple(
                np.ascontiguousarray(shared[z], dtype=np.int64)
                for z in ('term_a', 'term_b', 'term_slot')) + (
                np.ascontiguousarray(shared['radii'], dtype=float),)
        return index

    def _screen_arguments(self, C, scene):
        """The C screen's arguments up to the centres C (and the arrays they point into,
        to keep while it runs)."""
        index = self._screen_index()
        boxes, used = self._slot_boxes(scene)
        C = np.ascontiguousarray(C, dtype=float)
        args = (C.shape[1], len(index[0]), *(z.ctypes.data for z in index[:3]),
                used.ctypes.data, index[3].ctypes.data, boxes.ctypes.data, float(scene[-2]),
                FAR / SCALE, SCALE, SMOOTH * SMOOTH, C.ctypes.data)
        return args, (index, boxes, used, C)

    def _candidates(self, C, scene, shift):
        """In C: the (point, term) pairs whose screen bound less its shift is below the
        reach, and that value: (p, t, x), as NumPy's nonzero would order them."""
        library = self._library()
        args, keep = self._screen_arguments(C, scene)
        size = args[0] * args[1]
        buffers = self._local.__dict__.get('candidates')
        if buffers is None or len(buffers[0]) < size:
            buffers = self._local.candidates = (np.empty(size, dtype=np.int64),
                                                np.empty(size, dtype=np.int64),
                                                np.empty(size))
        shift = np.ascontiguousarray(shift, dtype=float)
        if shift.shape not in ((args[1],), (args[0], args[1])):
            raise ValueError(f'a shift of shape {shift.shape} for {args[0]} points and '
                             f'{args[1]} terms')
        K = library[2](*args, shift.ctypes.data, int(shift.ndim == 2), float(self.reach),
                       *(z.ctypes.data for z in buffers))
        return tuple(z[:K].copy() for z in buffers)

    def _shifts(self, shrink, count: int) -> np.ndarray:
        """Per term, its constraint's shrink: (terms,) or, per point, (count, terms)."""
        shrink = np.asarray(shrink, dtype=float)
        if shrink.ndim == 2 and shrink.shape[1] > 1:   # per point (constraints, count)
            return shrink[self._term_shrink].T
        if shrink.size == 1:                            # one value for every constraint
            return np.full(len(self._term_shrink), float(shrink.reshape(-1)[0]))
        return shrink.reshape(-1)[self._term_shrink]

    def _near(self, C, scene, shrink, gradients: bool):
        """The terms within the reach at the centres C (3 spheres, N): their points, terms,
        margins x (less their shrink) and, with ``gradients``, the gradients of the obstacle
        terms' margins in their sphere's centre (zero for self-collision terms)."""
        count = C.shape[1]
        self._check_scene(scene)
        shift = self._shifts(shrink, count)
        a_all, slot_all = self._shared['term_a'], self._shared['term_slot']
        if self.reach is not None and self._library() is not None:
            p, t, xv = self._candidates(C, scene, shift)
        else:
            x = self._screen(C, scene) - shift
            if self.reach is None:
                p, t = np.nonzero(np.ones(x.shape, dtype=bool))
            else:
                p, t = np.nonzero(x < self.reach)
            xv = x[p, t]
        grad = np.zeros((len(t), 3)) if gradients else None
        obstacle = np.flatnonzero(slot_all[t] >= 0)
        if len(obstacle):
            po, to = p[obstacle], t[obstacle]
            Cp = C.T.reshape(count, -1, 3)
            d = self._distances(Cp[po, a_all[to]], scene, slot_all[to], gradients)
            radius = self._shared['radii'][a_all[to]]
            own = shift[po, to] if shift.ndim == 2 else shift[to]
            xv[obstacle] = (d[0] - radius - scene[-2]) / SCALE - own
            if gradients:
                grad[obstacle] = d[1] / SCALE
        if self.reach is not None:   # the screen's candidates that are not within it
            keep = xv < self.reach
            p, t, xv = p[keep], t[keep], xv[keep]
            grad = grad[keep] if gradients else None
        return p, t, xv, grad

    def _check_scene(self, scene):
        if scene.size != self._shared['slots'] * PARAMS + 2:
            raise ValueError(f'the scene vector has {scene.size} values, the clearances\' '
                             f'structure {self._shared["slots"]} slots '
                             f'({self._shared["slots"] * PARAMS + 2} values)')

    def _at_reach(self, mu_b, delta, rho) -> np.ndarray:
        """psi and its two derivatives at the reach (3,), once per weights and thread."""
        key = (float(mu_b), float(delta), float(rho))
        at_reach = self._local.__dict__.get('at_reach')
        if at_reach is None or at_reach[0] != key:   # (the same through a solve)
            at_reach = self._local.at_reach = (key, np.ascontiguousarray(np.concatenate(
                _barrier_terms(np.array([self.reach]), mu_b, delta, rho))))
        return at_reach[1]

    def _fused(self, C, scene, shrink, mu_b, delta, L, Jc=None, grad=None, H=None, GC=None):
        """:meth:`value` (L) or, with Jc, :meth:`derivatives` (L, grad and GC, H before the
        kinematics' curvature), added to the zeroed arrays given, in one pass of the C
        helpers (``clearance_barrier``): the screen, the exact margins of the terms it
        leaves, their truncated barrier, and its gradient and Hessian by the chain rule,
        with no intermediate array. The same sums as :meth:`_near` and :func:`_assemble`
        (NumPy's writing, the tests' cross-check)."""
        from .direct import PENALTY_WIDTH
        self._check_scene(scene)
        count = C.shape[1]
        index = self._screen_index()
        boxes, used = self._slot_boxes(scene)
        shift = np.ascontiguousarray(self._shifts(shrink, count), dtype=float)
        if shift.shape not in ((len(index[0]),), (count, len(index[0]))):
            raise ValueError(f'a shift of shape {shift.shape} for {count} points and '
                             f'{len(index[0])} terms')
        C = np.ascontiguousarray(C, dtype=float)
        scene = np.ascontiguousarray(scene, dtype=float)
        rho = float(scene[-1])
        at_reach = self._at_reach(mu_b, delta, rho)
        n = grad.shape[1] if grad is not None else 0
        spheres = C.shape[0] // 3
        pointers = (None, None, None, None) if Jc is None else tuple(
            z.ctypes.data for z in (Jc, grad, H, GC))
        return self._library()[3](
            count, len(index[0]), *(z.ctypes.data for z in index[:3]), used.ctypes.data,
            index[3].ctypes.data, boxes.ctypes.data, scene.ctypes.data, PARAMS,
            float(scene[-2]), FAR / SCALE, FAR, SCALE, SMOOTH, C.ctypes.data,
            shift.ctypes.data, int(shift.ndim == 2), float(self.reach), float(mu_b),
            float(delta), rho, PENALTY_WIDTH, at_reach.ctypes.data, n, spheres,
            pointers[0], L.ctypes.data, *pointers[1:])

    def _fusable(self) -> bool:
        return self.reach is not None and self._library() is not None

    def _psi(self, x, mu_b, delta, rho):
        """The truncated barrier and its first two derivatives at the margins x."""
        v, d1, d2 = _barrier_terms(x, mu_b, delta, rho)
        if self.reach is None:
            return v, d1, d2
        vR, d1R, d2R = self._at_reach(mu_b, delta, rho)
        h = np.minimum(x - self.reach, 0.0)   # (zero beyond the reach)
        within = x < self.reach
        return (np.where(within, v - vR - d1R * h - 0.5 * d2R * h * h, 0.0),
                np.where(within, d1 - d1R - d2R * h, 0.0), np.where(within, d2 - d2R, 0.0))

    def value(self, q, mu_b, delta, shrink, scene) -> np.ndarray:
        """The clearances' running cost at the rows of q (N, n): (N,)."""
        scene = np.asarray(scene, dtype=float).reshape(-1)
        count = len(q)
        if not len(self._term_shrink) or (mu_b == 0 and scene[-1] == 0):
            return np.zeros(count)
        C = self._call('centres', count)(np.asarray(q, dtype=float).T)[0]
        if self._fusable():
            L = np.zeros(count)
            self._fused(C, scene, shrink, mu_b, delta, L)
            return _keep_nan(L, C)
        p, _, x, _ = self._near(C, scene, shrink, False)
        L = np.bincount(p, self._psi(x, mu_b, delta, scene[-1])[0], minlength=count)
        return _keep_nan(L, C)

    def derivatives(self, q, mu_b, delta, shrink, scene):
        """Running cost (N,), its gradient in q (N, n) and its Hessian in q (N, n, n) at the
        rows of q (N, n)."""
        q = np.asarray(q, dtype=float)
        scene = np.asarray(scene, dtype=float).reshape(-1)
        count, n = q.shape
        if not len(self._term_shrink):
            return np.zeros(count), np.zeros((count, n)), np.zeros((count, n, n))
        C, Jc = self._call('kinematics', count)(q.T)   # (3 spheres, N), (3 spheres, n N)
        spheres = C.shape[0] // 3
        if self._fusable():
            L, grad, H, GC = (np.zeros(count), np.zeros((count, n)), np.zeros((count, n, n)),
                              np.zeros((count, 3 * spheres)))
            self._fused(C, scene, shrink, mu_b, delta, L, np.ascontiguousarray(Jc), grad, H,
                        GC)
            H += self._call('curvature', count)(q.T, GC.T)[0].reshape(n, count, n).transpose(
                1, 0, 2)
            return _keep_nan(L, C), grad, H
        p, t, x, ga = self._near(C, scene, shrink, True)
        v, d1, d2 = self._psi(x, mu_b, delta, scene[-1])
        L = _keep_nan(np.bincount(p, v, minlength=count), C)
        a, b = self._shared['term_a'][t], self._shared['term_b'][t]
        gb = np.zeros((len(t), 3))
        pair = np.flatnonzero(b >= 0)
        if len(pair):
            Cp = C.T.reshape(count, spheres, 3)
            diff = Cp[p[pair], a[pair]] - Cp[p[pair], b[pair]]
            u = diff / (np.sqrt(np.sum(diff * diff, axis=1) + SMOOTH * SMOOTH)[:, None]
                        * SCALE)
            ga[pair], gb[pair] = u, -u
        grad, H, GC = (np.zeros((count, n)), np.zeros((count, n, n)),
                       np.zeros((count, 3 * spheres)))
        Jc = np.ascontiguousarray(Jc)
        library = self._library()
        if library is not None:
            assemble = library[0]
            p_, a_, b_ = (np.ascontiguousarray(z, dtype=np.int64) for z in (p, a, b))
            ga, gb, d1, d2 = (np.ascontiguousarray(z, dtype=float) for z in (ga, gb, d1, d2))
            assemble(len(t), n, spheres, n * count, *(z.ctypes.data for z in (
                p_, a_, b_, ga, gb, d1, d2, Jc, grad, H, GC)))
        else:
            _assemble(p, a, b, ga, gb, d1, d2, Jc.reshape(3 * spheres, count, n), grad, H, GC)
        H += self._call('curvature', count)(q.T, GC.T)[0].reshape(n, count, n).transpose(
            1, 0, 2)
        return L, grad, H

    def _distances(self, points, scene, slots, gradients: bool):
        """The smooth signed distances (K,) of points (K, 3) to the slots' shapes and, with
        ``gradients``, their gradients (K, 3)."""
        K = len(points)
        size = max(64, 1 << (K - 1).bit_length())   # a few map sizes, padded
        P = np.zeros((3, size))
        P[:, :K] = points.T
        S = np.tile(scene[:PARAMS, None], (1, size))
        S[:, :K] = scene[:self._shared['slots'] * PARAMS].reshape(-1, PARAMS)[slots].T
        if gradients:
            d, g = self._call('distance', size)(P, S)
            return d[0, :K], g[:, :K].T
        return (self._call('distance_value', size)(P, S)[0][0, :K],)
