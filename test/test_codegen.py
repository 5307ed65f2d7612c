"""Compiled functions compute what the interpreted ones do, and are reused from the cache."""
import os
import time

import numpy as np
import pytest

from riemannian_planner.compiled.codegen import compile_functions
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest
from riemannian_planner.compiled.vectorised import VectorFunction

from conftest import PAPER_TWO_LINK


def test_compiled_plan_equals_interpreted(two_link, tmp_path, monkeypatch):
    monkeypatch.setenv('RIEMANNIAN_PLANNER_CACHE', str(tmp_path))
    q0, qT = PAPER_TWO_LINK
    req = PlanRequest(q0=q0, qT=qT, duration=2.0)
    ref = Planner(two_link, PlannerSettings(enforce_limits=False, compile='off')).plan(req)
    p = Planner(two_link, PlannerSettings(enforce_limits=False, compile='sync'))
    prob = p.problem('torque')
    assert prob.compiled and prob.compile_error is None
    # The RK4 segments themselves (with their variational equation) run compiled.
    assert prob.kernels.segment(4, True).class_name() == 'External'
    assert prob.kernels.field_jac.class_name() == 'External'
    r = p.plan(req)
    assert r.cost == pytest.approx(ref.cost, rel=1e-10)
    np.testing.assert_allclose(r.trajectory.q, ref.trajectory.q, atol=1e-10)
    # The optimised build (started by the first plan) runs the direct method in the vector
    # units (riemannian_planner.compiled.vectorised), to the same plan.
    assert prob.wait_compiled(optimised=True) and prob.optimised
    assert all(isinstance(f, VectorFunction) for f in prob.point_functions)
    assert isinstance(prob.kernels.vector_field_jac, VectorFunction)
    r = p.plan(req)
    assert r.cost == pytest.approx(ref.cost, rel=1e-10)
    np.testing.assert_allclose(r.trajectory.q, ref.trajectory.q, atol=1e-10)
    # The position limits' barrier (the unconstrained mode's fallback, built by the global
    # plan before the optimised build started) got the vector code too; it computes what
    # CasADi's functions do.
    view = prob.positions_only()
    point, value = view.barrier_functions()
    assert isinstance(point, VectorFunction) and isinstance(value, VectorFunction)
    limits, sx_point, sx_value = prob._views_sx['positions']
    assert limits.same_as(view.limits)
    rng = np.random.default_rng(3)
    count, n = 7, two_link.n
    q, v, a = (rng.uniform(-2, 2, (n, count)) for _ in range(3))
    shrink = rng.uniform(0, 1e-3, (len(view.constraints), count))
    args = (q, v, a, 1.0, 0.3, 0.05, 0.01, shrink)
    mapped = sx_point.map(count)(*args)
    for got, want in zip(point.map(count)(*args), mapped):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-9, atol=1e-9)
    libs = sorted(os.listdir(tmp_path))
    assert libs and all(x.endswith('.so') for x in libs)
    # A second planner (the next start) loads the cached libraries instead of compiling: no
    # library is written again (a build would replace its file atomically: a new mtime).
    stamps = {x: os.stat(tmp_path / x).st_mtime_ns for x in libs}
    p2 = Planner(two_link, PlannerSettings(enforce_limits=False, compile='sync'))
    assert p2.problem('torque').compiled
    assert sorted(os.listdir(tmp_path)) == libs
    assert {x: os.stat(tmp_path / x).st_mtime_ns for x in libs} == stamps


