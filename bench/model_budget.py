"""Where the model-size budget lies: build time and peak memory of serial chains against joints.

Each chain is built in a fresh process (so peak memory is its own, gcc included) with a fresh
compile cache, as the node builds a new robot description: the model, the default cost's
functions and their quick build (the optimised build runs later, in the background, and is not
timed here). The last column is one global-search plan's wall time under a 30 s limit.

    .venv/bin/python bench/model_budget.py [N ...]     (default: 3 6 7 12 16 20)
"""
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def child(n: int):
    sys.path.insert(0, os.path.join(HERE, '..', 'test'))
    import numpy as np
    import urdfs
    from riemannian_planner.compiled.codegen import COMPILE_LIMIT, instructions
    from riemannian_planner.model import RobotModel
    from riemannian_planner.search import Planner, PlannerSettings, PlanRequest
    t0 = time.monotonic()
    model = RobotModel(urdfs.serial_chain(n))
    planner = Planner(model, PlannerSettings(time_limit=30.0, enforce_limits=False))
    prob = planner.problem('torque')
    built = time.monotonic() - t0
    sizes = [instructions(g) for g in prob._function_groups(segments=False)] \
        if not prob.compiled else []
    t1 = time.monotonic()
    try:
        r = planner.plan(PlanRequest(q0=np.zeros(n), qT=np.full(n, 0.3), duration=2.0))
        status = f'cost {r.cost:.4g}'
    except Exception as exc:  # noqa: BLE001 - reported, the bench goes on
        status = type(exc).__name__
    planned = time.monotonic() - t1
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(json.dumps(dict(n=n, build_s=built, own_mb=own, gcc_mb=kids, compiled=prob.compiled,
                          plan_s=planned, plan=status, compile_limit=COMPILE_LIMIT,
                          sizes=sizes)))


def main(argv):
    if argv and argv[0] == '--child':
        child(int(argv[1]))
        return 0
    ns = [int(x) for x in argv] or [3, 6, 7, 12, 16, 20]
    print(f'{"joints":>6} {"build [s]":>10} {"python [MB]":>12} {"gcc [MB]":>9} '
          f'{"plan [s]":>9}  plan')
    for n in ns:
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, 'RIEMANNIAN_PLANNER_CACHE': cache,
                   'RIEMANNIAN_PLANNER_COMPILE': 'sync'}
            out = subprocess.run([sys.executable, __file__, '--child', str(n)], env=env,
                                 capture_output=True, text=True, timeout=1800)
        line = [x for x in out.stdout.splitlines() if x.startswith('{')]
        if not line:
            print(f'{n:>6} failed: {out.stderr[-500:]}')
            continue
        d = json.loads(line[-1])
        print(f'{n:>6} {d["build_s"]:>10.1f} {d["own_mb"]:>12.0f} {d["gcc_mb"]:>9.0f} '
              f'{d["plan_s"]:>9.1f}  {d["plan"]}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
