"""Benchmark: how often the default global search finds the cheapest basin (issue #17).

40 seeded random problems, rest to rest, gravity, torque cost, durations 1 to 4 s:

* robots: the paper's two-link arm (bundled), example-robot-data's UR5 with 3 joints (wrist
  locked at 0.1 rad) and with 6, and example-robot-data's Panda (7 joints, fingers locked);
* unconstrained (``enforce_limits=False``: position limits by the penalty only) and with every
  limit held (the default);
* 5 problems per robot and mode.

Each problem has a reference, the lowest cost found by a long search, stored with how it was
found in ``bench/global_search_references.json``: this project's exhaustive search (its time
budget) and an independent one, IPOPT (``riemannian_planner.reference.ipopt``: the B-spline
transcription with exact Hessians, every limit a hard constraint) from many starts of its own
(the cubic and random bumps of up to pi on every joint, from another random generator).
``--references`` computes them (long: about a minute or more per problem); a problem whose
stored reference is missing is skipped, and said so. A problem with every limit held that no
motion can solve (a joint's travel at its velocity limit takes longer than the duration:
:func:`~riemannian_planner.search.duration.proven_infeasible`) has that proof for reference,
and its right answer is LIMITS_INFEASIBLE.

The benchmark plans each problem with the default options (warm: the functions are built
before any timing) and prints, per robot and mode, how often the answer lands within 1 % of
the reference (or below it), and the median and worst plan times.

    .venv/bin/python bench/global_search.py [--only ur5-3] [--json out.json]
    .venv/bin/python bench/global_search.py --references [--budget 40] [--ipopt-starts 6]

``--record`` stores an answer of the default search that beats its reference (converged,
certified, inside the limits, its effort recomputed by RNEA within 1 %) as the new reference.
``--seed S`` draws another 40 problems (a validation set, against tuning the search on these
40), whose references are stored in ``bench/global_search_references_seed<S>.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from riemannian_planner.direct import BSpline, cubic_interpolation  # noqa: E402
from riemannian_planner.exceptions import LimitsInfeasible, PlannerError  # noqa: E402
from riemannian_planner.model import RobotModel, bundled_urdf  # noqa: E402
from riemannian_planner.reference.ipopt import DirectSolver  # noqa: E402
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest  # noqa: E402
from riemannian_planner.search.duration import proven_infeasible  # noqa: E402

sys.path.insert(0, HERE)
import references  # noqa: E402

REFERENCES = os.path.join(HERE, 'global_search_references.json')
PER_CLASS = 5
SEED = 2026
WITHIN = 0.01
MODES = ('unconstrained', 'limits')


def _erd(path: str) -> str:
    import example_robot_data
    return os.path.join(example_robot_data.getModelPath(path), path)


def robots():
    """name -> (model factory, the range [lo, hi] of the random joint positions)."""
    ur5 = 'ur_description/urdf/ur5_robot.urdf'
    wrist = {'wrist_1_joint': 0.1, 'wrist_2_joint': 0.1, 'wrist_3_joint': 0.1}
    arm = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']
    panda = 'panda_description/urdf/panda.urdf'
    return {
        'two_link': (lambda: RobotModel(bundled_urdf('two_link')),
                     (np.array([-np.pi, -np.pi]), np.array([np.pi, np.pi]))),
        'ur5-3': (lambda: RobotModel(_erd(ur5), joints=arm, locked=wrist),
                  (np.array([-np.pi, -np.pi, -2.5]), np.array([np.pi, 0.0, 2.5]))),
        'ur5-6': (lambda: RobotModel(_erd(ur5)),
                  (np.array([-np.pi, -np.pi, -2.5, -2.5, -2.5, -2.5]),
                   np.array([np.pi, 0.0, 2.5, 2.5, 2.5, 2.5]))),
        'panda-7': (lambda: RobotModel(_erd(panda), joints=[f'panda_joint{k}'
                                                            for k in range(1, 8)],
                                       locked={'panda_finger_joint1': 0.0}),
                    None),   # inside its (narrow) position limits, 5 % from them
    }


def problems(seed: int = SEED):
    """The 40 problems: dicts with id, robot, mode, q0, qT, T (seeded: always the same)."""
    rng = np.random.default_rng(seed)
    out = []
    for name, (make, box) in robots().items():
        model = None
        for mode in MODES:
            for i in range(PER_CLASS):
                if box is None:
                    model = model or make()
                    lo, hi = np.asarray(model.lower), np.asarray(model.upper)
                    pad = 0.05 * (hi - lo)
                    box_ = (lo + pad, hi - pad)
                else:
                    box_ = box
                q0, qT = rng.uniform(*box_), rng.uniform(*box_)
                out.append(dict(id=f'{name}/{mode}/{i}', robot=name, mode=mode,
                                q0=q0.tolist(), qT=qT.tolist(),
                                T=round(float(rng.uniform(1.0, 4.0)), 3)))
    return out


def planner_for(robot: str, mode: str, cache={}):
    key = (robot, mode)
    if key not in cache:
        model = robots()[robot][0]()
        cache[key] = Planner(model, PlannerSettings(enforce_limits=mode == 'limits'))
    return cache[key]


def request(p: dict, **kw) -> PlanRequest:
    return PlanRequest(np.array(p['q0']), np.array(p['qT']), p['T'], **kw)


# --- references ----------------------------------------------------------------------------

def ipopt_reference(p: dict, starts: int, budget: float):
    """The lowest cost IPOPT reaches from ``starts`` initial paths (the cubic first, then
    random bumps), within ``budget`` seconds: (cost, how)."""
    planner = planner_for(p['robot'], p['mode'])
    model = planner.model
    system = planner.problem('torque').system
    n, T = model.n, p['T']
    K = max(20, int(math.ceil(8 * T)))
    limits = planner.limits if p['mode'] == 'limits' else None
    solver = DirectSolver(system, control_points=K, limits=limits)
    start, goal = np.r_[p['q0'], np.zeros(n)], np.r_[p['qT'], np.zeros(n)]
    tt = np.linspace(0, T, 4 * K)
    base = cubic_interpolation(start, goal, T, tt)[0]
    bump = np.sin(np.pi * tt / T)[:, None] ** 2
    rng = np.random.default_rng((SEED, 7))
    spline = BSpline(K, T)
    best, how = math.inf, ''
    end = time.monotonic() + budget
    for i in range(starts):
        if time.monotonic() > end:
            break
        path = base if i == 0 else base + bump * rng.uniform(-np.pi, np.pi, n)
        d = solver.solve(start, goal, T, guess=spline.fit(tt, path), limits=True,
                         should_stop=lambda: time.monotonic() > end)
        if d.success and d.cost < best:
            best, how = float(d.cost), f'IPOPT start {i} of {starts} ({K} control points)'
    return best, how


def _warm(planner, p, warmed=set()):
    """Build (and compile) a planner's functions before anything is timed."""
    try:
        # the first time a global search (its functions, the position fallback's included),
        # then a local one for each problem's own
        planner.plan(request(p, search='local' if planner in warmed else 'global'))
    except PlannerError:
        pass   # the functions are built all the same
    warmed.add(planner)
    # ... and the optimised build's (vector code), which otherwise compiles in the
    # background beside the timed plans (on the Panda, minutes of gcc)
    planner.problem('torque').wait_compiled(optimised=True)


