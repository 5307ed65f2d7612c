"""The collision figures of ``riemannian-figures`` (issue #16): the optimal motions among
obstacles against the same motions without them.

1. ``two_link_disc``: the paper's two-link arm (links with 5 cm collision cylinders) around a
   disc in its plane, placed on the unconstrained optimum's path: task space, and the
   configuration space with the configuration-space obstacle (where coal finds the arm within
   the margin of the disc) over the potential energy, with the mass metric's indicatrices.
2. ``ur5_box``: the bundled UR5 (joints 1-3, its collision cylinders and SRDF) on a table,
   reaching over a box that its unconstrained optimum goes through, in task space.
"""
from __future__ import annotations

import numpy as np
import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from .clearance import Clearance  # noqa: E402
from .collision import Obstacle, Scene, robot_geometry  # noqa: E402
from .limits import limits_of  # noqa: E402
from .model import RobotModel, bundled_urdf, default_srdf  # noqa: E402
from .search import Planner, PlannerSettings, PlanRequest  # noqa: E402

__all__ = ['two_link_with_collisions', 'two_link_disc', 'ur5_box']

MARGIN = 0.01
RADIUS = 0.08   # the disc's [m]


def two_link_with_collisions() -> str:
    """The bundled two-link arm's URDF with a cylinder of radius 5 cm around each link."""
    text = open(bundled_urdf('two_link')).read()
    for link in ('link1', 'link2'):
        text = text.replace(f'<link name="{link}">', f'''<link name="{link}">
    <collision>
      <origin xyz="0.5 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="1.0"/></geometry>
    </collision>''')
    return text


#: the figures' plans are offline: a time limit of their own (among obstacles a 3-joint UR5 plan
#: took up to 30 s, the default limit, on a slow 2-core machine)
TIME_LIMIT = 120.0


def _planners(model, scene, samples, search):
    settings = PlannerSettings(samples=samples, search=search, time_limit=TIME_LIMIT)
    geometry = robot_geometry(model, default_srdf(model.urdf_text))
    held = Planner(model, settings, limits_of(model).with_clearance(
        Clearance(geometry, scene, MARGIN)))
    free = Planner(model, settings, limits_of(model))
    return geometry, held, free


def two_link_disc(out_dir, outputs, samples, grid, save, record, ellipse, arm_points):
    from .figures import Run, TWO_LINK_SCENARIOS
    model = RobotModel(two_link_with_collisions())
    _, q0, qT = TWO_LINK_SCENARIOS[0]
    T = 2.0
    free_only = Planner(model, PlannerSettings(samples=samples, search='global'))
    free = free_only.plan(PlanRequest(q0, qT, T))
    # the disc on the tip's path (half way, or the nearest point clear of the start and goal)
    q = free.trajectory.q
    geometry = robot_geometry(model)
    for frac in np.concatenate([np.linspace(0.5, 0.9, 9), np.linspace(0.45, 0.1, 8)]):
        tip = arm_points(model, q[int(frac * (len(q) - 1))])[-1]
        disc = Obstacle.from_dict(dict(id='disc', type='cylinder', dimensions=[RADIUS, 0.4],
                                       position=[tip[0], 0.0, tip[1]],
                                       orientation=[np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)]))
        scene = Scene([disc])
        if all(geometry.checker(scene, 3 * MARGIN).violation(x) is None for x in (q0, qT)):
            break
    geometry, held_planner, _ = _planners(model, scene, samples, 'global')
    held = held_planner.plan(PlanRequest(q0, qT, T))
    runs = [Run('around the disc', model, held), Run('without the disc', model, free)]
    for run in runs:
        record(outputs, 'two-link scenario 1, disc on the path', run)
    checker = geometry.checker(scene, MARGIN)
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    ax = axes[0]
    for run, c in zip(runs, ('tab:blue', 'tab:red')):
        for k, i in enumerate(np.linspace(0, len(run.result.trajectory.q) - 1, 7).astype(int)):
            p = arm_points(model, run.result.trajectory.q[i])
            ax.plot(p[:, 0], p[:, 1], '-o', color=c, alpha=0.25 + 0.75 * k / 6, ms=2, lw=1)
        tips = np.array([arm_points(model, q)[-1] for q in run.result.trajectory.q])
        ax.plot(tips[:, 0], tips[:, 1], color=c, lw=2,
                label=f'{run.label}: cost {run.result.cost:.4g}')
    ax.add_patch(Circle((tip[0], tip[1]), RADIUS, color='0.3', alpha=0.7))
    ax.add_patch(Circle((tip[0], tip[1]), RADIUS + 0.05 + MARGIN, fill=False, ls=':',
                        color='0.3'))
    ax.set_aspect('equal')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('z [m]')
    ax.set_title('(a) task space: the disc (dotted: link radius + margin)')
    ax.legend(loc='lower left', fontsize=8)
    ax = axes[1]
    allq = np.vstack([r.result.trajectory.q for r in runs])
    lo, hi = allq.min(0) - 0.5, allq.max(0) + 0.5
    g1, g2 = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
    V = np.array(model.potential.map(grid * grid)(np.vstack([g1.ravel(), g2.ravel()]))
                 ).reshape(g1.shape)
    cs = ax.contourf(g1, g2, V, levels=20, cmap='viridis', alpha=0.8)
    fig.colorbar(cs, ax=ax, label='potential energy V [J]')
    blocked = np.array([checker.violation(np.array([a, b])) is not None
                        for a, b in zip(g1.ravel(), g2.ravel())]).reshape(g1.shape)
    ax.contourf(g1, g2, blocked.astype(float), levels=[0.5, 1.5], colors=['k'], alpha=0.55)
    ax.contour(g1, g2, blocked.astype(float), levels=[0.5], colors=['w'], linewidths=1)
    for run, c in zip(runs, ('tab:blue', 'tab:red')):
        q = run.result.trajectory.q
        ax.plot(q[:, 0], q[:, 1], color=c, lw=2, label=run.label)
        for i in np.linspace(0, len(q) - 1, 9).astype(int):
            ellipse(ax, q[i], np.array(model.mass_matrix(q[i])), 0.12, color=c, lw=0.8)
    ax.plot(*q0, 'ws', ms=6)
    ax.plot(*qT, 'w*', ms=10)
    ax.set_xlabel('q1 [rad]')
    ax.set_ylabel('q2 [rad]')
    ax.set_aspect('equal')
    ax.set_title('(b) configuration space: the disc\'s obstacle (black) over V, indicatrices')
    fig.tight_layout()
    save(fig, out_dir, 'two_link_disc', outputs,
         f'Two-link arm (m = l = 1, T = 2 s, torque cost, joint damping 0.5, every limit held, '
         f'collision cylinders of radius 5 cm, margin {MARGIN * 1e3:.0f} mm), scenario 1, '
         f'global search: a disc of radius {RADIUS * 100:.0f} cm on the unconstrained optimum\'s '
         f'path. '
         f'Without the disc: cost {free.cost:.4g}; around it: {held.cost:.4g} '
         f'({held.strategy}).')


