"""The vector-unit code computes what CasADi computes, point by point."""
import casadi as ca
import numpy as np
import pytest

from riemannian_planner.direct import DirectNewton, direct_point_functions
from riemannian_planner.pmp import OptimalControlSystem
from riemannian_planner.compiled.vectorised import LANES, VectorFunction, compile_vectorised, \
    vector_source

from conftest import PAPER_TWO_LINK


def _every_operation():
    """An SX function with every kind of instruction the generator translates."""
    x, y, c = ca.SX.sym('x', 3), ca.SX.sym('y'), ca.SX.sym('c', 2, 2)
    e = [ca.sin(x[0]) * ca.cos(x[1]) - ca.tan(x[2] / 4), ca.exp(x[0] / 3) + ca.log(1 + x[1] ** 2),
         ca.sqrt(1 + x[2] ** 2) / (2 + y), ca.fabs(x[0] - y) + ca.atan(x[1]) + ca.tanh(x[2]),
         x[0] ** y, x[1] ** 3, ca.fmin(x[0], y) * ca.fmax(x[1], c[0, 1]),
         ca.if_else(x[0] < y, x[1], 0), ca.if_else(x[1] <= x[2], 5.0, -x[0]),
         ca.logic_and(x[0] > 0, x[1] > 0) + ca.logic_or(x[2] > 0.5, y == 0.25) +
         ca.logic_not(x[0] != 0.3), ca.atan2(x[0], x[1]) + ca.floor(3 * x[2]) + ca.ceil(x[1]),
         2 * x[0] - x[1] * x[1], c[1, 0] * ca.sinh(x[0] / 5) + ca.cosh(x[2] / 5),
         1 / (2 + x[0]) + ca.erf(x[1]) + ca.expm1(x[2] / 3) + ca.log1p(x[0] ** 2)]
    return ca.Function('every', [x, y, c], [ca.vertcat(*e), ca.hessian(e[0] * e[6], x)[0]])


@pytest.mark.parametrize('count,parts', [(1, 1), (LANES, 1), (11, 1), (11, 2), (29, 3)])
def test_vector_map_equals_casadi_map(tmp_path, count, parts):
    f = _every_operation()
    vf = compile_vectorised({'every': f}, str(tmp_path))['every']
    rng = np.random.default_rng(count)
    X, C = rng.uniform(-1, 1, (3, count)), rng.uniform(-1, 1, (2, 2 * count))
    X[2, 0] = X[1, 0]  # the comparisons' equal case
    for y in (0.25, rng.uniform(0.1, 0.9, (1, count))):  # broadcast and per point
        ref = [np.array(o) for o in f.map(count)(X, y, C)]
        out = vf.map(count, parts)(X, y, C)
        assert [a.shape for a in out] == [a.shape for a in ref]
        for a, b in zip(out, ref):
            np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-14)
    raw = vf.map(count, parts).raw(X, 0.25, C)
    ref = f.map(count)(X, 0.25, C)
    np.testing.assert_allclose(raw[1], np.array(ref[1]).reshape(-1, order='F'), rtol=1e-13,
                               atol=1e-14)


def test_a_wrong_input_size_is_named(tmp_path):
    vf = compile_vectorised({'every': _every_operation()}, str(tmp_path))['every']
    with pytest.raises(ValueError, match='input 0 has 6 values'):
        vf.map(5)(np.zeros(6), 1.0, np.zeros((2, 10)))


def test_functions_without_a_vector_form_are_refused():
    x = ca.MX.sym('x')
    with pytest.raises(ValueError, match='only SX'):
        vector_source(ca.Function('mx', [x], [x ** 2]), 'mx')
    y = ca.SX.sym('y')
    with pytest.raises(ValueError, match='no vector form'):
        vector_source(ca.Function('erfinv', [y], [ca.erfinv(y)]), 'erfinv')
    with pytest.raises(ValueError, match='not dense'):
        vector_source(ca.Function('sparse', [y], [ca.SX(2, 1)]), 'sparse')