def make_references(budget: float, ipopt_starts: int, only: str = '', redo: bool = False,
                    seed: int = SEED):
    stored = _load(seed)
    for p in problems(seed):
        if only and not p['id'].startswith(only):
            continue
        old = stored.get(p['id'], {})
        if not redo and old.get('q0') == p['q0'] and old.get('reference') is not None:
            continue   # kept (--redo computes it again)
        planner = planner_for(p['robot'], p['mode'])
        proof = _proof(planner, p)
        if proof is not None:
            # No motion can hold the limits: the reference is that proof.
            stored[p['id']] = dict(q0=p['q0'], qT=p['qT'], T=p['T'], reference=None,
                                   infeasible=True, found=[dict(method='proof', how=proof)])
            _save(stored, seed)
            print(f"{p['id']:24s} infeasible: {proof}", flush=True)
            continue
        _warm(planner, p)
        entry = dict(q0=p['q0'], qT=p['qT'], T=p['T'], found=[])
        t0 = time.monotonic()
        try:
            r = planner.plan(request(p, search='exhaustive', time_budget=budget))
            entry['found'].append(dict(method='exhaustive', cost=r.cost, budget=budget,
                                       basins=r.basins, basin_costs=r.basin_costs,
                                       strategy=r.strategy, certified=r.certified))
        except PlannerError as exc:
            entry['found'].append(dict(method='exhaustive', error=str(exc)))
        try:
            cost, how = ipopt_reference(p, ipopt_starts, budget)
            entry['found'].append(dict(method='ipopt', cost=cost, how=how))
        except Exception as exc:  # noqa: BLE001 - recorded, the others go on
            entry['found'].append(dict(method='ipopt', error=f'{type(exc).__name__}: {exc}'))
        costs = [f['cost'] for f in entry['found'] if math.isfinite(f.get('cost', math.inf))]
        entry['reference'] = min(costs) if costs else None
        stored[p['id']] = entry
        _save(stored, seed)
        found = ', '.join(f"{f['method']} {f.get('cost', float('nan')):.6g}"
                          for f in entry['found'])
        print(f"{p['id']:24s} reference {entry['reference']}  ({found}; "
              f'{time.monotonic() - t0:.0f} s)', flush=True)


