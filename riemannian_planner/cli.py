"""``riemannian-plan``: plan one optimal trajectory from the command line (no ROS needed)."""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
from typing import Optional, Sequence


from .console import PlanProgress, add_quiet, example_epilog, floats as _floats, parse_args
from .exceptions import PlannerError
from .model import FrameDrag, RobotModel, bundled_urdf
from .pmp import COSTS
from .limits import load_joint_limits
from .search import SEARCH_MODES, PlannerSettings, Planner
from .search.request import solve

#: the planner's defaults (the command line's and the node's derive from them)
DEFAULTS = PlannerSettings(compile='off')

__all__ = ['main', 'build_parser', 'plan_from_args', 'add_robot_arguments',
           'settings_from_args', 'model_from_options']

EXAMPLES = example_epilog(
    'riemannian-plan --urdf two_link --start 1.5708,-2.3562 --goal 2.3562,-2.3562 --duration 2',
    'riemannian-plan --joints shoulder_pan_joint,shoulder_lift_joint,elbow_joint \\\n'
    '      --lock wrist_1_joint=0.1,wrist_2_joint=0.1,wrist_3_joint=0.1 \\\n'
    '      --start -0.5,-1.2,1.5708 --goal 1.5708,-1,1 --duration 2 --output plan.json',
    'riemannian-plan --urdf ur5 --start 0,0,0,0,0,0 --goal 1,-1,1,0,0,0 --duration 0  '
    '# shortest feasible')


def _assignments(text: str):
    """'a=1,b=2' -> {'a': '1', 'b': '2'}."""
    out = {}
    for item in text.split(','):
        if not item.strip():
            continue
        if '=' not in item:
            raise argparse.ArgumentTypeError(f'expected name=value pairs, got {item!r}')
        k, v = item.split('=', 1)
        out[k.strip()] = v.strip()
    return out


def add_robot_arguments(p: argparse.ArgumentParser):
    """The options that make the robot model and its effects (shared by riemannian-plan and
    riemannian-warm-cache: the same options give the same model, so the same compiled code)."""
    p.add_argument('--urdf', default=None,
                   help='URDF file (default: the bundled UR5; "two_link" or "ur5" name a '
                        'bundled robot)')
    p.add_argument('--joints', default=None,
                   help='planning joints, comma-separated (default: every movable joint)')
    p.add_argument('--lock', type=_assignments, default={},
                   help='positions of the joints not planned, j=val,.. [rad] (default 0)')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--gravity', type=_floats, default=None,
                   help='gravity vector gx,gy,gz [m/s^2] (default 0,0,-9.81)')
    g.add_argument('--no-gravity', action='store_true', help='plan without gravity')
    p.add_argument('--friction', default=None,
                   help='joint viscous friction [N m s/rad]: one number for every joint, or '
                        'j=d,.. per joint (default: the URDF <dynamics damping>)')
    p.add_argument('--no-friction', action='store_true', help='plan without joint friction')
    p.add_argument('--frame-drag', default=None,
                   help='drag at a frame, FRAME=c_lin[,c_ang] (c_lin [N s/m], c_ang '
                        '[N m s/rad])')
    p.add_argument('--limits', type=_assignments, default={},
                   help='narrow the URDF position limits, j=lo:hi,.. [rad]')


