"""The clearances' sparse barrier (riemannian_planner.clearance.ClearanceBarrier).

Cross-checks: without its reach, the sparse evaluation against the dense formulation of the
barrier point functions (CasADi's derivatives of every term); with it, against a brute-force
sum over every term's exact margin, and its gradient against finite differences of its value;
the screen's bounds against the exact margins; the C assembly against NumPy's.
"""
import math
import os

import numpy as np
import pytest

from riemannian_planner.clearance import (AXIS, FAR, REACH, SCALE, Clearance,
                                          ClearanceBarrier, _assemble, _assembly_library,
                                          _barrier_terms, cover_with_spheres,
                                          onto_joint_axes)
from riemannian_planner.collision import MeshResolver, Obstacle, RobotGeometry, Scene
from riemannian_planner.direct import barrier_point_functions
from riemannian_planner.limits import limits_of
from riemannian_planner.model import RobotModel
from riemannian_planner.pmp import OptimalControlSystem

import example_robot_data  # noqa: F401 - the package whose share/ holds the UR5 meshes

SHARE = os.path.realpath(os.path.join(os.path.dirname(example_robot_data.__file__), '..', '..',
                                      '..', '..', 'share'))
ERD = os.path.join(SHARE, 'example-robot-data', 'robots', 'ur_description')
SCENE = [dict(id='table', type='box', dimensions=[2, 2, 0.1], position=[0, 0, -0.051]),
         dict(id='crate', type='box', dimensions=[0.2, 0.3, 0.25], position=[0.4, 0.2, 0.2],
              orientation=[0.0, 0.0, math.sin(0.4), math.cos(0.4)]),
         dict(id='post', type='cylinder', dimensions=[0.05, 0.6], position=[-0.3, 0.3, 0.3],
              orientation=[math.sin(0.3), 0.0, 0.0, math.cos(0.3)]),
         dict(id='ball', type='sphere', dimensions=[0.08], position=[0.1, -0.4, 0.4])]


@pytest.fixture(scope='module')
def cell():
    model = RobotModel(os.path.join(ERD, 'urdf', 'ur5_robot.urdf'))
    geometry = RobotGeometry(model, srdf=os.path.join(ERD, 'srdf', 'ur5.srdf'),
                             resolver=MeshResolver('', [SHARE]))
    clearance = Clearance(geometry, Scene([Obstacle.from_dict(o) for o in SCENE]), 0.01)
    limits = limits_of(model).with_clearance(clearance)
    constraints = limits.constraints(effort=True)
    clear = [i for i, c in enumerate(constraints) if c[1] == 'clearance']
    return model, clearance, limits, constraints, clear


def _configurations(model, count, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1, 1, (count, model.n)) * np.array([2.5, 1.5, 2.5, 2.5, 2.5, 2.5])
    q[:, 1] -= 1.0
    return q


def test_without_its_reach_the_sparse_barrier_is_the_dense_formulation(cell):
    """reach=None: every term, no truncation. Its running cost, gradient and Hessian in q
    are those of the dense barrier point function's clearance terms (the function with them
    less the function without), to rounding, with a shrink per point."""
    model, clearance, limits, constraints, clear = cell
    system = OptimalControlSystem(model, cost='torque')
    with_, _ = barrier_point_functions(system, limits, constraints)
    without, _ = barrier_point_functions(system, limits, constraints, clearances=False)
    barrier = ClearanceBarrier(clearance, clear, reach=None)
    n, N = model.n, 30
    rng = np.random.default_rng(3)
    Q = _configurations(model, N, 4)
    V, A = rng.normal(size=(N, n)), rng.normal(size=(N, n))
    shrink = rng.uniform(-0.1, 0.05, (len(constraints), N))
    scene = clearance.parameters(penalty=40.0)
    mu_b, delta = 0.2, 0.1
    L, g, H = barrier.derivatives(Q, mu_b, delta, shrink, scene)
    value = barrier.value(Q, mu_b, delta, shrink, scene)
    for k in range(N):
        args = (Q[k], V[k], A[k], 1.0, 0.0, mu_b, delta, shrink[:, k], scene)
        d, s = with_(*args), without(*args[:-1])   # (no workcell input without them)
        Lk = float(d[0]) - float(s[0])
        gk = (np.array(d[1]) - np.array(s[1])).ravel()
        Hk = np.array(d[2]) - np.array(s[2])
        assert abs(L[k] - Lk) <= 1e-10 * max(1.0, abs(Lk))
        assert abs(value[k] - Lk) <= 1e-10 * max(1.0, abs(Lk))
        assert np.allclose(g[k], gk[:n], rtol=1e-9, atol=1e-9 * np.abs(gk).max())
        assert np.allclose(gk[n:], 0.0)
        assert np.allclose(H[k], Hk[:n, :n], rtol=1e-9, atol=1e-9 * np.abs(Hk).max())
        assert np.allclose(Hk[n:, :], 0.0) and np.allclose(Hk[:, n:], 0.0)


