"""The command line: vector options that begin with a minus sign, and a plan end to end."""
import json
import os
import subprocess
import sys

from riemannian_planner.cli import _join_negative_vectors, build_parser


def test_vector_options_take_negative_first_values():
    argv = ['--start', '-0.5,1.2', '--goal', '-1,-2', '--duration', '1', '--gravity', '-1,0,0']
    args = build_parser().parse_args(_join_negative_vectors(argv))
    assert args.start == [-0.5, 1.2] and args.goal == [-1.0, -2.0]
    assert args.gravity == [-1.0, 0.0, 0.0]
    # an option after a vector option is left alone
    assert _join_negative_vectors(['--start', '--goal', '1']) == ['--start', '--goal', '1']


def test_riemannian_plan_with_a_negative_start(tmp_path):
    out = tmp_path / 'plan.json'
    run = subprocess.run([os.path.join(sys.prefix, 'bin', 'riemannian-plan'), '--urdf',
                          'two_link', '--start', '-0.5,-2.3', '--goal', '-0.3,-1.7',
                          '--duration', '1', '--search', 'local', '--output', str(out)],
                         capture_output=True, text=True, timeout=300,
                         env={**os.environ, 'RIEMANNIAN_PLANNER_COMPILE': 'off'})
    assert run.returncode == 0, run.stdout + run.stderr
    d = json.loads(out.read_text())
    assert d['converged']