def settings_from_args(args, **overrides) -> PlannerSettings:
    """The planner settings the robot options imply (effects switched on or off)."""
    return PlannerSettings(gravity=not args.no_gravity, joint_friction=not args.no_friction,
                           frame_drag=args.frame_drag is not None, **overrides)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='riemannian-plan',
        description='Plan an optimal trajectory (Pontryagin optimal spline equation, solved by '
                    'multiple shooting) for a robot arm described by a URDF. Angles in rad, '
                    'prismatic positions in m, times in s. A summary goes to stdout; '
                    '--output writes the whole result as JSON.',
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_robot_arguments(p)
    p.add_argument('--start', type=_floats, required=True,
                   help='start positions q0 [rad], comma-separated, in --joints order')
    p.add_argument('--goal', type=_floats, required=True,
                   help='goal positions qT [rad], comma-separated')
    p.add_argument('--duration', type=float, required=True,
                   help='duration T [s]; 0: the shortest duration at which every limit holds '
                        '(to --duration-tolerance)')
    p.add_argument('--duration-tolerance', type=float, default=0.05,
                   help='relative tolerance of the shortest feasible duration (duration 0)')
    p.add_argument('--duration-scale', type=float, default=1.0,
                   help='stretch the shortest feasible duration by this factor (>= 1; as '
                        'MoveIt users scale velocities)')
    p.add_argument('--no-enforce-limits', action='store_true',
                   help='the unconstrained optimum (position limits by a penalty only), for '
                        'research: by default every position, velocity, effort and '
                        'acceleration limit holds at every instant')
    p.add_argument('--interpolation-tolerance', type=float,
                   default=DEFAULTS.interpolation_tolerance,
                   help='returned samples are chosen so that their quintic interpolation (as '
                        'joint_trajectory_controller makes it) stays within this of the plan '
                        '[rad or m]')
    p.add_argument('--joint-limits', default='',
                   help="MoveIt joint_limits.yaml that narrows the URDF's limits (and adds "
                        'acceleration limits)')
    p.add_argument('--start-vel', type=_floats, default=None,
                   help='start velocities v0 [rad/s] (default 0)')
    p.add_argument('--goal-vel', type=_floats, default=None,
                   help='goal velocities vT [rad/s] (default 0)')
    p.add_argument('--cost', choices=COSTS, default=DEFAULTS.cost,
                   help='cost functional: torque (int tau^T C tau dt [N^2 m^2 s]), '
                        'acceleration (int |u|_M^2 dt) or euclidean (int |q\'\'|^2 dt, the '
                        'cubic interpolation)')
    p.add_argument('--search', choices=SEARCH_MODES, default=DEFAULTS.search,
                   help='global: lowest-cost solution over several homotopy classes; local: '
                        'continuation from the Euclidean interpolation; exhaustive: keeps '
                        'exploring new initial paths until --time-budget, and answers with '
                        'the best solution found (Ctrl-C stops it early with that answer)')
    p.add_argument('--time-budget', type=float, default=None,
                   help=f'an exhaustive search\'s budget [s] (default '
                        f'{DEFAULTS.time_budget:g})')
    p.add_argument('--samples', type=int, default=DEFAULTS.samples,
                   help='number of output samples')
    p.add_argument('--exact-angles', action='store_true',
                   help='continuous joints go to the goal angle as given (default: the short '
                        'way round, the goal taken modulo 2 pi)')
    p.add_argument('--time-limit', type=float, default=DEFAULTS.time_limit,
                   help='solver time limit [s]')
    p.add_argument('--output', default=None,
                   help='write the result as JSON to this file ("-": to stdout, and the '
                        'summary to stderr)')
    p.add_argument('--plot', default=None, help='write a summary figure (PNG) to this file')
    add_quiet(p)
    return p


def _model_from_args(args) -> RobotModel:
    friction = args.friction
    if friction is not None:
        friction = {k: float(v) for k, v in _assignments(friction).items()} if '=' in friction \
            else float(friction)
    drag = None
    if args.frame_drag:
        frame, _, coeffs = args.frame_drag.partition('=')
        drag = [frame, *_floats(coeffs)]
    limits = {}
    for name, rng in args.limits.items():
        lo, sep, hi = rng.partition(':')
        if not sep:
            raise PlannerError(f'--limits {name}={rng}: expected lo:hi')
        limits[name] = (float(lo), float(hi))
    gravity = (0.0, 0.0, 0.0) if args.no_gravity else args.gravity
    return model_from_options(args.urdf, args.joints, {k: float(v) for k, v in
                                                       args.lock.items()},
                              gravity, friction, drag, limits)


def model_from_options(urdf: Optional[str] = None, joints=None, locked=None, gravity=None,
                       friction=None, frame_drag=None, limits=None) -> RobotModel:
    """The robot model of ``riemannian-plan``'s robot options, as values (``riemannian-batch``'s
    requests give them so).

    Args:
        urdf: a URDF file, URDF text, or a bundled robot's name ('two_link', 'ur5'); default
            the bundled UR5.
        joints: planning joints, a list or comma-separated names (default: every movable one).
        locked: positions of the joints not planned ``{name: value}`` [rad or m].
        gravity: (gx, gy, gz) [m/s^2] (default (0, 0, -9.81)); (0, 0, 0) plans without it.
        friction: joint viscous friction, one number or ``{joint: d}`` [N m s/rad] (default:
            the URDF's ``<dynamics damping>``).
        frame_drag: ``[frame, c_lin]`` or ``[frame, c_lin, c_ang]`` ([N s/m], [N m s/rad]).
        limits: ``{joint: (lo, hi)}`` narrowing the URDF position limits [rad or m].
    """
    urdf = urdf or bundled_urdf('ur5')
    if urdf in ('ur5', 'two_link'):
        urdf = bundled_urdf(urdf)
    if isinstance(joints, str):
        joints = [j.strip() for j in joints.split(',') if j.strip()]
    gravity = tuple(gravity) if gravity is not None else (0.0, 0.0, -9.81)
    if len(gravity) != 3:
        raise PlannerError('--gravity takes three numbers gx,gy,gz')
    drag = None
    if frame_drag:
        frame, c = frame_drag[0], frame_drag[1:]
        if not frame or not 1 <= len(c) <= 2:
            raise PlannerError('--frame-drag takes FRAME=c_lin[,c_ang]')
        drag = FrameDrag(frame, float(c[0]), float(c[1]) if len(c) > 1 else 0.0)
    limits = {k: (float(v[0]), float(v[1])) for k, v in (limits or {}).items()}
    return RobotModel(urdf, joints=list(joints) if joints else None, locked=dict(locked or {}),
                      gravity=gravity, friction=friction, frame_drag=drag, limits=limits)