def test_the_barrier_point_functions_without_the_clearances_are_those_of_every_slot_count(
        cell):
    """The point functions the planner compiles (the clearances' terms left to
    ClearanceBarrier) take no workcell: functions with twice the obstacle slots are the same
    functions (the same library key, so the same compiled code from the cache), where the dense
    ones, whose input the workcell is, differ with the slots."""
    from riemannian_planner.compiled.codegen import library_key
    model, clearance, limits, constraints, _ = cell
    system = OptimalControlSystem(model, cost='torque')
    grown = Clearance(clearance.geometry, clearance.scene, clearance.margin,
                      slots=2 * clearance.slots)
    wider = limits.with_clearance(grown)
    assert grown.slots > clearance.slots and wider.constraints(effort=True) == constraints

    def key(lim, clearances):
        point, value = barrier_point_functions(system, lim, constraints, clearances=clearances)
        return library_key({'barrier_point': point, 'barrier_value': value}), point

    (a, pa), (b, _) = key(limits, False), key(wider, False)
    assert a == b and 'scene' not in pa.name_in()
    (c, pc), (d, _) = key(limits, True), key(wider, True)
    assert c != d and pc.name_in()[-1] == 'scene'


def test_the_truncated_barrier_is_c2_convex_and_zero_beyond_its_reach(cell):
    _, clearance, _, _, clear = cell
    barrier = ClearanceBarrier(clearance, clear)
    R = barrier.reach
    assert R == pytest.approx(REACH / SCALE)
    mu_b, delta, rho = 0.3, 0.05, 1e3
    x = np.linspace(-0.2, 1.5 * R, 4001)
    v, d1, d2 = barrier._psi(x, mu_b, delta, rho)
    beyond = x >= R
    assert np.all(v[beyond] == 0) and np.all(d1[beyond] == 0) and np.all(d2[beyond] == 0)
    inside = x < R
    assert np.all(d2[inside] >= 0), 'not convex'
    # continuous with its derivatives at the reach
    e = 1e-7
    vR, d1R, d2R = barrier._psi(np.array([R - e]), mu_b, delta, rho)
    assert abs(vR[0]) < 1e-10 and abs(d1R[0]) < 1e-5 and abs(d2R[0]) < 1e-3
    # its derivatives are its value's (central differences)
    h = 1e-6
    xs = np.array([-0.1, 0.02, delta, 0.3, 0.9 * R])
    vp, vm = barrier._psi(xs + h, mu_b, delta, rho)[0], barrier._psi(xs - h, mu_b, delta, rho)[0]
    _, g1, g2 = barrier._psi(xs, mu_b, delta, rho)
    assert np.allclose((vp - vm) / (2 * h), g1, rtol=1e-5, atol=1e-6)
    d1p, d1m = barrier._psi(xs + h, mu_b, delta, rho)[1], barrier._psi(xs - h, mu_b, delta, rho)[1]
    assert np.allclose((d1p - d1m) / (2 * h), g2, rtol=1e-4, atol=1e-4)
    # the duality-gap bound: lambda x <= mu_b for the logarithm (rho = 0)
    xl = np.linspace(delta, R, 200)
    lam = -barrier._psi(xl, mu_b, delta, 0.0)[1]
    assert np.all(lam * xl <= mu_b * (1 + 1e-12))