def test_a_planner_on_a_warm_cache_is_optimised_before_its_first_plan(two_link, tmp_path,
                                                                      monkeypatch):
    """On a cold cache prepare() leaves the optimised build for after the first plan (its
    gcc would slow it); once it is in the cache, the next planner's prepare() installs it:
    its first plan runs on the vector code, the same plan, and nothing is compiled again."""
    monkeypatch.setenv('RIEMANNIAN_PLANNER_CACHE', str(tmp_path))
    q0, qT = PAPER_TWO_LINK
    req = PlanRequest(q0=q0, qT=qT, duration=2.0)
    settings = PlannerSettings(enforce_limits=False, compile='sync')
    cold = Planner(two_link, settings)
    prob = cold.prepare()
    assert not prob.quick_from_cache and not prob.optimised and prob.stage != 'vector code'
    first = cold.plan(req)
    assert prob.wait_compiled(optimised=True) and prob.optimised
    stamps = {x: os.stat(tmp_path / x).st_mtime_ns for x in os.listdir(tmp_path)}
    warm = Planner(two_link, settings)
    again = warm.prepare()
    assert again.quick_from_cache and again.optimised and again.stage == 'vector code'
    assert all(isinstance(f, VectorFunction) for f in again.point_functions)
    assert warm.plan(req).cost == pytest.approx(first.cost, rel=1e-10)
    assert {x: os.stat(tmp_path / x).st_mtime_ns for x in os.listdir(tmp_path)} == stamps
    # an optimiser already started is not waited for by a prepare() between plans
    busy = Planner(two_link, settings)
    busy.problem('torque').CACHED_WAIT = 0.0
    started = busy.prepare()
    started._optimiser.join = lambda *a, **k: pytest.fail('prepare() waited for the optimiser')
    busy.prepare()
    del started._optimiser.join
    assert started.wait_compiled(optimised=True)
    # a retired planner (replaced by a new model) prepares without its optimised build
    retired = Planner(two_link, settings)
    retired.problem('torque')
    retired.retire()
    assert not retired.prepare().optimised


def test_cache_key_follows_the_function(two_link, tmp_path):
    import casadi as ca
    x = ca.SX.sym('x')
    a = compile_functions({'f': ca.Function('f', [x], [x ** 2])}, str(tmp_path))
    b = compile_functions({'f': ca.Function('f', [x], [x ** 3])}, str(tmp_path))
    assert float(a['f'](3.0)) == 9.0 and float(b['f'](3.0)) == 27.0
    assert len(os.listdir(tmp_path)) == 2


def test_buffered_call_matches_a_plain_call():
    import casadi as ca
    import numpy as np
    from riemannian_planner.compiled.codegen import BufferedCall
    x, y = ca.SX.sym('x', 3), ca.SX.sym('y')
    f = ca.Function('f', [x, y], [ca.sin(x) * y, ca.diag(x),  # dense, and sparse
                                  ca.hessian(ca.sin(x[0]) * x[1] * y, x)[0]]).map(7)
    X = np.random.default_rng(1).random((3, 7))
    plain = [np.array(o) for o in f(X, 2.5)]
    fast = BufferedCall(f)(X, 2.5)  # the scalar is broadcast like a plain call does
    assert [a.shape for a in fast] == [a.shape for a in plain]
    for a, b in zip(fast, plain):
        assert np.array_equal(a, b)
    with pytest.raises(ValueError, match='input 0 has 6 values'):
        BufferedCall(f)(np.zeros(6), 1.0)


@pytest.mark.parametrize('parts', [1, 2, 3])
def test_parallel_map_equals_one_mapped_call(parts):
    import casadi as ca
    from riemannian_planner.compiled.codegen import ParallelMap
    x, y, w = ca.SX.sym('x', 3), ca.SX.sym('y'), ca.SX.sym('w', 2, 2)
    f = ca.Function('f', [x, y, w], [ca.sin(x) * y, ca.diag(x) @ ca.DM.ones(3, 2) + w[0, 1],
                                     ca.hessian(ca.sin(x[0]) * x[1] * y, x)[0]])
    rng = np.random.default_rng(2)
    X, Y, W = rng.random((3, 11)), rng.random((1, 11)), rng.random((2, 22))
    plain = [np.array(o) for o in f.map(11)(X, Y, W)]
    split = ParallelMap(f, 11, parts)
    for _ in range(3):  # the pool's threads are reused
        out = split(X, Y, W)
        assert [a.shape for a in out] == [a.shape for a in plain]
        for a, b in zip(out, plain):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
    assert np.allclose(split(X, 0.5, W)[0], np.array(f.map(11)(X, 0.5, W)[0]))
    # raw(): the flat column-major buffers, blocks of points joined in order (dense outputs
    # only: a sparse one is refused).
    with pytest.raises(ValueError, match='dense'):
        split.raw(X, Y, W)
    dense = ca.Function('d', [x, y, w], [ca.densify(o) for o in f(x, y, w)])
    for a, b in zip(ParallelMap(dense, 11, parts).raw(X, Y, W), plain):
        np.testing.assert_allclose(a, b.reshape(-1, order='F'), rtol=0, atol=1e-15)
    with pytest.raises(ValueError, match='columns'):
        split(X[:, :10], Y, W)


