"""One source of defaults: the planner's settings; the node's parameters, its configuration
object, the parameters file and the command line agree with them."""
import os

import yaml

from riemannian_planner.cli import build_parser
from riemannian_planner.ros.parameters import PARAMETERS, NodeConfig
from riemannian_planner.search import PlannerSettings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = ('cost', 'search', 'time_limit', 'samples', 'segments', 'starts', 'enforce_limits',
          'interpolation_tolerance')


def test_node_parameters_and_config_defaults_are_the_planner_settings():
    d = PlannerSettings(compile='off')
    for name in SHARED:
        assert PARAMETERS[name][0] == getattr(d, name), name
        assert getattr(NodeConfig(), name) == getattr(d, name), name
    # and the settings the node hands the planner from its defaults are the planner's own
    cfg = NodeConfig.from_parameters({k: v[0] for k, v in PARAMETERS.items()})
    s = cfg.planner_settings(3)
    for name in SHARED:
        assert getattr(s, name) == getattr(d, name), name


def test_parameters_file_states_the_defaults():
    with open(os.path.join(ROOT, 'config', 'planner.yaml')) as f:
        params = yaml.safe_load(f)['riemannian_planner']['ros__parameters']
    assert set(params) == set(PARAMETERS)
    # The file is the UR5-arm example: it narrows the robot (joints, locks), nothing else.
    example = {'planning_joints', 'locked_joint_names', 'locked_joint_positions'}
    for name, (default, *_rest) in PARAMETERS.items():
        if name not in example:
            assert params[name] == default, name


def test_command_line_defaults_are_the_planner_settings():
    d = PlannerSettings(compile='off')
    args = build_parser().parse_args(['--start=0', '--goal=1', '--duration', '1'])
    for name in ('cost', 'search', 'time_limit', 'samples', 'interpolation_tolerance'):
        assert getattr(args, name) == getattr(d, name), name
    assert args.no_enforce_limits == (not d.enforce_limits)