def test_the_screen_never_exceeds_a_margin_and_the_sparse_sum_is_the_brute_force_one(cell):
    """At 600 configurations in a workcell of a box, a rotated box, a tilted cylinder and a
    sphere: every obstacle term's screen bound is at or below its exact margin, the self-
    collision terms' are their margins; the truncated barrier's value is the brute-force sum
    over every term's exact margin within the reach, and its gradient in q is its value's."""
    model, clearance, _, constraints, clear = cell
    shared = clearance._shared
    barrier = ClearanceBarrier(clearance, clear)
    N = 600
    Q = _configurations(model, N, 7)
    scene = clearance.parameters(penalty=40.0)
    exact = np.array(shared['function'].map(N)(Q.T, scene)).T            # (N, terms)
    C = np.array(shared['centres'].map(N)(Q.T))
    screen = barrier._screen(C, scene)
    # the NumPy screen is the symbolic one (two writings of the same bounds)
    symbolic = np.array(shared['screen'].map(N)(C, barrier._boxes(scene), scene[-2])).T
    assert np.allclose(screen, symbolic, rtol=1e-12, atol=1e-12)
    obstacle = shared['term_slot'] >= 0
    assert np.all(screen[:, obstacle] <= exact[:, obstacle] + 1e-12)
    assert np.allclose(screen[:, ~obstacle], exact[:, ~obstacle], rtol=0, atol=1e-12)
    near = exact < barrier.reach
    assert 5 < near.sum(axis=1).mean() < 0.5 * exact.shape[1], 'a test of nothing'
    rng = np.random.default_rng(8)
    shrink = rng.uniform(-0.1, 0.05, (len(constraints), N))
    mu_b, delta, rho = 0.2, 0.1, 40.0
    x = exact - shrink[barrier._term_shrink].T
    v, d1, d2 = _barrier_terms(x, mu_b, delta, rho)
    vR, d1R, d2R = _barrier_terms(np.array([barrier.reach]), mu_b, delta, rho)
    h = x - barrier.reach
    brute = np.where(x < barrier.reach, v - vR - d1R * h - 0.5 * d2R * h * h, 0.0).sum(axis=1)
    value = barrier.value(Q, mu_b, delta, shrink, scene)
    assert np.allclose(value, brute, rtol=1e-10, atol=1e-12)
    L, g, _ = barrier.derivatives(Q[:40], mu_b, delta, shrink[:, :40], scene)
    assert np.allclose(L, value[:40], rtol=1e-12)
    e = 1e-6
    for j in range(model.n):
        step = np.zeros(model.n)
        step[j] = e
        fd = (barrier.value(Q[:40] + step, mu_b, delta, shrink[:, :40], scene)
              - barrier.value(Q[:40] - step, mu_b, delta, shrink[:, :40], scene)) / (2 * e)
        assert np.allclose(g[:, j], fd, rtol=1e-5, atol=1e-5 * max(1.0, np.abs(g).max()))


def test_the_c_assembly_is_numpys():
    library = _assembly_library()
    if library is None:
        pytest.skip('no C compiler: NumPy assembles')
    fn = library[0]
    rng = np.random.default_rng(5)
    K, n, spheres, N = 500, 6, 9, 40
    p = np.sort(rng.integers(0, N, K))
    a = rng.integers(0, spheres, K)
    b = np.where(rng.random(K) < 0.4, rng.integers(0, spheres, K), -1)
    ga, gb = rng.normal(size=(K, 3)), np.where((b >= 0)[:, None], rng.normal(size=(K, 3)), 0.0)
    d1, d2 = rng.normal(size=K), rng.random(K)
    Jc = rng.normal(size=(3 * spheres, N * n))
    out_c = [np.zeros((N, n)), np.zeros((N, n, n)), np.zeros((N, 3 * spheres))]
    out_np = [np.zeros((N, n)), np.zeros((N, n, n)), np.zeros((N, 3 * spheres))]
    args = [np.ascontiguousarray(z, dtype=np.int64) for z in (p, a, b)] + [
        np.ascontiguousarray(z, dtype=float) for z in (ga, gb, d1, d2, Jc)]
    fn(K, n, spheres, n * N, *(z.ctypes.data for z in args + out_c))
    _assemble(p, a, b, ga, gb, d1, d2, Jc.reshape(3 * spheres, N, n), *out_np)
    for c, m in zip(out_c, out_np):
        assert np.allclose(c, m, rtol=1e-12, atol=1e-12)


