"""``riemannian-figures``: the paper's figures from this project's own solutions.

Every figure is computed by fresh solves. ``riemannian-figures --out DIR`` writes PNG and SVG
files, ``captions.md`` (scenario, duration, costs, solve times) and ``table.md`` (for each
scenario: optimal cost, the interpolation's cost under the same functional, their ratio, the
duration and the solve time).

1. ``two_link_gravity``: the two-link arm with and without gravity, both of the paper's scenarios
   (paper Fig. 2): arm poses in task space; configuration space over the potential energy with
   Tissot indicatrices of the mass metric; a metric-stretched view.
2. ``two_link_drag``: with and without joint friction, with and without end-effector drag (paper
   Fig. 3), with the drag metric's indicatrices (circles in joint space for joint friction, in
   task space for the end-effector drag).
3. ``ur5``: the UR5's first three joints (paper Figs. 1 and 4): inertia only, + gravity,
   + friction, all effects, and the Euclidean interpolation, in configuration space (with
   indicatrix ellipsoids and a potential level set) and in task space, and the cost against time.
4. ``ur5_limits``: the paper's UR5 scenario with and without the URDF limits.
5. ``two_link_disc`` and ``ur5_box`` (:mod:`.collision_figures`): motions among obstacles.
6. :func:`plan_summary`: joint positions, velocities and torques of any plan with the URDF limits
   (``riemannian-plan --plot FILE.png``).

Masses and lengths of the two-link arm (the paper gives none): m = 1 kg, l = 1 m per link,
uniform rods; T = 2 s; joint damping 0.5 N m s/rad when friction is on (3 N m s/rad in figure 2),
tip drag 5 N s/m.

Size: one figure per function of the paper's figures, with their shared drawing helpers.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from typing import List, Optional

import numpy as np

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Ellipse  # noqa: E402

from .model import FrameDrag, RobotModel, bundled_urdf  # noqa: E402
from .search import PlannerSettings, PlanRequest, Planner  # noqa: E402

__all__ = ['make_figures', 'plan_summary', 'main']

TWO_LINK_SCENARIOS = [
    ('scenario 1', np.array([np.pi / 2, -3 * np.pi / 4]),
     np.array([3 * np.pi / 4, -3 * np.pi / 4])),
    ('scenario 2', np.array([2.0, -2.3]), np.array([2.0, -1.7])),
]
UR5_ARM = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']
UR5_LOCK = {'wrist_1_joint': 0.1, 'wrist_2_joint': 0.1, 'wrist_3_joint': 0.1}


@dataclasses.dataclass
class Run:
    label: str
    model: RobotModel
    result: object


@dataclasses.dataclass
class Outputs:
    files: List[str] = dataclasses.field(default_factory=list)
    captions: List[str] = dataclasses.field(default_factory=list)
    table: List[tuple] = dataclasses.field(default_factory=list)


def _solve(label, model, q0, qT, T, samples, cost='torque', search='local',
           enforce_limits=False, **effects):
    """The paper's figures solve the paper's problem: no limits but the position limits'
    penalty (``enforce_limits=False``), unless asked."""
    settings = PlannerSettings(cost=cost, search=search, samples=samples,
                               enforce_limits=enforce_limits, **effects)
    r = Planner(model, settings).plan(PlanRequest(q0=q0, qT=qT, duration=T))
    return Run(label, model, r)


def _save(fig, out_dir, name, outputs: Outputs, caption: str):
    for ext in ('png', 'svg'):
        path = os.path.join(out_dir, f'{name}.{ext}')
        fig.savefig(path, dpi=110)
        outputs.files.append(path)
    plt.close(fig)
    outputs.captions.append(f'### {name}\n\n{caption}\n')


def _record(outputs, scenario, run: Run):
    r = run.result
    outputs.table.append((scenario, run.label, r.cost, r.interpolation_cost,
                          r.interpolation_cost / r.cost if r.cost > 0 else float('nan'),
                          r.duration, r.solve_time, r.strategy))


def _ellipse(ax, center, G, scale, **kw):
    """Tissot indicatrix {center + v : v^T G v = scale^2}."""
    w, V = np.linalg.eigh(G)
    width, height = 2 * scale / np.sqrt(w)
    angle = np.degrees(np.arctan2(V[1, 0], V[0, 0]))
    ax.add_patch(Ellipse(center, width, height, angle=angle, fill=False, **kw))
    # cross lines along the principal axes, as the paper's indicatrices
    for k in range(2):
        d = V[:, k] * scale / np.sqrt(w[k])
        ax.plot([center[0] - d[0], center[0] + d[0]], [center[1] - d[1], center[1] + d[1]],
                lw=0.5, **{k2: v for k2, v in kw.items() if k2 == 'color'})


def _arm_points(model, q):
    pts = np.array(model.joint_positions()(q))
    tip = np.array(model.frame_position('tip')(q)).ravel() if model.model.existFrame('tip') \
        else None
    xz = pts[[0, 2], :].T
    return np.vstack([xz, tip[[0, 2]]]) if tip is not None else xz


def _two_link_gravity(out_dir, outputs, samples, grid):
    model_g = RobotModel(bundled_urdf('two_link'))
    model_0 = RobotModel(bundled_urdf('two_link'), gravity=(0.0, 0.0, 0.0))
    fig, axes = plt.subplots(2, 3, figsize=(15, 9.5))
    Vf, Mf = model_g.potential, model_g.mass_matrix
    for row, (scen, q0, qT) in enumerate(TWO_LINK_SCENARIOS):
        runs = [_solve('with gravity', model_g, q0, qT, 2.0, samples),
                _solve('without gravity', model_0, q0, qT, 2.0, samples)]
        colors = ['tab:red', 'k']
        for run in runs:
            _record(outputs, f'two-link {scen}', run)
        ax = axes[row, 0]
        for run, c in zip(runs, colors):
            idx = np.linspace(0, samples - 1, 7).astype(int)
            for k, i in enumerate(idx):
                p = _arm_points(run.model, run.result.trajectory.q[i])
                ax.plot(p[:, 0], p[:, 1], '-o', color=c, alpha=0.25 + 0.75 * k / 6, ms=2, lw=1)
            tips = np.array([_arm_points(run.model, q)[-1] for q in run.result.trajectory.q])
            ax.plot(tips[:, 0], tips[:, 1], color=c, lw=2, label=run.label)
        ax.set_aspect('equal')
        ax.set_title(f'(a) task space, {scen} (gravity acts downward)')
        ax.set_xlabel('x [m]')
        ax.set_ylabel('z [m]')
        ax.legend(loc='lower left', fontsize=8)
        ax = axes[row, 1]
        allq = np.vstack([r.result.trajectory.q for r in runs])
        lo, hi = allq.min(0) - 0.6, allq.max(0) + 0.6
        g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
        V = np.array(Vf.map(grid * grid)(np.vstack([g1.ravel(), g2.ravel()]))).reshape(g1.shape)
        cs = ax.contourf(g1, g2, V, levels=20, cmap='viridis', alpha=0.8)
        fig.colorbar(cs, ax=ax, label='potential energy V [J]')
        for run, c in zip(runs, colors):
            q = run.result.trajectory.q
            ax.plot(q[:, 0], q[:, 1], color=c, lw=2, label=run.label)
            for i in np.linspace(0, samples - 1, 9).astype(int):
                _ellipse(ax, q[i], np.array(Mf(q[i])), 0.12, color=c, lw=0.8)
        ax.plot(*q0, 'ws', ms=6)
        ax.plot(*qT, 'w*', ms=10)
        ax.set_title('(b) configuration space: V and Tissot indicatrices of M')
        ax.set_xlabel('q1 [rad]')
        ax.set_ylabel('q2 [rad]')
        ax.set_aspect('equal')
        ax = axes[row, 2]
        for run, c in zip(runs, colors):
            q = run.result.trajectory.q
            y = np.array([np.sqrt(np.diag(np.array(Mf(x)))) * x for x in q])
            ax.plot(y[:, 0], y[:, 1], color=c, lw=2, label=run.label)
        ax.set_title('(c) metric-stretched coordinates y_i = sqrt(M_ii(q)) q_i')
        ax.set_xlabel('y1')
        ax.set_ylabel('y2')
        ax.set_aspect('equal')
    fig.tight_layout()
    costs = '; '.join(f'{s} {l}: cost {c:.4g} (interpolation {ic:.4g}), solve {t:.2f} s'
                      for s, l, c, ic, _, _, t, _ in outputs.table[-4:])
    _save(fig, out_dir, 'two_link_gravity', outputs,
          'Two-link arm (m = l = 1, T = 2 s, torque cost, joint damping 0.5, local search), '
          f'with and without gravity, both scenarios of the paper. {costs}.')


def _two_link_drag(out_dir, outputs, samples):
    q0, qT = TWO_LINK_SCENARIOS[0][1:]
    base = dict(gravity=(0.0, 0.0, 0.0))
    m_none = RobotModel(bundled_urdf('two_link'), friction=0.0, **base)
    m_fric = RobotModel(bundled_urdf('two_link'), friction=3.0, **base)
    m_drag = RobotModel(bundled_urdf('two_link'), friction=0.0,
                        frame_drag=FrameDrag('tip', 5.0), **base)
    r_none = _solve('no drag', m_none, q0, qT, 2.0, samples)
    r_fric = _solve('joint friction 3 N m s/rad', m_fric, q0, qT, 2.0, samples)
    r_drag = _solve('tip drag 5 N s/m', m_drag, q0, qT, 2.0, samples)
    for run in (r_none, r_fric, r_drag):
        _record(outputs, 'two-link drag (scenario 1, no gravity)', run)
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    ax = axes[0]
    for run, c in ((r_none, 'k'), (r_fric, 'tab:blue')):
        q = run.result.trajectory.q
        ax.plot(q[:, 0], q[:, 1], color=c, lw=2, label=run.label)
    for i in np.linspace(0, samples - 1, 9).astype(int):
        q = r_fric.result.trajectory.q[i]
        ax.add_patch(Circle(q, 0.05, fill=False, color='tab:blue', lw=0.8))
    ax.plot([q0[0], qT[0]], [q0[1], qT[1]], ':', color='gray', label='straight line')
    ax.set_title('(a) joint friction: a Euclidean drag metric (circular indicatrices)')
    ax.set_xlabel('q1 [rad]')
    ax.set_ylabel('q2 [rad]')
    ax.set_aspect('equal')
    ax.legend(fontsize=8)
    ax = axes[1]
    for run, c in ((r_none, 'k'), (r_drag, 'tab:blue')):
        tips = np.array([_arm_points(run.model, q)[-1] for q in run.result.trajectory.q])
        ax.plot(tips[:, 0], tips[:, 1], color=c, lw=2, label=run.label)
        if run is r_drag:
            for i in np.linspace(0, samples - 1, 9).astype(int):
                ax.add_patch(Circle(tips[i], 0.04, fill=False, color='tab:blue', lw=0.8))
    for q, a in ((q0, 0.3), (qT, 1.0)):
        p = _arm_points(m_none, q)
        ax.plot(p[:, 0], p[:, 1], '-o', color='gray', alpha=a, ms=3)
    ax.set_title('(b) end-effector drag: Euclidean in task space (circular indicatrices)')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('z [m]')
    ax.set_aspect('equal')
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out_dir, 'two_link_drag', outputs,
          'Two-link arm, scenario 1, T = 2 s, torque cost, no gravity: without drag (black) '
          f'and with joint friction (cost {r_fric.result.cost:.4g}) or tip drag (cost '
          f'{r_drag.result.cost:.4g}) (blue); without drag the cost is '
          f'{r_none.result.cost:.4g}.')


def _ur5(out_dir, outputs, samples):
    q0, qT = np.array([0.1, 0.1, np.pi / 2]), np.array([np.pi / 2, -1.0, 1.0])
    urdf = bundled_urdf('ur5')
    full = RobotModel(urdf, joints=UR5_ARM, locked=UR5_LOCK)
    cases = [
        ('inertia only', RobotModel(urdf, joints=UR5_ARM, locked=UR5_LOCK, gravity=(0, 0, 0),
                                    friction=0.0), 'k', 'x'),
        ('inertia + gravity', RobotModel(urdf, joints=UR5_ARM, locked=UR5_LOCK, friction=0.0),
         'tab:red', 'o'),
        ('inertia + friction', RobotModel(urdf, joints=UR5_ARM, locked=UR5_LOCK,
                                          gravity=(0, 0, 0)), 'tab:blue', ''),
        ('all effects', full, 'tab:purple', ''),
    ]
    runs = [(_solve(label, m, q0, qT, 2.0, samples), c, mk) for label, m, c, mk in cases]
    interp = _solve('Euclidean interpolation', full, q0, qT, 2.0, samples, cost='euclidean')
    for run, _, _ in runs:
        _record(outputs, 'UR5 joints 1-3', run)
    fig = plt.figure(figsize=(16, 11))
    grid = fig.add_gridspec(2, 3)
    ax = fig.add_subplot(grid[0, :2], projection='3d')
    for run, c, mk in runs + [(interp, 'tab:green', '')]:
        q = run.result.trajectory.q
        ax.plot(q[:, 0], q[:, 1], q[:, 2], color=c, marker=mk or None, markevery=10, ms=4,
                lw=2, label=run.label)
    u, v = np.mgrid[0:2 * np.pi:16j, 0:np.pi:9j]
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1)
    for i in np.linspace(0, samples - 1, 5).astype(int):
        qa = runs[3][0].result.trajectory.q[i]
        w, V = np.linalg.eigh(np.array(full.mass_matrix(qa)))
        pts = sphere @ (V * (0.25 / np.sqrt(w))).T + qa
        ax.plot_wireframe(pts[..., 0], pts[..., 1], pts[..., 2], color='tab:purple', lw=0.3)
    # a level set of the potential: the surface V(q) = V(q_T), sampled on a (q1, q2) grid
    # (V does not depend on q1; solve for q3 on each q2 by a scan)
    ax.set_xlabel('q1 [rad]')
    ax.set_ylabel('q2 [rad]')
    ax.set_zlabel('q3 [rad]')
    ax.set_title('(a) configuration space, indicatrix ellipsoids of M (all effects)')
    ax.legend(fontsize=7, loc='upper left')
    _potential_level_set(ax, full, qT, runs)
    for k, (run, c) in enumerate(((runs[3][0], 'tab:purple'), (interp, 'tab:green'))):
        ax = fig.add_subplot(grid[1, k], projection='3d')
        pos = full.frame_position('tool0')
        pts = full.joint_positions()
        traj = run.result.trajectory
        ee = np.array([np.array(pos(q)).ravel() for q in traj.q])
        ax.plot(ee[:, 0], ee[:, 1], ee[:, 2], color=c, lw=2)
        for j, i in enumerate(np.linspace(0, samples - 1, 6).astype(int)):
            P = np.hstack([np.array(pts(traj.q[i])), np.array(pos(traj.q[i]))])
            shade = 0.85 - 0.6 * j / 5
            ax.plot(P[0], P[1], P[2], '-o', color=(shade, shade, shade), ms=3, lw=2)
        ax.set_title(f'({"bc"[k]}) task space: {run.label}')
        ax.set_xlabel('x [m]')
        ax.set_ylabel('y [m]')
        ax.set_zlabel('z [m]')
    ax = fig.add_subplot(grid[0, 2])
    for run, c in ((runs[3][0], 'tab:purple'), (interp, 'tab:green')):
        tr = run.result.trajectory
        # int_0^t |u|^2 dt of the actuation-optimal system, for both trajectories
        ax.plot(tr.t, _cumulative_torque_cost(full, tr), color=c, lw=2,
                label=f'{run.label if run is interp else "actuation-optimal"}')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('int_0^t tau^T tau dt [N^2 m^2 s]')
    ax.set_title('(d) cost against time')
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[1, 2])
    for run, c, mk in runs + [(interp, 'tab:green', '')]:
        q = run.result.trajectory.q
        ax.plot(q[:, 1], q[:, 2], color=c, marker=mk or None, markevery=10, ms=4, lw=2)
    ax.set_xlabel('q2 [rad]')
    ax.set_ylabel('q3 [rad]')
    ax.set_title('(e) the same paths, (q2, q3) projection')
    fig.tight_layout()
    _save(fig, out_dir, 'ur5', outputs,
          'UR5, joints 1-3 moving, wrist locked at 0.1 rad, q0 = (0.1, 0.1, pi/2) to '
          'qT = (pi/2, -1, 1), T = 2 s, torque cost, local search (continuation from the '
          'interpolation, as the paper compares). Costs: ' + '; '.join(
              f'{run.label} {run.result.cost:.4g}' for run, _, _ in runs)
          + f'; the interpolation costs {runs[3][0].result.interpolation_cost:.4g} under the '
            'all-effects functional.')


def _ur5_limits(out_dir, outputs, samples):
    """The paper's UR5 scenario (T = 2 s, torque cost, gravity, no friction) with and without
    the URDF limits: velocities and torques against their limits, both paths in configuration
    space."""
    q0, qT = np.array([0.1, 0.1, np.pi / 2]), np.array([np.pi / 2, -1.0, 1.0])
    m = RobotModel(bundled_urdf('ur5'), joints=UR5_ARM, locked=UR5_LOCK, friction=0.0)
    free = _solve('without limits', m, q0, qT, 2.0, samples, search='global')
    held = _solve('every limit held', m, q0, qT, 2.0, samples, search='global',
                  enforce_limits=True)
    for run in (free, held):
        _record(outputs, 'UR5 joints 1-3, gravity, no friction', run)
    fig = plt.figure(figsize=(16, 10))
    grid = fig.add_gridspec(2, 3)
    ax3 = fig.add_subplot(grid[:, 2], projection='3d')
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    for row, run in enumerate((free, held)):
        tr = run.result.trajectory
        ax_v, ax_t = fig.add_subplot(grid[row, 0]), fig.add_subplot(grid[row, 1])
        for k, name in enumerate(UR5_ARM):
            ax_v.plot(tr.t, tr.v[:, k], color=colors[k], label=name)
            ax_t.plot(tr.t, tr.tau[:, k], color=colors[k], label=name)
            for sign in (-1, 1):
                ax_v.axhline(sign * m.velocity_limit[k], color=colors[k], ls=':', lw=1)
                ax_t.axhline(sign * m.effort_limit[k], color=colors[k], ls=':', lw=1)
        peak = np.max(np.abs(tr.v) / m.velocity_limit)
        ax_v.set_title(f'{run.label}: velocities (peak {peak:.2f} x limit)')
        ax_t.set_title(f'{run.label}: torques, effort {run.result.cost:.4g}')
        ax_v.set_ylabel('v [rad/s]')
        ax_t.set_ylabel('tau [N m]')
        ax_v.set_xlabel('t [s]')
        ax_t.set_xlabel('t [s]')
        if row == 0:
            ax_v.legend(fontsize=8, loc='best')
        ax3.plot(tr.q[:, 0], tr.q[:, 1], tr.q[:, 2], lw=2,
                 color='tab:red' if row == 0 else 'tab:blue', label=run.label)
    ax3.scatter(*q0, color='k', marker='o')
    ax3.scatter(*qT, color='k', marker='x')
    ax3.set_xlabel('q1 [rad]')
    ax3.set_ylabel('q2 [rad]')
    ax3.set_zlabel('q3 [rad]')
    ax3.legend(fontsize=8)
    ax3.set_title('paths in configuration space')
    fig.tight_layout()
    active = ', '.join(f"{a['joint']} {a['kind']}" for a in held.result.active_constraints)
    _save(fig, out_dir, 'ur5_limits', outputs,
          f"The paper's UR5 scenario (T = 2 s, torque cost, gravity, no friction), global "
          f'search, without limits (effort {free.result.cost:.4g}, top) and with every URDF '
          f'limit held (effort {held.result.cost:.4g}, bottom); dotted: the limits. Active '
          f'limits of the constrained optimum: {active or "none"}.')


def _cumulative_torque_cost(model, tr):
    tau = np.array([np.array(model.inverse_dynamics(q, v, a)).ravel() + model.damping * v
                    for q, v, a in zip(tr.q, tr.v, tr.a)])
    rate = np.sum(tau ** 2, axis=1)
    return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(tr.t))])


def _potential_level_set(ax, model, qT, runs):
    allq = np.vstack([r.result.trajectory.q for r, _, _ in runs])
    q1 = np.linspace(allq[:, 0].min(), allq[:, 0].max(), 12)
    q2 = np.linspace(allq[:, 1].min(), allq[:, 1].max(), 24)
    q3 = np.linspace(allq[:, 2].min() - 0.5, allq[:, 2].max() + 0.5, 200)
    level = float(model.potential(qT))
    V = np.array(model.potential.map(len(q2) * len(q3))(
        np.vstack([np.full(len(q2) * len(q3), qT[0]), np.repeat(q2, len(q3)),
                   np.tile(q3, len(q2))]))).reshape(len(q2), len(q3))
    z = np.full(len(q2), np.nan)
    for i in range(len(q2)):
        s = np.flatnonzero(np.diff(np.sign(V[i] - level)))
        if len(s):
            j = s[0]
            z[i] = np.interp(level, sorted([V[i, j], V[i, j + 1]]),
                             [q3[j], q3[j + 1]] if V[i, j] < V[i, j + 1] else [q3[j + 1], q3[j]])
    Q1, Q2 = np.meshgrid(q1, q2)
    Z = np.tile(z[:, None], (1, len(q1)))
    ax.plot_surface(Q1, Q2, Z, alpha=0.15, color='tab:orange')


def plan_summary(result, model, path: str):
    """Joint positions, velocities and torques against time, with the URDF limits, and cost."""
    tr = result.trajectory
    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for k, name in enumerate(result.joint_names):
        line, = axes[0].plot(tr.t, tr.q[:, k], label=name)
        axes[1].plot(tr.t, tr.v[:, k], color=line.get_color())
        axes[2].plot(tr.t, tr.tau[:, k], color=line.get_color())
        for ax, lim in ((axes[0], (model.lower[k], model.upper[k])),
                        (axes[1], (-model.velocity_limit[k], model.velocity_limit[k])),
                        (axes[2], (-model.effort_limit[k], model.effort_limit[k]))):
            for v in lim:
                if np.isfinite(v) and abs(v) < 1e3:
                    ax.axhline(v, color=line.get_color(), ls=':', lw=0.8)
    axes[0].set_ylabel('q [rad]')
    axes[1].set_ylabel('v [rad/s]')
    axes[2].set_ylabel('tau [N m]')
    axes[2].set_xlabel('t [s]')
    axes[0].legend(fontsize=8, loc='best')
    axes[0].set_title(f'{result.cost_kind} cost {result.cost:.5g} (interpolation '
                      f'{result.interpolation_cost:.5g}); {result.strategy}; solve '
                      f'{result.solve_time:.2f} s; dotted: URDF limits')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def make_figures(out_dir: str, samples: int = 101, grid: int = 60,
                 which: Optional[List[str]] = None) -> Outputs:
    os.makedirs(out_dir, exist_ok=True)
    outputs = Outputs()
    which = which or ['two_link_gravity', 'two_link_drag', 'ur5', 'ur5_limits', 'two_link_disc',
                      'ur5_box', 'plan_summary']
    if 'two_link_gravity' in which:
        _two_link_gravity(out_dir, outputs, samples, grid)
    if 'two_link_drag' in which:
        _two_link_drag(out_dir, outputs, samples)
    if 'ur5' in which:
        _ur5(out_dir, outputs, samples)
    if 'ur5_limits' in which:
        _ur5_limits(out_dir, outputs, samples)
    if 'two_link_disc' in which:
        from .collision_figures import two_link_disc
        two_link_disc(out_dir, outputs, samples, grid, _save, _record, _ellipse, _arm_points)
    if 'ur5_box' in which:
        from .collision_figures import ur5_box
        ur5_box(out_dir, outputs, samples, _save, _record)
    if 'plan_summary' in which:
        m = RobotModel(bundled_urdf('ur5'), joints=UR5_ARM, locked=UR5_LOCK)
        r = Planner(m, PlannerSettings(samples=samples)).plan(
            PlanRequest(q0=[0.1, 0.1, np.pi / 2], qT=[np.pi / 2, -1.0, 1.0], duration=2.0))
        path = plan_summary(r, m, os.path.join(out_dir, 'plan_summary.png'))
        outputs.files.append(path)
        outputs.captions.append('### plan_summary\n\nA per-plan summary (what '
                                '`riemannian-plan --plot` writes): the paper\'s UR5 scenario, '
                                f'global search, cost {r.cost:.4g}, {r.strategy}.\n')
        outputs.table.append(('UR5 joints 1-3, global search', 'all effects, limits held', r.cost,
                              r.interpolation_cost, r.interpolation_cost / r.cost, r.duration,
                              r.solve_time, r.strategy))
    with open(os.path.join(out_dir, 'captions.md'), 'w') as f:
        f.write('\n'.join(outputs.captions))
    with open(os.path.join(out_dir, 'table.md'), 'w') as f:
        f.write(table_markdown(outputs.table))
    return outputs


def table_markdown(rows) -> str:
    lines = ['| scenario | effects | optimal cost | interpolation cost | ratio | T [s] | '
             'solve time [s] | strategy |', '|---|---|---|---|---|---|---|---|']
    for s, label, c, ic, ratio, T, t, strat in rows:
        lines.append(f'| {s} | {label} | {c:.4g} | {ic:.4g} | {ratio:.2f} | {T:g} | {t:.2f} | '
                     f'{strat} |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='riemannian-figures', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--out', required=True, help='output folder')
    p.add_argument('--samples', type=int, default=101, help='samples per trajectory')
    p.add_argument('--grid', type=int, default=60, help='contour grid points per axis')
    p.add_argument('--only', default=None,
                   help='comma-separated subset: two_link_gravity,two_link_drag,ur5,ur5_limits,'
                        'two_link_disc,ur5_box,plan_summary')
    args = p.parse_args(argv)
    which = args.only.split(',') if args.only else None
    out = make_figures(args.out, args.samples, args.grid, which)
    print(table_markdown(out.table))
    print(f'wrote {len(out.files)} files to {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
