"""Compiled functions compute what the interpreted ones do, and are reused from the cache."""
import os
import time

import numpy as np
import pytest

from riemannian_planner.codegen import compile_functions
from riemannian_planner.planner import Planner, PlannerSettings, PlanRequest

from conftest import PAPER_TWO_LINK


def test_compiled_plan_equals_interpreted(two_link, tmp_path, monkeypatch):
    monkeypatch.setenv('RIEMANNIAN_PLANNER_CACHE', str(tmp_path))
    q0, qT = PAPER_TWO_LINK
    req = PlanRequest(q0=q0, qT=qT, duration=2.0)
    ref = Planner(two_link, PlannerSettings(compile='off')).plan(req)
    t0 = time.monotonic()
    p = Planner(two_link, PlannerSettings(compile='sync'))
    prob = p.problem('torque')
    assert prob.compiled and prob.compile_error is None
    # The RK4 segments themselves (with their variational equation) run compiled.
    assert prob.kernels.segment(4, True).class_name() == 'External'
    assert prob.kernels.field_jac.class_name() == 'External'
    first_build = time.monotonic() - t0
    r = p.plan(req)
    assert r.cost == pytest.approx(ref.cost, rel=1e-10)
    np.testing.assert_allclose(r.trajectory.q, ref.trajectory.q, atol=1e-10)
    libs = sorted(os.listdir(tmp_path))
    assert libs and all(x.endswith('.so') for x in libs)
    # A second planner (the next start) loads the cached libraries instead of compiling.
    t0 = time.monotonic()
    p2 = Planner(two_link, PlannerSettings(compile='sync'))
    assert p2.problem('torque').compiled
    assert time.monotonic() - t0 < min(1.0, first_build)
    assert sorted(os.listdir(tmp_path)) == libs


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
    from riemannian_planner.codegen import BufferedCall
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