def test_the_c_screen_is_numpys(cell):
    """The screen in C (compiled barriers) gives NumPy's bounds, and its candidates within
    the reach NumPy's, with every slot in use and with an empty one (FAR), at 300
    configurations."""
    if _assembly_library() is None:
        pytest.skip('no C compiler: NumPy screens')
    model, clearance, _, constraints, clear = cell
    Q = _configurations(model, 300, 11)
    C = np.array(clearance._shared['centres'].map(len(Q))(Q.T))
    fewer = clearance.with_scene(Scene([Obstacle.from_dict(o) for o in SCENE[:-1]]))
    assert fewer.same_structure(clearance)   # (the same slots: one of them empty)
    for scene in (clearance.parameters(penalty=40.0), fewer.parameters(penalty=40.0)):
        numpy = ClearanceBarrier(clearance, clear)._screen(C, scene)
        compiled = ClearanceBarrier(clearance, clear, vector=True)
        assert compiled._vector is not None
        in_c = compiled._screen(C, scene)
        assert np.allclose(in_c, numpy, rtol=1e-13, atol=1e-13)
        # the candidates within the reach, less a shift per constraint or per point
        rng = np.random.default_rng(3)
        for shrink in (rng.uniform(-0.1, 0.05, len(constraints)),
                       rng.uniform(-0.1, 0.05, (len(constraints), len(Q)))):
            mine = ClearanceBarrier(clearance, clear)._near(C, scene, shrink, False)
            theirs = compiled._near(C, scene, shrink, False)
            assert len(mine[0]) > 100
            for x, y in zip(mine[:2], theirs[:2]):
                assert np.array_equal(x, y)
            assert np.allclose(mine[2], theirs[2], rtol=1e-12, atol=1e-12)
    assert (numpy >= FAR / SCALE * (1 - 1e-12)).any(), 'no empty slot'
    # a coordinate that is not finite: NaN bounds where NumPy's are (its max keeps a NaN)
    C[1::3, 7] = np.nan   # every sphere's y at point 7
    scene = clearance.parameters(penalty=40.0)
    numpy = ClearanceBarrier(clearance, clear)._screen(C, scene)
    in_c = ClearanceBarrier(clearance, clear, vector=True)._screen(C, scene)
    assert np.isnan(numpy[7]).any()
    assert np.array_equal(np.isnan(in_c), np.isnan(numpy))
    assert np.allclose(in_c, numpy, rtol=1e-13, atol=1e-13, equal_nan=True)
    with pytest.raises(ValueError, match='shift of shape'):
        compiled._candidates(C, scene, np.zeros((5, 3)))


@pytest.mark.parametrize('vector_limit', [Clearance.VECTOR_LIMIT, 0])
def test_margins_and_the_barrier_on_compiled_code_are_those_on_casadis(cell, vector_limit,
                                                                       monkeypatch):
    """The compiled clearance functions (what a plan uses: vector code, or CasADi's C code
    beyond VECTOR_LIMIT) give the interpreted functions' margins and barrier."""
    model, clearance, _, constraints, clear = cell
    monkeypatch.setattr(Clearance, 'VECTOR_LIMIT', vector_limit)
    fresh = Clearance(clearance.geometry, clearance.scene, clearance.margin)   # none built
    Q = _configurations(model, 300, 11)
    before = fresh.margins(Q)
    interpreted = ClearanceBarrier(fresh, clear)
    compiled = ClearanceBarrier(fresh, clear, vector=True)
    assert compiled.compiled and not interpreted.compiled
    assert np.allclose(fresh.margins(Q), before, rtol=1e-12, atol=1e-12)
    shrink, scene = np.zeros(len(constraints)), fresh.parameters(penalty=40.0)
    for x, y in zip(interpreted.derivatives(Q, 0.2, 0.1, shrink, scene),
                    compiled.derivatives(Q, 0.2, 0.1, shrink, scene)):
        assert np.allclose(x, y, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(x).max()))