def plan_from_args(args, feedback=None, should_stop=None):
    """Build the model and planner from parsed arguments and plan. Returns (model, result).

    ``feedback``: the planner's progress callback (see :class:`console.PlanProgress`);
    ``should_stop``: its cancellation poll.
    """
    model = _model_from_args(args)
    settings = settings_from_args(args, cost=args.cost, search=args.search,
                                  time_limit=args.time_limit, samples=args.samples,
                                  enforce_limits=not args.no_enforce_limits,
                                  interpolation_tolerance=args.interpolation_tolerance)
    planner = Planner(model, settings, load_joint_limits(model, args.joint_limits))
    n = model.n
    result = solve(planner, args.start, args.start_vel or [0.0] * n, args.goal,
                   args.goal_vel or [0.0] * n, args.duration, default_duration=2.0,
                   duration_tolerance=args.duration_tolerance,
                   duration_scale=args.duration_scale,
                   shortest_rotation=not args.exact_angles, feedback=feedback,
                   should_stop=should_stop, time_budget=args.time_budget)
    return model, result


def _write_json(path: str, payload: dict):
    if path == '-':
        json.dump(payload, sys.stdout)
        sys.stdout.write('\n')
        return
    with open(path, 'w', encoding='utf-8') as f:
        json.dump(payload, f)


def summary(result) -> str:
    """The human-readable summary of a result (what ``riemannian-plan`` prints)."""
    lines = [f'converged: {result.converged}  duration: {result.duration:.4g} s  '
             f'cost: {result.cost:.6g}  (interpolation {result.interpolation_cost:.6g})  '
             f'strategy: {result.strategy}  certified: {result.certified}  '
             f'solve time: {result.solve_time:.3f} s  iterations: {result.iterations}  '
             f'residual: {result.residual:.2e}',
             f'basins found: {result.basins}' + (
                 f"  (lowest costs: {', '.join(f'{c:.6g}' for c in result.basin_costs)})"
                 if result.basin_costs else '')]
    if result.limits_enforced:
        active = '; '.join(f"{a['joint']} {a['kind']} {a['side']}" for a in
                           result.active_constraints) or 'none'
        lines.append(f'every joint limit held; active: {active}')
    else:
        lines.append('joint limits not enforced (--no-enforce-limits)')
    return '\n'.join(lines)


@contextlib.contextmanager
def _interrupt_sets(flag: list, search: str):
    """For an exhaustive search, SIGINT (Ctrl-C) appends to ``flag`` instead of raising."""
    if search != 'exhaustive' or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, lambda *_: flag.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = parse_args(build_parser(), argv)
    # With --output -, stdout carries the JSON alone and the summary goes to stderr.
    out = sys.stderr if args.output == '-' else sys.stdout
    if args.output and args.output != '-':
        # (checked before planning: a plan of minutes is not lost to a typo)
        folder = os.path.dirname(os.path.abspath(args.output))
        if not os.path.isdir(folder) or not os.access(folder, os.W_OK) or \
                os.path.isdir(args.output):
            print(f'riemannian-plan: --output {args.output}: '
                  + ('is a directory' if os.path.isdir(args.output) else
                     f'the directory {folder} does not exist or cannot be written'),
                  file=sys.stderr)
            return 1
    interrupted = []

    def should_stop():   # Ctrl-C ends an exhaustive search with the best it found
        return bool(interrupted)
    try:
        with PlanProgress(quiet=args.quiet) as shown, _interrupt_sets(interrupted,
                                                                      args.search):
            model, result = plan_from_args(args, feedback=shown, should_stop=should_stop)
    except PlannerError as exc:
        payload = {'converged': False, 'message': str(exc), 'error': type(exc).__name__}
        if args.output:
            _write_json(args.output, payload)
        print(f'riemannian-plan: {exc}', file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - a bug is reported in one line, not a traceback
        print(f'riemannian-plan: internal error: {type(exc).__name__}: {exc} (please report '
              'it with the command line)', file=sys.stderr)
        return 3
    if args.output:
        try:
            _write_json(args.output, result.to_dict())
        except OSError as exc:
            print(summary(result), file=out)
            print(f'riemannian-plan: --output {args.output}: {exc}', file=sys.stderr)
            return 1
    if args.plot:
        from .figures import plan_summary
        plan_summary(result, model, args.plot)
    print(summary(result), file=out)
    if args.output and args.output != '-':
        print(f'wrote {args.output}', file=out)
    return 0 if result.converged else 2


if __name__ == '__main__':
    sys.exit(main())
