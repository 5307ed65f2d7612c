"""The node's configuration: its parameters, declared in one table, as one frozen object.

No ROS types here: the node reads its parameters into :class:`NodeConfig`, and everything below
the node (model, planner) sees only this object.
"""
from __future__ import annotations

import dataclasses
import math
import os
from typing import Optional, Tuple

from ..collision import Scene
from ..exceptions import InvalidRequest
from ..model import FrameDrag
from ..search import SEARCH_MODES, PlannerSettings
from ..search.settings import MAX_TIME_BUDGET
from ..pmp import COSTS

__all__ = ['PARAMETERS', 'NodeConfig', 'RUNTIME_PARAMETERS', 'WORKCELL_KEYS',
           'workcell_parameters']

#: the planner's defaults: the parameters of the same meaning take theirs from it
_D = PlannerSettings(compile='off')

# name: (default, description, read_only, (min, max) or None)
# read_only parameters change the model or the symbolic functions (a rebuild): restart to change.
PARAMETERS = {
    'autostart': (True, 'configure and activate at start (as nav2\'s lifecycle manager\'s '
                        'autostart); false: the node starts unconfigured and a lifecycle '
                        'client drives it (~/change_state)', True, None),
    'urdf_path': ('', 'URDF file used when neither the robot_description parameter nor the '
                      'robot_description topic gives one; empty: the bundled UR5', True, None),
    'robot_description': ('', 'URDF XML text (as robot_state_publisher takes it)', True, None),
    'robot_description_timeout': (2.0, 'how long to wait for the robot_description topic at '
                                       'start [s]', True, (0.0, 60.0)),
    'planning_joints': ([''], 'planning joints in the order of the trajectory; [""]: every '
                              'movable joint', True, None),
    'locked_joint_names': ([''], 'joints held fixed (not planned)', True, None),
    'locked_joint_positions': ([0.0], 'their positions [rad or m], same order', True, None),
    'cost': (_D.cost, 'default cost: torque, acceleration or euclidean', False, None),
    'search': (_D.search, 'default search mode: global, local or exhaustive (an anytime '
                          'search until time_budget)', False, None),
    'cometric': ([0.0], 'actuation cometric C, row-major n*n; [0.0]: identity', True, None),
    'gravity': ([0.0, 0.0, -9.81], 'gravity vector in the world frame [m/s^2]', True, None),
    'joint_friction': (True, 'include joint viscous friction', True, None),
    'joint_friction_names': ([''], 'joints whose friction overrides the URDF damping', True,
                             None),
    'joint_friction_values': ([0.0], 'their viscous friction [N m s/rad]', True, None),
    'frame_drag_frame': ('', 'frame with viscous drag; empty: none', True, None),
    'frame_drag_linear': (0.0, 'linear drag coefficient at that frame [N s/m]', True,
                          (0.0, 1e6)),
    'frame_drag_angular': (0.0, 'angular drag coefficient [N m s/rad]', True, (0.0, 1e6)),
    'limit_names': ([''], 'joints whose position limits are narrowed', True, None),
    'limit_lower': ([0.0], 'their lower limits [rad or m]', True, None),
    'limit_upper': ([0.0], 'their upper limits [rad or m]', True, None),
    'default_duration': (2.0, 'duration used when a request gives 0 and the URDF has no '
                              'velocity or effort limits [s]', False, (0.01, 600.0)),
    'duration_tolerance': (0.05, 'relative tolerance of the shortest feasible duration', False,
                           (0.001, 0.5)),
    'duration_scale': (1.0, 'a request with duration 0 gets the shortest feasible duration '
                            'times this (>= 1; as MoveIt users scale velocities)', False,
                       (1.0, 100.0)),
    'enforce_limits': (_D.enforce_limits, 'hold every joint limit (position, velocity, '
                                          'acceleration, effort) at every instant; false: the '
                                          'unconstrained optimum, for research', False, None),
    'interpolation_tolerance': (_D.interpolation_tolerance, 'returned points are chosen so '
                                'that their quintic interpolation (joint_trajectory_controller'
                                "'s) stays within this of the plan [rad or m], and within the "
                                'limits', False, (1e-9, 1.0)),
    'joint_limits_file': ('', "MoveIt joint_limits.yaml narrowing the URDF's velocity and "
                              'effort limits and adding acceleration limits; empty: the URDF '
                              'limits', False, None),
    'collision_checking': (True, 'hold a clearance from the robot\'s own links and the '
                                 'workcell (the URDF\'s <collision> geometry; exact check by '
                                 'coal); false: no geometry', True, None),
    'clearance': (0.01, 'the least distance kept between link pairs and from obstacles [m]',
                  False, (0.0, 1.0)),
    'robot_description_semantic': ('', 'SRDF XML text: its <disable_collisions> pairs are not '
                                       'checked (as MoveIt takes it)', True, None),
    'srdf_path': ('', 'SRDF file, when robot_description_semantic is empty', True, None),
    'mesh_directories': ([''], 'directories of packages whose package:// meshes may be read '
                               '(besides the ament index and the URDF file\'s directory)',
                         True, None),
    'workcell_objects': ([''], 'ids of the workcell objects declared as workcell.<id>.type '
                               '(box, sphere, cylinder), .dimensions (box: x y z; sphere: r; '
                               'cylinder: radius length) [m], .position [m] and .orientation '
                               '(x y z w), in the base frame', True, None),
    'max_scene_objects': (32, 'objects the workcell may hold (parameters, topic and service), '
                          'and primitive shapes in all',
                          True, (1, 1000)),
    'time_limit': (_D.time_limit, 'wall-clock limit of one request from its arrival, queue '
                                  'wait and duration search included [s]', False,
                   (0.01, 3600.0)),
    'time_budget': (_D.time_budget, f'an exhaustive search\'s default budget [s] (a request '
                                    f'may give its own, up to {MAX_TIME_BUDGET:g} s); it '
                                    'replaces time_limit for that search', False,
                    (0.01, MAX_TIME_BUDGET)),
    'samples': (_D.samples, 'points of a returned trajectory', False, (2, 10000)),
    'segments': (_D.segments, 'multiple-shooting segments (at least; more for long durations)',
                 True, (1, 1000)),
    'starts': (_D.starts, 'initial paths tried by the global search', False, (0, 64)),
    'threads': (2, 'threads a plan splits its large CasADi maps over', True,
                (1, 64)),
    'continuous_short_way': (True, 'continuous joints (no position limits) turn the short way '
                                   'round: the goal angle is taken modulo 2 pi to within pi of '
                                   'the start; false: to the goal angle as given', False, None),
    'publish_effort': (False, 'fill effort in trajectories published on ~/trajectory', False,
                       None),
    'joint_states_timeout': (1.0, 'an empty start uses /joint_states no older than this [s]',
                             False, (0.0, 3600.0)),
    'max_queue': (16, 'planning requests that may wait while one is planned; more are '
                      'answered busy at once. 0: none waits, but a request is planned when the '
                      'planner is idle', False, (0, 1000)),
    'log_dir': ('', 'folder of the MCAP plan logs; empty: $ROS_HOME/riemannian_planner '
                    '(~/.ros/riemannian_planner)', True, None),
    'log_max_bytes': (100_000_000, 'size at which a log file is closed and a new one started',
                      True, (10_000, 10_000_000_000)),
}

