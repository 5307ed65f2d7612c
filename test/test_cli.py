"""The command lines: vector options that begin with a minus sign, progress only on a
terminal, the summary and the JSON output, examples in --help, and a plan end to end."""
import io
import json
import os
import subprocess
import sys

import pytest

from riemannian_planner import console
from riemannian_planner.cli import build_parser, main
from riemannian_planner.warm_cache import build_parser as warm_cache_parser

BIN = os.path.join(sys.prefix, 'bin')
ENV = {**os.environ, 'RIEMANNIAN_PLANNER_COMPILE': 'off'}


def test_vector_options_take_negative_first_values():
    argv = ['--start', '-0.5,1.2', '--goal', '-1,-2', '--duration', '1', '--gravity', '-1,0,0']
    args = console.parse_args(build_parser(), argv)
    assert args.start == [-0.5, 1.2] and args.goal == [-1.0, -2.0]
    assert args.gravity == [-1.0, 0.0, 0.0]
    # an option after a vector option is left alone
    assert console.join_negative_vectors(['--start', '--goal', '1'], ['--start']) == \
        ['--start', '--goal', '1']
    # the vector options are found from the parser (every option of type console.floats)
    assert console._vector_options(warm_cache_parser()) == {'--gravity'}
    # without the join, argparse reads the value as an option
    with pytest.raises(SystemExit):
        build_parser().parse_args(argv)


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _info(i):
    return dict(strategy='direct', continuation_step=i, iteration=3 * i, residual=1e-3,
                best_cost=12.5)


def test_plan_progress_shows_on_a_terminal_only():
    tty, pipe = _Terminal(), io.StringIO()
    for stream, quiet, shown in ((tty, False, True), (pipe, False, False),
                                 (_Terminal(), True, False)):
        with console.PlanProgress(quiet=quiet, stream=stream, delay=0.0) as p:
            for i in range(3):
                p._shown = 0.0  # as if the refresh interval had passed
                p(_info(i))
        text = stream.getvalue()
        assert ('best cost 12.5' in text) == shown, (quiet, text)
        assert ('direct step 2 iteration 6' in text) == shown
        assert p.calls == 3


def test_progress_bar_counts_on_a_terminal():
    tty = _Terminal()
    for _ in console.progress(range(4), desc='replaying', stream=tty, delay=0.0,
                              mininterval=0.0):
        pass
    assert 'replaying' in tty.getvalue() and '4/4' in tty.getvalue()
    pipe = io.StringIO()
    assert list(console.progress(range(4), desc='x', stream=pipe, delay=0.0)) == [0, 1, 2, 3]
    assert pipe.getvalue() == ''


@pytest.mark.parametrize('exe', ['riemannian-plan', 'riemannian-warm-cache',
                                 'riemannian-replay', 'riemannian-plan-client'])
def test_help_gives_an_example(exe):
    run = subprocess.run([os.path.join(BIN, exe), '--help'], capture_output=True, text=True,
                         timeout=120, env=ENV)
    assert run.returncode == 0, run.stderr
    example = run.stdout.split('example', 1)[1]
    assert exe + ' ' in example, run.stdout


def test_summary_to_stdout_and_json_to_stdout_with_output_dash(capsys):
    argv = ['--urdf', 'two_link', '--start', '-0.5,-2.3', '--goal', '-0.3,-1.7', '--duration',
            '1', '--search', 'local', '--no-enforce-limits']
    assert main(argv) == 0
    out = capsys.readouterr()
    assert out.out.startswith('converged: True') and 'cost:' in out.out
    assert out.err == ''  # not a terminal: no progress line
    assert main(argv + ['--output', '-', '--quiet']) == 0
    out = capsys.readouterr()
    d = json.loads(out.out)  # stdout holds the JSON alone
    assert d['converged'] and len(d['q']) > 2
    assert out.err.startswith('converged: True')


def test_client_takes_a_negative_start():
    from riemannian_planner.ros import client
    parser = client.build_parser()
    args, rest = console.parse_args(parser, ['--start', '-0.5,-1.2,1.5', '--ros-args', '-r',
                                             'x:=y'], known=True)
    assert args.start == [-0.5, -1.2, 1.5] and rest == ['--ros-args', '-r', 'x:=y']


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


def test_an_output_file_that_cannot_be_written_is_refused_before_planning(capsys,
                                                                          monkeypatch):
    """--output in a folder that does not exist: a one-line error, exit 1, and no plan (it
    used to plan, then die with a FileNotFoundError traceback)."""
    import riemannian_planner.cli as cli
    monkeypatch.setattr(cli, 'plan_from_args', lambda *a, **k: pytest.fail('planned'))
    argv = ['--urdf', 'two_link', '--start', '0,0', '--goal', '1,1', '--duration', '1']
    assert main(argv + ['--output', '/nonexistent/folder/plan.json']) == 1
    err = capsys.readouterr().err
    assert err.startswith('riemannian-plan: --output') and '/nonexistent/folder' in err
    assert len(err.strip().splitlines()) == 1


def test_a_bad_setting_is_named():
    """--samples 0 names the samples (the message used to list every setting's bound)."""
    argv = ['--urdf', 'two_link', '--start', '0,0', '--goal', '1,1', '--duration', '1',
            '--samples', '0']
    run = subprocess.run([os.path.join(BIN, 'riemannian-plan'), *argv], capture_output=True,
                         text=True, timeout=300, env=ENV)
    assert run.returncode == 1 and 'samples must be at least 2, got 0' in run.stderr, \
        run.stderr
