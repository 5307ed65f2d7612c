"""Robustness: random 6-joint UR5 problems, both search modes, with and without joint friction.

Each problem is rest to rest in T = 2 s between two seeded random configurations (joints in
[-2.5, 2.5] rad), torque cost, gravity. For every mode the script counts the plans that
converged, were certified (no conjugate point) and stayed inside the joint limits, and prints the
median solve time and the median ratio of the global to the local cost.

    .venv/bin/python bench/robustness.py [--problems 10] [--seed 7]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from riemannian_planner.exceptions import SolverFailed  # noqa: E402
from riemannian_planner.model import RobotModel, bundled_urdf  # noqa: E402
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--problems', type=int, default=10)
    p.add_argument('--seed', type=int, default=7)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    problems = [(rng.uniform(-2.5, 2.5, 6), rng.uniform(-2.5, 2.5, 6))
                for _ in range(args.problems)]
    print('| friction | mode | converged | certified | inside limits | median time [s] | '
          'median cost global/local |')
    print('|---|---|---|---|---|---|---|')
    for friction in (None, 0.0):
        model = RobotModel(bundled_urdf('ur5'), friction=friction)
        planner = Planner(model, PlannerSettings(compile='sync', enforce_limits=False))
        planner.problem('torque').wait_compiled(optimised=True)
        costs = {}
        for mode in ('local', 'global'):
            ok = cert = inside = 0
            times = []
            for i, (q0, qT) in enumerate(problems):
                t0 = time.perf_counter()
                try:
                    r = planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0, search=mode))
                except SolverFailed as exc:
                    print(f'  {mode} problem {i}: {exc}', file=sys.stderr)
                    costs[(mode, i)] = float('nan')
                    continue
                times.append(time.perf_counter() - t0)
                ok += r.converged
                cert += r.certified
                inside += r.within_limits
                costs[(mode, i)] = r.cost
            ratios = [costs[('global', i)] / costs[('local', i)] for i in range(len(problems))
                      if mode == 'global' and np.isfinite(costs[('global', i)])
                      and np.isfinite(costs[('local', i)])]
            label = 'URDF damping' if friction is None else 'none'
            ratio = f'{statistics.median(ratios):.2f}' if ratios else ''
            print(f'| {label} | {mode} | {ok}/{len(problems)} | {cert}/{len(problems)} | '
                  f'{inside}/{len(problems)} | {statistics.median(times) if times else 0:.2f} | '
                  f'{ratio} |', flush=True)


if __name__ == '__main__':
    main()