RUNTIME_PARAMETERS = tuple(k for k, v in PARAMETERS.items() if not v[2])


def _clean(names):
    return [x for x in names if x != '']


#: per workcell object: its parameters (workcell.<id>.<key>) and their defaults
WORKCELL_KEYS = {'type': '', 'dimensions': [0.0], 'position': [0.0, 0.0, 0.0],
                 'orientation': [0.0, 0.0, 0.0, 1.0]}


def workcell_parameters(ids) -> dict:
    """The parameter names of the workcell objects ``ids``, with their defaults."""
    return {f'workcell.{i}.{k}': v for i in ids for k, v in WORKCELL_KEYS.items()}


def _workcell(p: dict) -> list:
    out = []
    for oid in _clean(p['workcell_objects']):
        entry = {k: p.get(f'workcell.{oid}.{k}', v) for k, v in WORKCELL_KEYS.items()}
        if not entry['type']:
            raise InvalidRequest(f'workcell object {oid!r} has no workcell.{oid}.type')
        out.append(dict(id=oid, type=entry['type'], dimensions=list(entry['dimensions']),
                        position=list(entry['position']),
                        orientation=list(entry['orientation'])))
    return out


@dataclasses.dataclass(frozen=True)
class NodeConfig:
    """All parameters of the node, validated."""

    autostart: bool = True
    urdf_path: str = ''
    robot_description: str = ''
    robot_description_timeout: float = 2.0
    planning_joints: Tuple[str, ...] = ()
    locked: Tuple[Tuple[str, float], ...] = ()
    cost: str = _D.cost
    search: str = _D.search
    cometric: Optional[Tuple[float, ...]] = None
    gravity: Tuple[float, float, float] = (0.0, 0.0, -9.81)
    joint_friction: bool = True
    friction: Tuple[Tuple[str, float], ...] = ()
    frame_drag: Optional[FrameDrag] = None
    limits: Tuple[Tuple[str, float, float], ...] = ()
    default_duration: float = 2.0
    duration_tolerance: float = 0.05
    duration_scale: float = 1.0
    enforce_limits: bool = _D.enforce_limits
    joint_limits_file: str = ''
    interpolation_tolerance: float = _D.interpolation_tolerance
    time_limit: float = _D.time_limit
    time_budget: float = _D.time_budget
    samples: int = _D.samples
    segments: int = _D.segments
    starts: int = _D.starts
    threads: int = 2
    continuous_short_way: bool = True
    publish_effort: bool = False
    joint_states_timeout: float = 1.0
    max_queue: int = 16
    log_dir: str = ''
    log_max_bytes: int = 100_000_000
    collision_checking: bool = True
    clearance: float = 0.01
    robot_description_semantic: str = ''
    srdf_path: str = ''
    mesh_directories: Tuple[str, ...] = ()
    #: the parameters' workcell: obstacle dicts (collision.Obstacle.from_dict)
    workcell: Tuple[dict, ...] = ()
    max_scene_objects: int = 32

    @classmethod
    def from_parameters(cls, p: dict) -> 'NodeConfig':
        """Build from a {name: value} dict of the node's parameters. Raises InvalidRequest."""
        locked_names = _clean(p['locked_joint_names'])
        locked_pos = list(p['locked_joint_positions'])[:len(locked_names)]
        if len(locked_pos) != len(locked_names):
            raise InvalidRequest('locked_joint_positions needs one value per locked joint name')
        fr_names = _clean(p['joint_friction_names'])
        fr_vals = list(p['joint_friction_values'])[:len(fr_names)]
        if len(fr_vals) != len(fr_names):
            raise InvalidRequest('joint_friction_values needs one value per name')
        lim_names = _clean(p['limit_names'])
        lo, hi = list(p['limit_lower']), list(p['limit_upper'])
        if len(lo) < len(lim_names) or len(hi) < len(lim_names):
            raise InvalidRequest('limit_lower and limit_upper need one value per limit name')
        cometric = list(p['cometric'])
        if cometric == [0.0] or not cometric:
            cometric = None
        else:
            n = int(round(math.sqrt(len(cometric))))
            if n * n != len(cometric):
                raise InvalidRequest('cometric must have n*n entries (row-major)')
        gravity = tuple(float(x) for x in p['gravity'])
        if len(gravity) != 3:
            raise InvalidRequest('gravity must have three entries')
        drag = None
        if p['frame_drag_frame']:
            drag = FrameDrag(p['frame_drag_frame'], float(p['frame_drag_linear']),
                             float(p['frame_drag_angular']))
        cfg = cls(
            autostart=bool(p['autostart']),
            urdf_path=p['urdf_path'], robot_description=p['robot_description'],
            robot_description_timeout=float(p['robot_description_timeout']),
            planning_joints=tuple(_clean(p['planning_joints'])),
            locked=tuple(zip(locked_names, map(float, locked_pos))),
            cost=p['cost'], search=p['search'],
            cometric=None if cometric is None else tuple(map(float, cometric)),
            gravity=gravity, joint_friction=bool(p['joint_friction']),
            friction=tuple(zip(fr_names, map(float, fr_vals))), frame_drag=drag,
            limits=tuple((n, float(a), float(b)) for n, a, b in zip(lim_names, lo, hi)),
            default_duration=float(p['default_duration']),
            duration_tolerance=float(p['duration_tolerance']),
            duration_scale=float(p['duration_scale']),
            enforce_limits=bool(p['enforce_limits']),
            joint_limits_file=str(p['joint_limits_file']),
            interpolation_tolerance=float(p['interpolation_tolerance']),
            time_limit=float(p['time_limit']), time_budget=float(p['time_budget']),
            samples=int(p['samples']),
            segments=int(p['segments']), starts=int(p['starts']), threads=int(p['threads']),
            continuous_short_way=bool(p['continuous_short_way']),
            publish_effort=bool(p['publish_effort']),
            joint_states_timeout=float(p['joint_states_timeout']),
            max_queue=int(p['max_queue']), log_dir=p['log_dir'],
            log_max_bytes=int(p['log_max_bytes']),
            collision_checking=bool(p['collision_checking']),
            clearance=float(p['clearance']),
            robot_description_semantic=str(p['robot_description_semantic']),
            srdf_path=str(p['srdf_path']),
            mesh_directories=tuple(_clean(p['mesh_directories'])),
            workcell=tuple(_workcell(p)), max_scene_objects=int(p['max_scene_objects']))
        cfg.validate()
        return cfg

    def validate(self):
        Scene.from_list(list(self.workcell), self.max_scene_objects)  # refuses a bad object
        if not (math.isfinite(self.clearance) and self.clearance >= 0):
            raise InvalidRequest(f'clearance must be finite and >= 0, got {self.clearance}')
        if self.cost not in COSTS:
            raise InvalidRequest(f'cost must be one of {", ".join(COSTS)}, not {self.cost!r}')
        if self.search not in SEARCH_MODES:
            raise InvalidRequest(f'search must be one of {", ".join(SEARCH_MODES)}, not '
                                 f'{self.search!r}')

    @property
    def resolved_log_dir(self) -> str:
        if self.log_dir:
            return os.path.expanduser(self.log_dir)
        home = os.environ.get('ROS_HOME', os.path.join(os.path.expanduser('~'), '.ros'))
        return os.path.join(home, 'riemannian_planner')

    def scene(self) -> Scene:
        """The parameters' workcell."""
        return Scene.from_list(list(self.workcell), self.max_scene_objects)

    def model_kwargs(self) -> dict:
        friction = dict(self.friction) if self.friction else None
        return dict(joints=list(self.planning_joints) or None, locked=dict(self.locked),
                    gravity=self.gravity, friction=friction, frame_drag=self.frame_drag,
                    limits={n: (a, b) for n, a, b in self.limits})

    def planner_settings(self, n: int) -> PlannerSettings:
        cometric = None
        if self.cometric is not None:
            if len(self.cometric) != n * n:
                raise InvalidRequest(f'cometric has {len(self.cometric)} entries; the model '
                                     f'has {n} planning joints ({n * n} needed)')
            cometric = tuple(tuple(self.cometric[i * n:(i + 1) * n]) for i in range(n))
        return PlannerSettings(cost=self.cost, search=self.search, cometric=cometric,
                               gravity=any(g != 0 for g in self.gravity),
                               joint_friction=self.joint_friction,
                               frame_drag=self.frame_drag is not None,
                               segments=self.segments, time_limit=self.time_limit,
                               time_budget=self.time_budget,
                               samples=self.samples, starts=self.starts,
                               threads=self.threads, enforce_limits=self.enforce_limits,
                               interpolation_tolerance=self.interpolation_tolerance)