def _proof(planner, p: dict):
    """Why no motion of the problem's duration holds its limits (a joint's travel at its
    velocity limit takes longer: :func:`riemannian_planner.search.duration.proven_infeasible`),
    or None."""
    if p['mode'] != 'limits':
        return None
    checked = planner.validate(request(p))   # (the goal as the planner takes it)
    e = proven_infeasible(planner.limits, checked.start, checked.goal, p['T'])
    return None if e is None else f'{e.joint} {e.kind}: {e.proof}'


def _references_file(seed: int) -> str:
    return REFERENCES if seed == SEED else \
        os.path.join(HERE, f'global_search_references_seed{seed}.json')


def _load(seed: int = SEED) -> dict:
    return references.load(_references_file(seed))


def _save(stored: dict, seed: int = SEED):
    references.save(_references_file(seed), stored)


# --- the benchmark -------------------------------------------------------------------------

def _rnea_effort(planner, r) -> float:
    """An answer's effort recomputed by pinocchio's RNEA at its output points (with the
    model's joint friction), trapezoidal rule."""
    from bench_solvers import inverse_dynamics
    m, tr = planner.model, r.trajectory
    tau = inverse_dynamics(m, tr.q, tr.v, tr.a) + tr.v * m.damping
    return float(np.trapezoid(np.sum(tau ** 2, axis=1), tr.t))


def _record(stored: dict, p: dict, planner, r, seed: int) -> bool:
    """Store an answer of the default search that is cheaper than the reference, converged,
    certified, inside the limits, and whose effort RNEA recomputes within 1 %, as the new
    reference (how it was found kept beside the others)."""
    ref = stored[p['id']]
    if not (r.converged and r.certified and r.within_limits and r.cost < ref['reference']
            * (1 - 1e-6)):
        return False
    recomputed = _rnea_effort(planner, r)
    if abs(recomputed - r.cost) > 0.01 * r.cost:
        return False
    ref['found'].append(dict(method='global', cost=r.cost, strategy=r.strategy,
                             certified=True, rnea_cost=recomputed,
                             how='the default global search (bench/global_search.py --record)'))
    ref['reference'] = r.cost
    _save(stored, seed)
    return True


