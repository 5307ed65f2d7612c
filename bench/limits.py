"""Benchmark: the constrained plans (every URDF limit held) against their peers, in one run.

Problems: example-robot-data's UR5 (the robot of issue #13; no joint friction), rest to rest,
gravity, torque cost: the paper's request (joints 1-3, wrist locked at 0.1 rad, T = 2 s) and
random requests of 1.5 to 3 s with 3 and 6 joints (start and goal uniform in [-pi, pi] for the
shoulder joints and [-2.5, 2.5] for the elbow and the wrist), seeded.

For each problem:

* **riemannian_planner**, default options (limits held), warm (its functions built and
  compiled before the timing): time, effort, and an independent check of the answer (pinocchio's
  RNEA at the output points: position, velocity, effort limits; the boundary states);
* **crocoddyl's SolverBoxFDDP** on the same problem (100 RK4 knots): the torque bounds natively
  (box-constrained controls), the velocity bounds by an ``ActivationModelQuadraticBarrier`` on
  the state residual (weight 1e4), the goal by a terminal cost of weight 1e6, warm-started from
  gravity compensation; its effort (piecewise-constant torques) and its largest velocity and
  goal violations (its bounds are soft, so it may break them);
* **toppra** (what a MoveIt user gets): the straight joint path retimed under the same velocity
  and effort limits, to the same duration (``TOPPRAsd``), and its minimal duration (``TOPPRA``);
  its effort beside the optimum's.

Ratios are crocoddyl's time over ours (> 1: we are faster). The timings run in turn, so the
shared machine's load hits them alike; compare ratios, not absolute times.

    .venv/bin/python bench/limits.py [--random 6] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import pinocchio as pin

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from riemannian_planner.exceptions import PlannerError  # noqa: E402
from riemannian_planner.model import RobotModel  # noqa: E402
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest  # noqa: E402

sys.path.insert(0, HERE)
from bench_solvers import inverse_dynamics  # noqa: E402

ARM = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']
WRIST = {'wrist_1_joint': 0.1, 'wrist_2_joint': 0.1, 'wrist_3_joint': 0.1}


def erd_ur5() -> str:
    import example_robot_data
    return os.path.join(example_robot_data.getModelPath('ur_description/urdf/ur5_robot.urdf'),
                        'ur_description', 'urdf', 'ur5_robot.urdf')


def requests(count: int, seed: int = 13):
    """(name, joints, q0, qT, T): the paper's and ``count`` random ones of each size."""
    rng = np.random.default_rng(seed)
    out = [('paper UR5 1-3', 3, [0.1, 0.1, math.pi / 2], [math.pi / 2, -1.0, 1.0], 2.0)]
    for n in (3, 6):
        hi = np.array([math.pi, math.pi, 2.5, 2.5, 2.5, 2.5][:n])
        for i in range(count):
            q0, qT = rng.uniform(-hi, hi), rng.uniform(-hi, hi)
            out.append((f'random {n}-joint #{i + 1}', n, q0.tolist(), qT.tolist(),
                        float(rng.uniform(1.5, 3.0))))
    return out


def check(model: RobotModel, result, q0, qT) -> dict:
    """An independent look at an answer: worst relative excess of each limit at its points,
    its effort recomputed (Simpson on the points), the boundary error."""
    import scipy.integrate
    tr = result.trajectory
    tau = inverse_dynamics(model, tr.q, tr.v, tr.a)
    width = model.upper - model.lower
    return dict(
        velocity_excess=float(np.max(np.abs(tr.v) / model.velocity_limit) - 1),
        effort_excess=float(np.max(np.abs(tau) / model.effort_limit) - 1),
        position_excess=float(max(np.max((model.lower - tr.q) / width),
                                  np.max((tr.q - model.upper) / width))),
        effort_recomputed=float(scipy.integrate.simpson(np.sum(tau ** 2, axis=1), x=tr.t)),
        boundary_error=float(max(np.abs(tr.q[0] - q0).max(), np.abs(tr.q[-1] - qT).max(),
                                 np.abs(tr.v[[0, -1]]).max())))


def crocoddyl_box(model: RobotModel, q0, qT, T, knots=100, maxiter=300):
    import crocoddyl
    pm = model.model.copy()
    pm.gravity.linear = model.gravity
    state = crocoddyl.StateMultibody(pm)
    actuation = crocoddyl.ActuationModelFull(state)
    nq, nv = pm.nq, pm.nv
    x0 = np.concatenate([model.to_pinocchio(np.asarray(q0)), np.zeros(nv)])
    xT = np.concatenate([model.to_pinocchio(np.asarray(qT)), np.zeros(nv)])
    dt = T / knots
    vmax = model.to_pinocchio_velocity(model.velocity_limit)
    running = crocoddyl.CostModelSum(state)
    running.addCost('effort', crocoddyl.CostModelResidual(
        state, crocoddyl.ResidualModelControl(state)), 1.0)
    bounds = crocoddyl.ActivationBounds(np.concatenate([np.full(nv, -1e9), -vmax]),
                                        np.concatenate([np.full(nv, 1e9), vmax]))
    running.addCost('velocity limits', crocoddyl.CostModelResidual(
        state, crocoddyl.ActivationModelQuadraticBarrier(bounds),
        crocoddyl.ResidualModelState(state, np.zeros(nq + nv))), 1e4)
    terminal = crocoddyl.CostModelSum(state)
    terminal.addCost('goal', crocoddyl.CostModelResidual(
        state, crocoddyl.ResidualModelState(state, xT)), 1e6)
    run = crocoddyl.IntegratedActionModelRK(
        crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, running),
        crocoddyl.RKType.four, dt)
    effort = model.to_pinocchio_velocity(model.effort_limit)
    run.u_lb, run.u_ub = -effort, effort
    term = crocoddyl.IntegratedActionModelRK(
        crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, terminal),
        crocoddyl.RKType.four, 0.0)
    problem = crocoddyl.ShootingProblem(x0, [run] * knots, term)
    solver = crocoddyl.SolverBoxFDDP(problem)
    data = pm.createData()
    u_g = np.clip(pin.computeGeneralizedGravity(pm, data, x0[:nq]), -effort, effort)
    t0 = time.perf_counter()
    solver.solve([x0] * (knots + 1), [u_g] * knots, maxiter)
    elapsed = time.perf_counter() - t0
    xs, us = np.array(solver.xs), np.array(solver.us)
    return dict(time=elapsed, cost=float(np.sum(us ** 2) * dt), iterations=solver.iter,
                velocity_excess=float(np.max(np.abs(xs[:, nq:]) / vmax) - 1),
                effort_excess=float(np.max(np.abs(us) / effort) - 1),
                goal_error=float(np.max(np.abs(xs[-1] - xT))))


