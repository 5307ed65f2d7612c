"""Benchmark: the direct method's per-point functions, CasADi's compiled map against the
vector-unit code of ``riemannian_planner.compiled.vectorised``, in one run.

For the paper's UR5 (joints 1-3) and the 6-joint UR5, the running cost with its gradient and
Hessian (``point``) and the running cost alone (``value``) at as many points as the global
search's exploration evaluates at once (8 starts x 11 knot intervals x 4 Gauss points = 352),
and at the 60-point refinement's 220. Both are compiled with the flags the planner uses (CasADi's
at -O2 -march=native, the vector code at -O3 -march=native) into a temporary folder; the best
of several timings of each, taken in turn. Also checks that both give the same numbers.

    .venv/bin/python bench/bench_vectorised.py [--repeats 7]
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from riemannian_planner.compiled.codegen import BufferedCall, compile_functions  # noqa: E402
from riemannian_planner.direct import direct_point_functions  # noqa: E402
from riemannian_planner.model import RobotModel, bundled_urdf  # noqa: E402
from riemannian_planner.pmp import OptimalControlSystem  # noqa: E402
from riemannian_planner.compiled.vectorised import compile_vectorised  # noqa: E402

ARM = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']
WRIST = {'wrist_1_joint': 0.1, 'wrist_2_joint': 0.1, 'wrist_3_joint': 0.1}


def best_time(fn, calls=50, repeats=7):
    best = float('inf')
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--repeats', type=int, default=7)
    args = p.parse_args(argv)
    folder = tempfile.mkdtemp(prefix='rp-bench-vector-')
    rows = []
    try:
        for name, model in (('UR5 joints 1-3', RobotModel(bundled_urdf('ur5'), joints=ARM,
                                                          locked=WRIST)),
                            ('UR5 6 joints', RobotModel(bundled_urdf('ur5')))):
            system = OptimalControlSystem(model)
            point, value = direct_point_functions(system)
            t0 = time.perf_counter()
            vec = compile_vectorised({'point': point, 'value': value}, folder)
            build = time.perf_counter() - t0
            rng = np.random.default_rng(0)
            for count in (352, 220):
                x = [rng.uniform(-1, 1, (model.n, count)) for _ in range(3)]
                c = compile_functions({'point': point.map(count), 'value': value.map(count)},
                                      folder, quick=False)
                for kind in ('point', 'value'):
                    ref = BufferedCall(c[kind])
                    fast = vec[kind].map(count)
                    error = max(float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))))
                                for a, b in zip(fast(*x, 1.0, 0.5), ref(*x, 1.0, 0.5)))
                    t_ref = best_time(lambda: ref.raw(*x, 1.0, 0.5), repeats=args.repeats)
                    t_vec = best_time(lambda: fast.raw(*x, 1.0, 0.5), repeats=args.repeats)
                    rows.append((name, kind, count, t_ref, t_vec, error, build))
                    print(f'{name} {kind} x{count}: CasADi {t_ref * 1e3:.3f} ms, vector '
                          f'{t_vec * 1e3:.3f} ms, ratio {t_ref / t_vec:.2f}, largest relative '
                          f'difference {error:.1e} (vector build {build:.1f} s)', flush=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    print()
    print('| model | function | points | CasADi [ms] | vector [ms] | ratio | vector build [s] |')
    print('|---|---|---|---|---|---|---|')
    for name, kind, count, t_ref, t_vec, _, build in rows:
        print(f'| {name} | {kind} | {count} | {t_ref * 1e3:.3f} | {t_vec * 1e3:.3f} | '
              f'{t_ref / t_vec:.2f} | {build:.1f} |')


if __name__ == '__main__':
    main()