def _box_edges(center, size):
    c, h = np.asarray(center), np.asarray(size) / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    pts = c + corners * h
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8)
             if np.sum(corners[i] != corners[j]) == 1]
    return pts, edges


def ur5_box(out_dir, outputs, samples, save, record):
    from .figures import Run, UR5_ARM, UR5_LOCK
    model = RobotModel(bundled_urdf('ur5'), joints=UR5_ARM, locked=UR5_LOCK)
    q0, qT, T = np.array([0.7, -1.0, 1.6]), np.array([-0.7, -1.0, 1.6]), 2.0
    table = Obstacle.from_dict(dict(id='table', type='box', dimensions=[2.0, 2.0, 0.1],
                                    position=[0.0, 0.0, -0.08]))
    box_center, box_size = [0.45, 0.0, 0.1], [0.2, 0.2, 0.3]
    box = Obstacle.from_dict(dict(id='box', type='box', dimensions=box_size,
                                  position=box_center))
    geometry, held_planner, _ = _planners(model, Scene([table, box]), samples, 'global')
    _, table_planner, _ = _planners(model, Scene([table]), samples, 'global')
    held = held_planner.plan(PlanRequest(q0, qT, T))
    table_only = table_planner.plan(PlanRequest(q0, qT, T))
    runs = [Run('with the box', model, held), Run('table only', model, table_only)]
    to_box = geometry.checker(Scene([box]), 0.0)
    near = [min(to_box.closest(x).distance for x in r.trajectory.q) for r in (held, table_only)]
    for run in runs:
        record(outputs, 'UR5 joints 1-3 on a table, box in the way', run)
    ee = model.frame_position('tool0')
    fig = plt.figure(figsize=(12, 7))
    ax = fig.add_subplot(1, 1, 1, projection='3d')
    for run, c in zip(runs, ('tab:blue', 'tab:red')):
        q = run.result.trajectory.q
        path = np.array(ee.map(len(q))(q.T)).T
        ax.plot(path[:, 0], path[:, 1], path[:, 2], color=c, lw=2.5,
                label=f'{run.label}: cost {run.result.cost:.4g}')
        for k, i in enumerate(np.linspace(0, len(q) - 1, 5).astype(int)):
            pts = np.array(model.joint_positions()(q[i])).T
            pts = np.vstack([pts, np.array(ee(q[i])).ravel()])
            ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], '-o', color=c, ms=2, lw=1,
                    alpha=0.25 + 0.6 * k / 4)
    pts, edges = _box_edges(box_center, box_size)
    for i, j in edges:
        ax.plot(*zip(pts[i], pts[j]), color='0.2', lw=1.5)
    xx, yy = np.meshgrid(np.linspace(-0.6, 0.9, 2), np.linspace(-0.8, 0.8, 2))
    ax.plot_surface(xx, yy, np.zeros_like(xx) - 0.03, color='tan', alpha=0.3)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_zlabel('z [m]')
    ax.set_box_aspect((1.5, 1.6, 0.9))
    ax.legend(fontsize=9, loc='upper left')
    ax.set_title('UR5 on a table: end-effector paths and arm poses')
    fig.tight_layout()
    save(fig, out_dir, 'ur5_box', outputs,
         'The bundled UR5 (joints 1-3, wrists locked at 0.1 rad, its collision cylinders and '
         f'SRDF, margin {MARGIN * 1e3:.0f} mm), T = 2 s, torque cost, every limit held, global '
         f'search, on a table (its top 3 cm below the base). Table only: cost '
         f'{table_only.cost:.4g}, closest approach to where the box stands '
         f'{near[1] * 1e3:.1f} mm (negative: through it); with the box (20 x 20 x 30 cm): '
         f'{held.cost:.4g}, closest approach {near[0] * 1e3:.1f} mm ({held.strategy}; solve '
         f'times {held.solve_time:.1f} and {table_only.solve_time:.1f} s).')