def toppra_straight(model: RobotModel, q0, qT, T):
    """The straight joint path, retimed by toppra under the velocity and effort limits: its
    minimal duration, and at duration T its effort (None where toppra finds none)."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    ta.setup_logging('WARNING')
    q0, qT = np.asarray(q0, float), np.asarray(qT, float)
    path = ta.SplineInterpolator([0.0, 1.0], np.vstack([q0, qT]))

    def inv_dyn(q, v, a):
        return inverse_dynamics(model, q[None], v[None], a[None])[0]
    vlim = np.column_stack([-model.velocity_limit, model.velocity_limit])
    cons = [constraint.JointVelocityConstraint(vlim),
            constraint.JointTorqueConstraint(
                inv_dyn, np.column_stack([-model.effort_limit, model.effort_limit]),
                np.zeros(model.n))]
    out = {}
    t0 = time.perf_counter()
    fastest = algo.TOPPRA(cons, path, parametrizer='ParametrizeConstAccel').compute_trajectory()
    out['minimal_duration'] = None if fastest is None else float(fastest.duration)
    out['time_minimal'] = time.perf_counter() - t0
    sd = algo.TOPPRAsd(cons, path)
    sd.set_desired_duration(T)
    traj = sd.compute_trajectory()
    if traj is None:
        out['effort'] = None
        return out
    t = np.linspace(0.0, traj.duration, 2001)
    q, v, a = traj(t), traj(t, 1), traj(t, 2)
    tau = inverse_dynamics(model, q, v, a)
    out['duration'] = float(traj.duration)
    out['effort'] = float(np.trapezoid(np.sum(tau ** 2, axis=1), t))
    return out


def summary(row) -> str:
    """One line of the table."""
    c, tp = row.get('crocoddyl', {}), row.get('toppra', {})
    cost = row['cost'] if row.get('cost') is not None else float('nan')
    text = (f"{row['problem']:22} T={row['duration']:4.2f}  ours {row['time']:6.2f} s "
            f"cost {cost:10.2f}")
    if row.get('cost') is not None:
        text += (f"  (v {row['check_velocity_excess']:+.1e}, "
                 f"tau {row['check_effort_excess']:+.1e})")
    else:
        text += f"  {row.get('error', '')[:60]}"
    if c:
        text += (f"  | BoxFDDP {c['time']:6.2f} s cost {c['cost']:10.2f} "
                 f"v {c['velocity_excess']:+.3f} goal {c['goal_error']:.1e} "
                 f"time ratio {c['time'] / row['time']:.2f}")
    if tp:
        text += (f"  | toppra: min T {tp.get('minimal_duration')}, effort at T "
                 f"{tp.get('effort')}")
    return text


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--random', type=int, default=4, help='random requests of each size')
    p.add_argument('--json', default=None)
    p.add_argument('--no-peers', action='store_true', help='skip crocoddyl and toppra')
    args = p.parse_args(argv)
    urdf = erd_ur5()
    planners = {}
    rows = []
    for name, n, q0, qT, T in requests(args.random):
        if n not in planners:
            kw = dict(joints=ARM, locked=WRIST) if n == 3 else {}
            model = RobotModel(urdf, **kw)
            planners[n] = Planner(model, PlannerSettings(compile='sync'))
            planners[n].problem('torque').wait_compiled(optimised=True)
        planner = planners[n]
        model = planner.model
        row = dict(problem=name, joints=n, duration=T, q0=q0, qT=qT)
        t0 = time.perf_counter()
        try:
            r = planner.plan(PlanRequest(q0, qT, T))
            row.update(time=time.perf_counter() - t0, cost=r.cost, strategy=r.strategy,
                       certified=r.certified, active=len(r.active_constraints),
                       **{f'check_{k}': v for k, v in check(model, r, q0, qT).items()})
        except PlannerError as exc:
            row.update(time=time.perf_counter() - t0, cost=None, error=str(exc))
        if not args.no_peers:
            row['crocoddyl'] = crocoddyl_box(model, q0, qT, T)
            try:
                row['toppra'] = toppra_straight(model, q0, qT, T)
            except Exception as exc:  # noqa: BLE001 - the peer's failure is a row entry
                row['toppra'] = dict(error=f'{type(exc).__name__}: {exc}')
        rows.append(row)
        print(summary(row), flush=True)
    if args.json:
        with open(args.json, 'w', encoding='utf-8') as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