def test_direct_point_functions_agree_near_the_limits(ur5_arm, tmp_path):
    """The direct method's running cost, gradient and Hessian (joint friction, gravity and the
    limit penalty acting) at points inside and beyond the limit bands."""
    system = OptimalControlSystem(ur5_arm)
    point, value = direct_point_functions(system)
    vec = compile_vectorised({'point': point, 'value': value}, str(tmp_path))
    rng = np.random.default_rng(3)
    count = 37
    lo, hi = ur5_arm.lower, ur5_arm.upper
    q = rng.uniform(lo[:, None] - 0.02, lo[:, None] + 0.1, (3, count))
    q[:, ::2] = rng.uniform(hi[:, None] - 0.1, hi[:, None] + 0.02, (3, len(q[0, ::2])))
    v, a = rng.normal(size=(3, count)), rng.normal(size=(3, count))
    for s, mu in ((1.0, 7.0), (0.3, 0.0)):
        ref = [np.array(o) for o in point.map(count)(q, v, a, s, mu)]
        if mu > 0:  # the penalty acts at these points
            assert np.any(ref[0] != np.array(point.map(count)(q, v, a, s, 0.0)[0]))
        out = vec['point'].map(count, 2)(q, v, a, s, mu)
        for x, y in zip(out, ref):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(vec['value'].map(count)(q, v, a, s, mu)[0],
                                   np.array(value.map(count)(q, v, a, s, mu)), rtol=1e-12)


def test_direct_method_takes_the_same_steps_with_vector_code(two_link, tmp_path):
    system = OptimalControlSystem(two_link)
    sx = direct_point_functions(system)
    vec = compile_vectorised({'point': sx[0], 'value': sx[1]}, str(tmp_path))
    assert all(isinstance(f, VectorFunction) for f in vec.values())
    q0, qT = PAPER_TWO_LINK
    start, goal = np.r_[q0, 0, 0], np.r_[qT, 0, 0]
    a = DirectNewton(system, 16, point_functions=sx).solve(start, goal, 2.0)
    b = DirectNewton(system, 16, point_functions=(vec['point'], vec['value'])).solve(
        start, goal, 2.0)
    assert a.success and b.success and a.iterations == b.iterations
    assert b.cost == pytest.approx(a.cost, rel=1e-12)
    np.testing.assert_allclose(b.control_points, a.control_points, atol=1e-9)


@pytest.mark.parametrize('substeps', [1, 4])
def test_segments_side_by_side_equal_casadi_s_segments(ur5_arm, tmp_path, substeps):
    """The shooting segments with their variational equation, advanced side by side on the
    vector code of the field's Jacobian, against CasADi's RK4 chain (gravity, joint friction,
    the limit penalty and the homotopy parameter all on)."""
    from riemannian_planner.shooting import ShootingKernels
    kernels = ShootingKernels(OptimalControlSystem(ur5_arm))
    vector = compile_vectorised({'f': kernels.field_jac_dense()}, str(tmp_path))['f']
    rng = np.random.default_rng(substeps)
    Z = rng.normal(size=(13, 12)) * 0.3
    Z[:, 0] = ur5_arm.lower[0] + 0.02  # inside the first joint's limit band
    ref = kernels.evaluate(Z, 0.1, 0.7, 3.0, substeps, True)
    side = ShootingKernels(kernels.system, vector_field_jac=vector)
    out = side.evaluate(Z, 0.1, 0.7, 3.0, substeps, True)
    for a, b in zip(out, ref):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12)
    # Without the variational equation both take CasADi's segments.
    z, Phi, cost = side.evaluate(Z, 0.1, 0.7, 3.0, substeps, False)
    assert Phi is None
    np.testing.assert_allclose(z, ref[0], rtol=1e-12, atol=1e-13)