def run(only: str = '', seed: int = SEED, record: bool = False):
    stored = _load(seed)
    rows = []
    for p in problems(seed):
        if only and not p['id'].startswith(only):
            continue
        ref = stored.get(p['id'], {})
        planner = planner_for(p['robot'], p['mode'])
        # (proved again: a stored proof of other limits or another robot counts for nothing)
        infeasible = ref.get('infeasible', False) and _proof(planner, p) is not None
        if ref.get('q0') != p['q0'] or (ref.get('reference') is None and not infeasible):
            print(f"{p['id']:24s} no reference stored: skipped")
            continue
        if not infeasible:
            _warm(planner, p)
        t0 = time.monotonic()
        refused = False
        try:
            r = planner.plan(request(p))
            cost, error = r.cost, ''
        except PlannerError as exc:
            cost, error = math.nan, f'{type(exc).__name__}: {exc}'
            refused = isinstance(exc, LimitsInfeasible)
        took = time.monotonic() - t0
        # A problem proved infeasible is answered right by LIMITS_INFEASIBLE (its reference
        # printed as nan).
        reference = math.nan if infeasible else ref['reference']
        ok = refused if infeasible else (math.isfinite(cost) and
                                         cost <= reference * (1 + WITHIN))
        if infeasible and refused:
            error = ''
        rows.append(dict(id=p['id'], robot=p['robot'], mode=p['mode'], cost=cost,
                         reference=reference, within=ok, time=took, error=error))
        verdict = ('ok, refused' if infeasible else 'ok') if ok else \
            'WRONG: proved infeasible' if infeasible and not error else \
            'ABOVE' if not error else 'FAILED'
        if record and not error and not infeasible and _record(stored, p, planner, r, seed):
            verdict += ', recorded as the reference'
        print(f"{p['id']:24s} T {p['T']:5.2f}  cost {cost:12.6g}  reference {reference:12.6g}"
              f"  {verdict}  {took:6.2f} s"
              + (f'  {error[:80]}' if error else ''), flush=True)
    print()
    print(f'{"robot":8s} {"mode":13s} {"within 1 %":>11s} {"median s":>9s} {"worst s":>8s}')
    for robot in robots():
        for mode in MODES:
            sel = [r for r in rows if r['robot'] == robot and r['mode'] == mode]
            if not sel:
                continue
            times = [r['time'] for r in sel]
            print(f'{robot:8s} {mode:13s} {sum(r["within"] for r in sel):>5d} / {len(sel):<3d} '
                  f'{statistics.median(times):9.2f} {max(times):8.2f}')
    if rows:
        print(f'all: {sum(r["within"] for r in rows)} / {len(rows)} within 1 % of the reference')
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--references', action='store_true',
                   help='compute and store the references (long)')
    p.add_argument('--budget', type=float, default=40.0,
                   help='time budget [s] of each reference search (exhaustive, IPOPT)')
    p.add_argument('--ipopt-starts', type=int, default=6)
    p.add_argument('--redo', action='store_true',
                   help='with --references: compute the stored ones again too')
    p.add_argument('--only', default='', help='problems whose id starts with this')
    p.add_argument('--json', default=None, help='write the rows as JSON')
    p.add_argument('--seed', type=int, default=SEED,
                   help='another 40 problems (their references in their own file)')
    p.add_argument('--record', action='store_true',
                   help='store an answer cheaper than its reference (converged, certified, '
                        'inside the limits, its effort recomputed by RNEA) as the reference')
    args = p.parse_args(argv)
    if args.references:
        make_references(args.budget, args.ipopt_starts, args.only, args.redo, args.seed)
        return 0
    rows = run(args.only, args.seed, args.record)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