def test_a_larger_split_replaces_the_pool_and_the_smaller_one_still_works():
    """A ParallelMap with more parts than the pool has threads gets a larger pool; the old pool
    is shut down (its threads end), and maps built before keep evaluating on the new one."""
    import threading
    import casadi as ca
    from riemannian_planner.compiled import codegen
    x = ca.SX.sym('x', 2)
    f = ca.Function('g', [x], [ca.sin(x) * x[0]])
    X = np.random.default_rng(3).random((2, 12))
    plain = np.array(f.map(12)(X))
    two = codegen.ParallelMap(f, 12, 2)
    np.testing.assert_allclose(two(X)[0], plain, atol=1e-15)
    before = codegen._pool
    workers = before._max_workers
    more = codegen.ParallelMap(f, 12, workers + 2)
    np.testing.assert_allclose(more(X)[0], plain, atol=1e-15)
    after = codegen._pool
    assert after is not before and after._max_workers >= workers + 1
    np.testing.assert_allclose(two(X)[0], plain, atol=1e-15)  # on the new pool
    assert before._shutdown
    for t in list(before._threads):
        t.join(timeout=10)
        assert not t.is_alive()
    assert threading.active_count() < 50


def test_stale_build_folders_are_removed_and_fresh_ones_kept(tmp_path):
    from riemannian_planner.compiled.codegen import BUILD_PREFIX, _remove_stale_builds
    stale, fresh, other = (tmp_path / f'{BUILD_PREFIX}old', tmp_path / f'{BUILD_PREFIX}new',
                           tmp_path / 'mine')
    for d in (stale, fresh, other):
        d.mkdir()
    os.utime(stale, (time.time() - 7200, time.time() - 7200))
    os.utime(other, (time.time() - 7200, time.time() - 7200))
    _remove_stale_builds(str(tmp_path))
    assert not stale.exists() and fresh.exists() and other.exists()


def test_no_compiler_starts_once_the_exit_handler_has_run(tmp_path):
    """The optimiser builds in stages (the -O2 build, then the vector code): a stage that
    follows one the exit handler stopped must not start another compiler, which would outlive
    the program."""
    import subprocess
    import sys
    script = f'''
from riemannian_planner.compiled import codegen
codegen._stop_builds()  # what the exit handler does
try:
    codegen.compile_source('t', 'int f(void) {{ return 1; }}', {str(tmp_path)!r})
except codegen.CompileError as exc:
    print('refused:', exc)
'''
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                         timeout=60)
    assert 'refused: the process is exiting' in out.stdout, out.stdout + out.stderr
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize('entry', ['compile_functions', 'compile_groups'])
def test_a_program_that_exits_mid_build_leaves_no_compiler_behind(tmp_path, entry):
    """The command line (or a stopping node) exits while its optimised build runs in a daemon
    thread: it exits at once, gcc and its cc1 are killed with their process group, and the
    build folder is removed. Through compile_groups, which the planner uses, the exit used to
    wait for the compiler (its thread pool was joined at exit)."""
    import subprocess
    import sys
    call = ("compile_functions, args=({{'big': f}}, {folder!r})" if entry == 'compile_functions'
            else "compile_groups, args=([{{'big': f}}, {{'big2': g}}], {folder!r})")
    script = f'''
import threading, time, casadi as ca
from riemannian_planner.compiled.codegen import compile_functions, compile_groups, _RUNNING
x = ca.SX.sym('x', 40)
e = x
for _ in range(60):
    e = ca.sin(e) * ca.cos(ca.dot(e, e)) + e
f = ca.Function('big', [x], [ca.jacobian(e, x)])
g = ca.Function('big2', [x], [ca.jacobian(ca.sin(e), x)])
threading.Thread(target={call.format(folder=str(tmp_path))},
                 kwargs=dict(quick=False), daemon=True).start()
while not _RUNNING:
    time.sleep(0.05)
time.sleep(1.0)
print('exiting with a build running', flush=True)
'''
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                         timeout=120)
    assert 'exiting with a build running' in out.stdout, out.stderr
    assert time.monotonic() - t0 < 20, 'the exit waited for the compiler'
    time.sleep(0.5)
    ps = subprocess.run(['ps', '-eww', '-o', 'args'], capture_output=True, text=True).stdout
    assert str(tmp_path) not in ps, [line for line in ps.splitlines() if str(tmp_path) in line]
    assert not [p for p in os.listdir(tmp_path) if p.startswith('build-')]