def test_the_barrier_in_one_c_pass_is_numpys(cell):
    """The one-pass C barrier (what a plan runs: screen, exact margins, truncated barrier,
    chain rule) gives the value, gradient and Hessian of NumPy's writing (the screen, the
    signed distances' CasADi code, _psi, _assemble) at 300 configurations, some of them in
    an obstacle: per-constraint and per-point shrinks, every slot in use or one empty, and a
    NaN configuration's cost is NaN."""
    if _assembly_library() is None:
        pytest.skip('no C compiler: NumPy barriers')
    model, clearance, _, constraints, clear = cell
    Q = _configurations(model, 300, 17)
    fewer = clearance.with_scene(Scene([Obstacle.from_dict(o) for o in SCENE[:-1]]))
    numpy = ClearanceBarrier(clearance, clear, vector=True)
    numpy._library = lambda: None   # (NumPy, with the signed distances' vector code)
    fused = ClearanceBarrier(clearance, clear, vector=True)
    assert fused._fusable()
    rng = np.random.default_rng(5)
    C = numpy._call('centres', len(Q))(Q.T)[0]
    for scene in (clearance.parameters(penalty=40.0), fewer.parameters(penalty=0.0)):
        for shrink in (rng.uniform(-0.1, 0.05, len(constraints)),
                       rng.uniform(-0.1, 0.05, (len(constraints), len(Q)))):
            _, t, x, _ = numpy._near(C, scene, shrink, False)
            assert len(t) > 1000 and (x < 0).any() and (x > 0.05).any()   # in and out
            for mu_b, delta in ((0.2, 0.1), (1e-3, 1e-4)):
                want = numpy.derivatives(Q, mu_b, delta, shrink, scene)
                got = fused.derivatives(Q, mu_b, delta, shrink, scene)
                for w, g in zip(want, got):
                    assert np.allclose(g, w, rtol=1e-11, atol=1e-11 * np.abs(w).max())
                assert np.allclose(fused.value(Q, mu_b, delta, shrink, scene), want[0],
                                   rtol=1e-11, atol=1e-11 * np.abs(want[0]).max())
    Q[4, 2] = np.nan
    scene = clearance.parameters(penalty=40.0)
    L = fused.value(Q, 0.2, 0.1, 0.0, scene)
    assert np.isnan(L[4]) and np.all(np.isfinite(np.delete(L, 4)))
    assert np.isnan(fused.derivatives(Q, 0.2, 0.1, 0.0, scene)[0][4])
    with pytest.raises(ValueError, match='slots'):
        fused.value(Q, 0.2, 0.1, 0.0, scene[:-17])


@pytest.mark.parametrize('threads', [1, 2])
def test_the_direct_method_with_the_sparse_barrier_is_the_dense_one(cell, threads):
    """DirectNewton on the point functions without the clearances plus ClearanceBarrier
    (reach=None) against DirectNewton on the dense point functions: the same costs, gradients
    and banded Hessians (the raw buffers' layouts), two iterates at once, on one thread and on
    two (the clearances then on the second)."""
    from riemannian_planner.direct import DirectNewton
    model, clearance, limits, constraints, clear = cell
    system = OptimalControlSystem(model, cost='torque')
    dense = barrier_point_functions(system, limits, constraints)
    without = barrier_point_functions(system, limits, constraints, clearances=False)
    kw = dict(quadrature_points=3, rule='lobatto', scaled=True, threads=threads)
    a = DirectNewton(system, 8, point_functions=dense, **kw)
    b = DirectNewton(system, 8, point_functions=without,
                     clearance=ClearanceBarrier(clearance, clear, reach=None), **kw)
    rng = np.random.default_rng(2)
    C = _configurations(model, 2, 12)[:, None, :] + 0.2 * rng.normal(size=(2, 8, model.n))
    params = (1.0, 0.0, 0.2, 0.1, rng.uniform(-0.1, 0.05, len(constraints)),
              clearance.parameters(penalty=40.0))
    for x, y in zip(a._derivatives_many(C, 2.0, params), b._derivatives_many(C, 2.0, params)):
        assert np.allclose(x, y, rtol=1e-10, atol=1e-10 * np.abs(x).max())
    assert np.allclose(a._costs(C, 2.0, params), b._costs(C, 2.0, params), rtol=1e-12)
    assert not np.allclose(b._costs(C, 2.0, params),
                           DirectNewton(system, 8, point_functions=without, **kw)._costs(
                               C, 2.0, params)), 'the clearances added nothing'


