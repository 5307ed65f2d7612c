"""Benchmark: plans among obstacles against the same plans without geometry, in one run.

Robot: example-robot-data's UR5, all 6 joints (its collision meshes and SRDF; no joint
friction), rest to rest, gravity, torque cost. Scene: a table under the base (its top 1 mm
below the base) and two boxes in front of the robot. Requests: seeded random starts and goals
above the table, both clear of the boxes and of the robot itself by the margin (1 cm), of
1.5 to 3 s.

For each request, warm (functions built and compiled before any timing):

* **with geometry**: the planner with self-collision, the table and the boxes (default
  options), and the node's exact check of its answer (coal along the controller's quintic
  interpolation, no point moving more than 5 mm between checks), timed together;
* **without geometry**: the same planner without any (the limits alone).

The issue's target: the median time with geometry at most 3 times the median without. Also
printed: each answer's closest approach (coal on the meshes, at 1 ms) and how far the plan
without geometry goes into the obstacles.

References (``--references``, long: minutes a request): the lowest cost an independent
multi-start search finds for each request, stored in ``bench/collision_references.json`` by
seed and index. IPOPT (:class:`riemannian_planner.reference.ipopt.DirectSolver`: the B-spline
transcription, exact Hessians, every joint limit and every sphere term of the clearances a hard
constraint) from the cubic and random bumps of up to pi on every joint (another random
generator than the planner's); a solution counts if coal finds it clear of everything by the
margin (less 1 mm) on the meshes at 1 ms. The spheres cover the links with room to spare, and
IPOPT's spline is coarser than the planner's, so a reference is the cost of a feasible motion in
its basin, above that basin's optimum on the meshes: what it checks is that the planner finds no
dearer basin than IPOPT's best (the issue: within 2 %), not how close it comes to the exact
optimum. With references stored, the benchmark prints each answer's cost against its
request's.

    .venv/bin/python bench/collision.py [--count 5] [--seed 7] [--blocked] [--json out.json]
    .venv/bin/python bench/collision.py --references [--count 5] [--seed 7] [--blocked]
        [--starts 3] [--budget 900] [--only 1,4]

``--blocked``: only requests whose straight path (the cubic interpolation in joint space) goes
into a box: the motion must pass it over, under, left or right (the plain requests' straight
paths are clear of the boxes, and their obstacle is mostly the table gravity pulls them into).

``--random-scenes``: a scene of its own for each request, as a user's would differ from the
bench's: the table as the workcell, and one to three seeded random primitives (boxes, spheres,
cylinders at random orientations) carried by the request (``PlanRequest.obstacles``). The first
is placed where the straight path takes a wrist or the forearm half-way (so it is in the way),
the others anywhere within reach; start and goal clear them all by the margin (keys
"<seed>r/<i>").
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from riemannian_planner.clearance import Clearance  # noqa: E402
from riemannian_planner.collision import (MeshResolver, Obstacle, RobotGeometry,  # noqa: E402
                                          Scene)
from riemannian_planner.direct import BSpline, cubic_interpolation  # noqa: E402
from riemannian_planner.exceptions import PlannerError  # noqa: E402
from riemannian_planner.limits import limits_of  # noqa: E402
from riemannian_planner.model import RobotModel  # noqa: E402
from riemannian_planner.reference.ipopt import DirectSolver  # noqa: E402
from riemannian_planner.sampling import quintic_interpolation  # noqa: E402
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest  # noqa: E402

sys.path.insert(0, HERE)
from limits import erd_ur5  # noqa: E402
import references  # noqa: E402

MARGIN = 0.01
REFERENCES = os.path.join(HERE, 'collision_references.json')
WITHIN = 0.02
SCENE = [dict(id='table', type='box', dimensions=[2.0, 2.0, 0.1], position=[0, 0, -0.051]),
         dict(id='box_a', type='box', dimensions=[0.2, 0.2, 0.3], position=[0.45, 0.25, 0.15]),
         dict(id='box_b', type='box', dimensions=[0.15, 0.3, 0.2], position=[0.4, -0.35, 0.1])]


def cell():
    path = erd_ur5()
    share = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
        os.path.dirname(path)))))
    srdf = os.path.join(os.path.dirname(os.path.dirname(path)), 'srdf', 'ur5.srdf')
    model = RobotModel(path)
    geometry = RobotGeometry(model, srdf=srdf, resolver=MeshResolver('', [share]))
    return model, geometry, Scene([Obstacle.from_dict(o) for o in SCENE])


def requests(model, checker, count: int, seed: int, blocked: bool = False):
    """Random rest-to-rest requests whose start and goal clear everything by the margin;
    ``blocked``: only those whose straight path (the cubic interpolation in joint space) goes
    into a box (the paths around it, over, under, left or right, are the search's to find)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < count:
        q = rng.uniform(-1.0, 1.0, (2, 6)) * np.array([2.5, 1.5, 2.5, 2.5, 2.5, 2.5])
        q[:, 1] -= 1.0   # the upper arm above the table
        if all(checker.violation(x) is None for x in q):
            T = float(rng.uniform(1.5, 3.0))
            if not blocked or _into_a_box(checker, q[0], q[1], T):
                out.append((q[0], q[1], T))
    return out


#: the links a random scene's first obstacle is placed at, half-way along the straight path
IN_THE_WAY = ('forearm_link', 'wrist_1_link', 'wrist_3_link')


def random_primitive(rng, oid: str, centre) -> dict:
    """A box, sphere or cylinder of random size and orientation centred at ``centre``."""
    kind = rng.choice(['box', 'sphere', 'cylinder'])
    if kind == 'box':
        dims = rng.uniform(0.05, 0.3, 3).tolist()
    elif kind == 'sphere':
        dims = [float(rng.uniform(0.04, 0.15))]
    else:
        dims = [float(rng.uniform(0.03, 0.1)), float(rng.uniform(0.1, 0.6))]
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return dict(id=oid, type=str(kind), dimensions=dims, position=[float(x) for x in centre],
                orientation=quat.tolist())


def random_scene_requests(model, geometry, table, count: int, seed: int):
    """(q0, qT, T, obstacles) with a random scene each (``--random-scenes``)."""
    import pinocchio as pin
    rng = np.random.default_rng((seed, 11))
    m = model.model
    data = m.createData()
    out = []
    while len(out) < count:
        q = rng.uniform(-1.0, 1.0, (2, 6)) * np.array([2.5, 1.5, 2.5, 2.5, 2.5, 2.5])
        q[:, 1] -= 1.0
        T = float(rng.uniform(1.5, 3.0))
        mid = cubic_interpolation(np.r_[q[0], np.zeros(6)], np.r_[q[1], np.zeros(6)], T,
                                  np.array([T / 2]))[0][0]
        pin.framesForwardKinematics(m, data, model.to_pinocchio(mid))
        link = IN_THE_WAY[rng.integers(len(IN_THE_WAY))]
        centres = [data.oMf[m.getFrameId(link)].translation + rng.uniform(-0.08, 0.08, 3)]
        for _ in range(int(rng.integers(0, 3))):
            r, a = rng.uniform(0.3, 0.8), rng.uniform(-np.pi, np.pi)
            centres.append(np.array([r * np.cos(a), r * np.sin(a), rng.uniform(0.05, 0.7)]))
        if any(c[2] < 0.0 or np.hypot(c[0], c[1]) < 0.2 for c in centres):
            continue   # not in the table, not on the base
        obstacles = tuple(Obstacle.from_dict(random_primitive(rng, f'obstacle_{k}', c))
                          for k, c in enumerate(centres))
        checker = geometry.checker(table.merged(obstacles), MARGIN)
        if all(checker.violation(x) is None for x in q):
            out.append((q[0], q[1], T, obstacles))
    return out


def _into_a_box(checker, q0, qT, T) -> bool:
    """Whether the cubic interpolation from q0 to qT comes within the margin of a box."""
    n = len(q0)
    q = cubic_interpolation(np.r_[q0, np.zeros(n)], np.r_[qT, np.zeros(n)], T,
                            np.linspace(0.0, T, 100))[0]
    for x in q:
        c = checker.violation(x)
        if c is not None and 'box' in c.body_a + c.body_b:
            return True
    return False


def closest(checker, result) -> float:
    tr = result.trajectory
    t = np.arange(0.0, tr.t[-1] + 1e-12, 1e-3)
    q = quintic_interpolation(tr.t, tr.q, tr.v, tr.a, t)[0]
    return min(checker.closest(x).distance for x in q)


def _load() -> dict:
    return references.load(REFERENCES)


def _save(stored: dict):
    references.save(REFERENCES, stored)


def _key(seed: int, i: int, blocked: bool = False, random_scenes: bool = False) -> str:
    return f'{seed}{"b" if blocked else ""}{"r" if random_scenes else ""}/{i}'


def _same(stored: dict, q0, qT, T) -> bool:
    """Whether a stored reference is this request's."""
    return stored.get('q0') == list(q0) and stored.get('qT') == list(qT) and \
        stored.get('T') == T


def make_references(model, geometry, workcell, reqs, seed: int, starts: int, budget: float,
                    only=(), blocked: bool = False, random_scenes: bool = False):
    """IPOPT from ``starts`` initial paths per request (the cubic, then random bumps), within
    ``budget`` seconds a request; stored as they come. ``only``: these requests' indices."""
    system = Planner(model, PlannerSettings(joint_friction=False)).problem('torque').system
    stored, solvers = _load(), {}
    for i, (q0, qT, T, obstacles) in enumerate(reqs):
        if only and i not in only:
            continue
        key = _key(seed, i, blocked, random_scenes)
        old = stored.get(key, {})
        if _same(old, q0, qT, T) and old.get('reference') is not None \
                and len(old['found']) >= starts:
            continue   # (a request with no reference yet, or fewer starts, is computed again)
        scene = workcell.merged(obstacles)
        exact = geometry.checker(scene, 0.0)
        clear = geometry.checker(scene, MARGIN - 1e-3)
        K = max(20, int(np.ceil(8 * T)))
        # (a request's own scene, a solver of its own: obstacles hold arrays, unhashable)
        own = i if obstacles else None
        if (K, own) not in solvers:
            solvers[K, own] = DirectSolver(
                system, control_points=K, limits=limits_of(model),
                clearance=Clearance(geometry, scene, MARGIN), tol=1e-8)
        solver, n = solvers[K, own], model.n
        start, goal = np.r_[q0, np.zeros(n)], np.r_[qT, np.zeros(n)]
        tt = np.linspace(0, T, 4 * K)
        spline = BSpline(K, T)
        base = cubic_interpolation(start, goal, T, tt)[0]
        bump = np.sin(np.pi * tt / T)[:, None] ** 2
        rng = np.random.default_rng((seed, i, 7))
        found, end = [], time.monotonic() + budget
        for k in range(starts):
            if time.monotonic() > end:
                break
            t0 = time.monotonic()
            path = base if k == 0 else base + bump * rng.uniform(-np.pi, np.pi, n)
            d = solver.solve(start, goal, T, guess=spline.fit(tt, path),
                             should_stop=lambda: time.monotonic() > end)
            q = d.positions(np.arange(0.0, T + 1e-12, 1e-3))
            contact = next((c for c in map(clear.violation, q) if c is not None), None)
            found.append(dict(start=k, how='the cubic' if k == 0 else 'a random bump',
                              status=d.status, success=bool(d.success), cost=float(d.cost),
                              clear=contact is None,
                              contact=None if contact is None else
                              f'{contact.body_a}/{contact.body_b} {contact.distance:.4f} m',
                              closest=float(min(exact.closest(x).distance for x in q)),
                              seconds=time.monotonic() - t0, control_points=K))
            print(key, json.dumps(found[-1]), flush=True)
        ok = [f for f in found if f['success'] and f['clear']]
        stored[key] = dict(q0=list(q0), qT=list(qT), T=T, found=found,
                           reference=min(f['cost'] for f in ok) if ok else None)
        _save(stored)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--count', type=int, default=5)
    p.add_argument('--seed', type=int, default=7)
    p.add_argument('--json', default='')
    p.add_argument('--references', action='store_true')
    p.add_argument('--starts', type=int, default=3)
    p.add_argument('--budget', type=float, default=900.0)
    p.add_argument('--only', default='', help='references of these requests only: 1,4,7')
    p.add_argument('--blocked', action='store_true',
                   help='requests whose straight path goes into a box (keys "<seed>b/<i>")')
    p.add_argument('--random-scenes', action='store_true',
                   help='a random scene for each request, carried by it (keys "<seed>r/<i>")')
    args = p.parse_args(argv)
    model, geometry, scene = cell()
    if args.random_scenes:
        scene = Scene([o for o in scene.obstacles.values() if o.id == 'table'])
        reqs = random_scene_requests(model, geometry, scene, args.count, args.seed)
    else:
        reqs = [(q0, qT, T, ()) for q0, qT, T in
                requests(model, geometry.checker(scene, MARGIN), args.count, args.seed,
                         args.blocked)]
    settings = PlannerSettings(compile='sync', joint_friction=False)
    # (room for the table and a random scene's three obstacles, built before the timing)
    slots = 4 if args.random_scenes else None
    with_geometry = Planner(model, settings, limits_of(model).with_clearance(
        Clearance(geometry, scene, MARGIN, slots)))
    without = Planner(model, settings, limits_of(model))
    if args.references:
        only = {int(k) for k in args.only.split(',') if k.strip()}
        return make_references(model, geometry, scene, reqs, args.seed, args.starts,
                               args.budget, only, args.blocked, args.random_scenes)
    stored = _load()
    # warm: build and compile both planners' functions, the optimised build's vector code
    # included (it would otherwise compile beside the timed plans)
    for planner in (with_geometry, without):
        planner.problem('torque').build_barriers(True, 'global')   # (and the clearances')
        planner.problem('torque').wait_compiled(optimised=True)
    rows = []
    for i, (q0, qT, T, obstacles) in enumerate(reqs):
        row = dict(request=i, duration=T)
        if obstacles:
            row['obstacles'] = [o.to_dict() for o in obstacles]
        in_force = scene.merged(obstacles)
        checker = geometry.checker(in_force, MARGIN)
        exact = geometry.checker(in_force, 0.0)
        for name, planner in (('without', without), ('with', with_geometry)):
            t0 = time.perf_counter()
            try:
                r = planner.plan(PlanRequest(q0, qT, T, obstacles=obstacles if name == 'with'
                                             else ()))
                if name == 'with':   # the node's check, as the node runs it
                    tr = r.trajectory
                    contact = checker.check(tr.t, tr.q, lambda t: quintic_interpolation(
                        tr.t, tr.q, tr.v, tr.a, t)[0])
                    assert contact is None, contact
                row[f'{name}_time'] = time.perf_counter() - t0
                row[f'{name}_cost'] = r.cost
                row[f'{name}_closest'] = closest(exact, r)
            except PlannerError as exc:
                row[f'{name}_time'] = time.perf_counter() - t0
                row[f'{name}_error'] = f'{type(exc).__name__}: {exc}'[:160]
        ref = stored.get(_key(args.seed, i, args.blocked, args.random_scenes), {})
        if _same(ref, q0, qT, T) and ref.get('reference') is not None:
            row['reference'] = ref['reference']
            if 'with_cost' in row:
                row['above_reference'] = row['with_cost'] / ref['reference'] - 1.0
        rows.append(row)
        shown = dict(row)
        if obstacles:
            shown['obstacles'] = ' '.join(s.kind for o in obstacles for s in o.shapes)
        print(json.dumps(shown), flush=True)
    tw = [r['with_time'] for r in rows if 'with_cost' in r]
    to = [r['without_time'] for r in rows if 'without_cost' in r]
    if tw and to:
        ratio = float(np.median(tw) / np.median(to))
        print(f'median time with geometry {np.median(tw):.2f} s, without {np.median(to):.2f} s: '
              f'ratio {ratio:.2f} (target <= 3); {len(tw)}/{len(rows)} planned with geometry, '
              f'closest approach {min(r["with_closest"] for r in rows if "with_cost" in r):.4f}'
              f' m (margin {MARGIN})')
    compared = [r for r in rows if 'above_reference' in r]
    if compared:
        print(f'{sum(r["above_reference"] <= WITHIN for r in compared)}/{len(compared)} within '
              f'{WITHIN:.0%} of the reference (or below), the worst '
              f'{max(r["above_reference"] for r in compared):+.2%}; '
              f'{sum("reference" in r and "with_cost" not in r for r in rows)} with a '
              f'reference not planned')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=1)


if __name__ == '__main__':
    main()