def test_warm_cache_command_builds_what_a_first_plan_loads(tmp_path):
    """riemannian-warm-cache fills the cache; a planner of the same robot then compiles
    nothing (no library written again), its optimised build included."""
    import subprocess
    import sys
    env = {**os.environ, 'RIEMANNIAN_PLANNER_CACHE': str(tmp_path)}
    out = subprocess.run([os.path.join(sys.prefix, 'bin', 'riemannian-warm-cache'), '--urdf',
                          'two_link'], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert f'cache: {tmp_path}' in out.stdout
    libs = sorted(x for x in os.listdir(tmp_path) if x.endswith('.so'))
    assert libs
    stamps = {x: os.stat(tmp_path / x).st_mtime_ns for x in libs}
    code = ('from riemannian_planner.model import RobotModel, bundled_urdf\n'
            'from riemannian_planner.search import Planner, PlannerSettings\n'
            'p = Planner(RobotModel(bundled_urdf("two_link")),\n'
            '            PlannerSettings(enforce_limits=False, compile="sync"))\n'
            'prob = p.problem("torque")\n'
            'assert prob.wait_compiled(optimised=True) and prob.optimised\n')
    run = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, env=env,
                         timeout=600)
    assert run.returncode == 0, run.stderr
    assert sorted(x for x in os.listdir(tmp_path) if x.endswith('.so')) == libs
    assert {x: os.stat(tmp_path / x).st_mtime_ns for x in libs} == stamps


def test_limits_compiled_ahead_are_loaded_between_plans_without_the_compiler(
        two_link, tmp_path, monkeypatch):
    """New limits (a node's joint_limits_file) are constants of the barrier functions' code:
    compiled ahead in any thread (Planner.compile_limits_ahead), set_limits then loads them
    and runs no compiler (compiled between plans, a cold cache held a node's waiting requests
    55-90 s: a hostile-user run)."""
    import dataclasses
    from riemannian_planner.compiled import codegen
    from riemannian_planner.limits import limits_of
    monkeypatch.setenv('RIEMANNIAN_PLANNER_CACHE', str(tmp_path / 'cache'))
    planner = Planner(two_link, PlannerSettings(compile='sync'))
    planner.prepare()
    narrower = dataclasses.replace(limits_of(two_link),
                                   velocity=0.5 * limits_of(two_link).velocity)
    planner.compile_limits_ahead(narrower)
    real = codegen.subprocess.Popen

    def no_compiler(args, *a, **kw):
        if 'gcc' in str(args[0]):
            raise AssertionError(f'the compiler ran between plans: {args}')
        return real(args, *a, **kw)
    monkeypatch.setattr(codegen.subprocess, 'Popen', no_compiler)
    planner.set_limits(narrower)
    prob = planner.problem(planner.settings.cost)
    assert prob.limits.same_as(narrower)
    assert not prob.barrier_functions()[0].is_a('SXFunction')   # compiled, not interpreted