def test_bad_inputs_of_the_sparse_barrier(cell):
    """A scalar shrink holds for every constraint; a scene vector of another structure is
    refused; a configuration that is not finite gives a cost that is not either."""
    model, clearance, _, constraints, clear = cell
    barrier = ClearanceBarrier(clearance, clear)
    Q = _configurations(model, 5, 13)
    scene = clearance.parameters(penalty=40.0)
    assert np.allclose(barrier.value(Q, 0.2, 0.1, 0.03, scene),
                       barrier.value(Q, 0.2, 0.1, np.full(len(constraints), 0.03), scene))
    with pytest.raises(ValueError, match='slots'):
        barrier.value(Q, 0.2, 0.1, 0.0, scene[:-17])
    Q[2, 1] = np.nan
    L = barrier.value(Q, 0.2, 0.1, 0.0, scene)
    assert np.isnan(L[2]) and np.all(np.isfinite(np.delete(L, 2)))
    assert np.isnan(barrier.derivatives(Q, 0.2, 0.1, 0.0, scene)[0][2])


def test_spheres_near_a_joint_axis_are_centred_on_it_and_still_hold_the_link(cell):
    """onto_joint_axes: a sphere within AXIS of its link's revolute joint axis is moved onto
    the axis and grown by the distance moved (so it holds the sphere it replaces); the others
    are kept. On the UR5 every sphere of wrist_3_link and ee_link is that near the axis of
    wrist_3_joint, so no clearance depends on that joint's angle any more (with the spheres
    as covered, the same 40 turns changed the margins by up to 2.8 mm: a nearly free
    direction the barrier solves crawled along)."""
    model, clearance, *_ = cell
    geometry = clearance.geometry
    red = model.model
    raw = {link: [s for shape in geometry.shapes[link] for s in cover_with_spheres(shape)]
           for link in geometry.links}
    moved = onto_joint_axes(geometry, raw)
    assert {k: len(v) for k, v in moved.items()} == {k: len(v) for k, v in raw.items()}
    count = 0
    for link in geometry.links:
        fr = red.frames[geometry.frames[link]]
        for (c0, r0), (c1, r1) in zip(raw[link], moved[link]):
            # the new sphere holds the old one
            assert np.linalg.norm(c1 - c0) + r0 <= r1 + 1e-12
            if np.allclose(c0, c1) and r0 == r1:
                continue
            count += 1
            assert r1 - r0 <= AXIS + 1e-12
            x = fr.placement.translation + fr.placement.rotation @ c1   # in the joint frame
            axis = np.asarray(red.joints[fr.parentJoint].createData().S).reshape(6, -1)[3:, 0]
            assert np.linalg.norm(np.cross(x, axis)) < 1e-12
    assert count >= 4
    assert all(np.allclose(a[0], b[0]) for a, b in zip(clearance.spheres['wrist_3_link'],
                                                       moved['wrist_3_link']))
    q = _configurations(model, 40, 3)
    turned = q.copy()
    turned[:, 5] += np.random.default_rng(4).uniform(-np.pi, np.pi, len(q))
    assert np.abs(clearance.margins(q) - clearance.margins(turned)).max() < 1e-9
    far = onto_joint_axes(geometry, raw, within=0.0)
    assert all(np.allclose(a[0], b[0]) for k in raw for a, b in zip(raw[k], far[k]))
