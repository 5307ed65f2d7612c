"""Collision geometry, the workcell and clearances (riemannian_planner.collision, .clearance).

Cross-checks: the optimiser's sphere clearances against coal's exact distances on
example-robot-data's UR5 meshes; coal's boolean test with a security margin against its
distances; the trajectory check's step rule against a dense brute-force check; mesh loading
confined to the directories a user allows, observed by an audit hook on open().
"""
import math
import os
import sys

import numpy as np
import pytest

from riemannian_planner.clearance import SCALE, Clearance, cover_with_spheres
from riemannian_planner.collision import (MeshResolver, Obstacle, RobotGeometry, Scene, Shape,
                                          pose_matrix, read_collision_shapes, read_srdf_disabled,
                                          robot_geometry)
from riemannian_planner.exceptions import InvalidRequest, ModelError
from riemannian_planner.model import RobotModel, bundled_srdf, bundled_urdf

import example_robot_data  # noqa: F401 - the package whose share/ holds the UR5 meshes

SHARE = os.path.join(os.path.dirname(example_robot_data.__file__), '..', '..', '..', '..',
                     'share')
SHARE = os.path.realpath(SHARE)
ERD = os.path.join(SHARE, 'example-robot-data', 'robots', 'ur_description')
ERD_URDF = os.path.join(ERD, 'urdf', 'ur5_robot.urdf')
ERD_SRDF = os.path.join(ERD, 'srdf', 'ur5.srdf')
ARM = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']


@pytest.fixture(scope='module')
def erd_ur5():
    model = RobotModel(ERD_URDF, joints=ARM)
    return model, RobotGeometry(model, srdf=ERD_SRDF, resolver=MeshResolver('', [SHARE]))


def _opened():
    """Paths passed to open() while the returned list is live (an audit hook: a read that
    file modes cannot hide, even from root)."""
    seen = []
    _opened.sinks.append(seen)
    return seen


_opened.sinks = []


def _hook(event, args):
    if event == 'open' and _opened.sinks:
        for sink in _opened.sinks:
            sink.append(str(args[0]))


sys.addaudithook(_hook)


def test_erd_ur5_shapes_pairs_and_srdf(erd_ur5):
    model, geom = erd_ur5
    assert 'upper_arm_link' in geom.links and geom.shapes['upper_arm_link'][0].kind == 'mesh'
    pairs = {frozenset(p) for p in geom.pairs}
    disabled = read_srdf_disabled(ERD_SRDF)
    assert disabled and not pairs & disabled
    # adjacent links are never a pair; links rigid on the same joint neither
    assert frozenset(('upper_arm_link', 'forearm_link')) not in pairs
    assert frozenset(('wrist_1_link', 'wrist_3_link')) not in pairs   # both on the elbow here
    assert frozenset(('base_link', 'forearm_link')) in pairs
    assert 'base_link' not in geom.moving


def test_meshes_only_from_allowed_places(tmp_path):
    pkg = tmp_path / 'share' / 'mypkg' / 'meshes'
    pkg.mkdir(parents=True)
    good = pkg / 'm.stl'
    good.write_bytes(open(os.path.join(ERD, 'meshes', 'ur5', 'collision', 'wrist1.stl'),
                          'rb').read())
    secret = tmp_path / 'secret.stl'
    secret.write_bytes(good.read_bytes())
    (tmp_path / 'robot').mkdir()
    resolver = MeshResolver(str(tmp_path / 'robot'), [str(tmp_path / 'share')])
    seen = _opened()
    try:
        v, f = resolver.load('package://mypkg/meshes/m.stl')
        assert len(f) > 10
        for name, why in (('package://mypkg/../../secret.stl', 'not found'),
                          ('package://other/m.stl', 'not found'),
                          (str(secret), 'only package://'),
                          ('file://' + str(secret), 'only package://'),
                          ('../secret.stl', 'outside'),
                          ('https://example.com/m.stl', 'only package://')):
            with pytest.raises(ModelError, match=why) as err:
                resolver.load(name)
            assert name in str(err.value)
        assert not [p for p in seen if 'secret' in p], seen
    finally:
        _opened.sinks.remove(seen)
    bad = pkg / 'bad.stl'
    bad.write_bytes(b'solid nonsense\n this is not an stl file \n')
    with pytest.raises(ModelError, match='bad.stl'):
        resolver.load('package://mypkg/meshes/bad.stl')
    (pkg / 'm.dae').write_text('<COLLADA/>')
    with pytest.raises(ModelError, match='not read'):
        resolver.load('package://mypkg/meshes/m.dae')
    import riemannian_planner.collision as col
    old = col.MAX_MESH_BYTES
    col.MAX_MESH_BYTES = 100
    try:
        with pytest.raises(ModelError, match='bytes'):
            resolver.load('package://mypkg/meshes/m.stl')
    finally:
        col.MAX_MESH_BYTES = old


def test_a_urdf_without_allowed_directories_reads_no_mesh():
    seen = _opened()
    try:
        with pytest.raises(ModelError, match='ur5/collision/base.stl'):
            RobotGeometry(RobotModel(ERD_URDF, joints=ARM))
    finally:
        _opened.sinks.remove(seen)
    assert not [p for p in seen if p.endswith('.stl')]


def test_srdf_refusals():
    model = RobotModel(bundled_urdf('ur5'))
    with pytest.raises(ModelError, match='unknown links'):
        RobotGeometry(model, srdf='<robot><disable_collisions link1="base_link" '
                                  'link2="nope"/></robot>')
    with pytest.raises(ModelError, match='DOCTYPE'):
        read_srdf_disabled('<!DOCTYPE x [<!ENTITY a "b">]><robot/>')
    with pytest.raises(ModelError, match='not found'):
        read_srdf_disabled('/nonexistent/robot.srdf')


@pytest.mark.parametrize('bad, match', [
    (dict(id='a', type='box', dimensions=[1, 1, -1], position=[0, 0, 0]), 'positive'),
    (dict(id='a', type='box', dimensions=[1, 1, 1], position=[0, math.nan, 0]), 'not finite'),
    (dict(id='a', type='cone', dimensions=[1, 1], position=[0, 0, 0]), 'unknown shape'),
    (dict(id='a', type='sphere', dimensions=[0.1], orientation=[0, 0, 0, 0]),
     "obstacle 'a': orientation .* is not a rotation quaternion"),
    (dict(id='far', type='box', dimensions=[0.1] * 3, position=[1e308, 0, 0]), 'farther than'),
    (dict(id='far', type='box', dimensions=[0.1] * 3, position=[1e154, 1e154, 0]),
     'farther than'),
    (dict(id='far', type='box', dimensions=[0.1] * 3, position=[0, 0, 1001.0]),
     'farther than 1000 m'),
    (dict(id='a', type='sphere', dimensions=[0.1, 0.2]), '1 dimensions'),
    (dict(id='', type='sphere', dimensions=[0.1]), 'non-empty id'),
])
def test_obstacles_refused_with_a_reason(bad, match):
    with pytest.raises(InvalidRequest, match=match):
        Obstacle.from_dict(bad)


def test_scene_operations_and_bound():
    s = Scene(max_objects=2)
    s.add(Obstacle.from_dict(dict(id='a', type='sphere', dimensions=[0.1])))
    s.add(Obstacle.from_dict(dict(id='b', type='sphere', dimensions=[0.1])))
    s.add(Obstacle.from_dict(dict(id='a', type='sphere', dimensions=[0.2])))  # replaces
    with pytest.raises(InvalidRequest, match='max_scene_objects'):
        s.add(Obstacle.from_dict(dict(id='c', type='sphere', dimensions=[0.1])))
    s.move('a', pose_matrix((1, 2, 3)))
    assert np.allclose(s.obstacles['a'].shapes[0].pose[:3, 3], (1, 2, 3))
    # a MOVE sets the object's pose: the same MOVE again leaves it there (it used to be
    # composed with the last, and the box went on to (2, 4, 6): plans through the box)
    s.move('a', pose_matrix((1, 2, 3)))
    assert np.allclose(s.obstacles['a'].shapes[0].pose[:3, 3], (1, 2, 3))
    # an object of one shape away from the origin (a parameters file's): moved to the pose
    # given, not by it
    away = Scene([Obstacle.from_dict(dict(id='p', type='sphere', dimensions=[0.1],
                                          position=[0.5, 0.0, 0.0]))])
    away.move('p', pose_matrix((0.6, 0.0, 0.0)))
    assert np.allclose(away.obstacles['p'].shapes[0].pose[:3, 3], (0.6, 0.0, 0.0))
    with pytest.raises(InvalidRequest, match="no obstacle 'zz'"):
        s.remove('zz')
    s.remove('a')
    assert list(s.obstacles) == ['b']
    again = Scene.from_list(s.to_list())
    assert again.to_list() == s.to_list()


def test_the_scene_bounds_its_shapes_as_its_objects():
    """max_scene_objects bounds the primitives too (the optimiser takes one slot per shape):
    an object of many primitives counts as many."""
    def spheres(oid, count):
        return Obstacle.from_dict(dict(id=oid, shapes=[
            dict(type='sphere', dimensions=[0.01], position=[5.0, 0.1 * k, 0.0])
            for k in range(count)]))
    s = Scene(max_objects=4)
    s.add(spheres('a', 3))
    with pytest.raises(InvalidRequest, match="'b' would bring the scene to 5 shapes"):
        s.add(spheres('b', 2))
    s.add(spheres('a', 4))      # a replacement counts without the object it replaces
    with pytest.raises(InvalidRequest, match='max_scene_shapes|max_scene_objects'):
        Scene([spheres('big', 5)], max_objects=4)
    # a request's own obstacles come on top of a full workcell (the planner bounds them by
    # its functions' slots) ...
    assert len(s.merged([spheres('own', 2)]).shapes) == 6
    # ... and they are bounded as the workcell is: at most max_objects shapes (500 boxes
    # used to be taken, functions with room for them built, and kept for the plans after)
    assert len(s.merged([spheres('own', 4)]).shapes) == 8
    with pytest.raises(InvalidRequest, match='carries 5 obstacle shapes.*max_scene_objects'):
        s.merged([spheres('own', 2), spheres('more', 3)])


def test_messages_name_the_object_and_a_request_obstacle_must_be_an_add():
    from geometry_msgs.msg import Pose
    from shape_msgs.msg import SolidPrimitive
    from riemannian_planner.ros.scene import apply_objects, request_obstacle
    from riemannian_planner_interfaces.msg import CollisionObject

    def message(oid, op=CollisionObject.ADD, w=1.0, primitive_w=1.0):
        msg = CollisionObject(id=oid, operation=op)
        msg.header.frame_id = 'base_link'
        msg.pose.orientation.w = w
        msg.primitives = [SolidPrimitive(type=SolidPrimitive.BOX, dimensions=[0.1] * 3)]
        msg.primitive_poses = [Pose()]
        msg.primitive_poses[0].orientation.w = primitive_w
        return msg
    with pytest.raises(InvalidRequest, match="obstacle 'q0': orientation"):
        apply_objects(Scene(), [message('q0', w=0.0)], 'base_link')
    with pytest.raises(InvalidRequest, match="obstacle 'q1' primitive 0: orientation"):
        apply_objects(Scene(), [message('q1', primitive_w=math.nan)], 'base_link')
    # A call of 33 objects to a scene of 4 (at most 32): the scene held 4, not 32 (the
    # count part way through the call, which a hostile user read as the scene's).
    scene = apply_objects(Scene(max_objects=32), [message(f'w{k}') for k in range(4)],
                          'base_link')
    with pytest.raises(InvalidRequest, match=r"this call of 33 objects would bring the scene "
                                             r"of 4 objects beyond 32 .*'o28'.*none applied"):
        apply_objects(scene, [message(f'o{k}') for k in range(33)], 'base_link')
    assert sorted(scene.obstacles) == ['w0', 'w1', 'w2', 'w3']   # all or none
    # A REMOVE of an unknown id after an ADD in the same call: the scene named is the one
    # in force (it listed the call's own 'f', which was not applied either).
    with pytest.raises(InvalidRequest, match=r"no obstacle 'zz' to remove in the scene of "
                                             r"\['w0', 'w1', 'w2', 'w3'\] or among this call's "
                                             r"earlier objects; .*none applied"):
        apply_objects(scene, [message('f'), message('zz', op=CollisionObject.REMOVE)],
                      'base_link')
    bad = message('a')
    bad.primitives[0].dimensions = [0.1, 0.0, 0.1]
    with pytest.raises(InvalidRequest, match="^obstacle 'a' primitive 0: the box dimensions"):
        apply_objects(scene, [bad], 'base_link')
    assert request_obstacle(message('ok'), 'base_link').id == 'ok'
    for op in (CollisionObject.REMOVE, CollisionObject.MOVE, 7):
        with pytest.raises(InvalidRequest, match="request obstacle 'r': operation"):
            request_obstacle(message('r', op=op), 'base_link')


def test_sphere_cover_holds_each_shape():
    """Points on the surface of a box and a cylinder (where a contact begins) lie in some
    sphere of the cover."""
    rng = np.random.default_rng(0)
    for shape in (Shape('box', (0.4, 0.1, 0.05), pose_matrix((0.1, 0, 0), rpy=(0.3, 0, 1))),
                  Shape('cylinder', (0.05, 0.6), pose_matrix((0, 0.2, 0), rpy=(1.2, 0, 0)))):
        spheres = cover_with_spheres(shape)
        u = rng.uniform(-1.0, 1.0, (6000, 3))
        if shape.kind == 'box':
            face = rng.integers(0, 3, len(u))
            u[np.arange(len(u)), face] = np.sign(u[np.arange(len(u)), face])
            local = u * np.asarray(shape.size) / 2
        else:
            r, h = shape.size
            ang = rng.uniform(0, 2 * np.pi, len(u))
            side = rng.random(len(u)) < 0.8
            rad = np.where(side, r, r * np.sqrt(rng.random(len(u))))
            z = np.where(side, u[:, 2] * h / 2, np.sign(u[:, 2]) * h / 2)
            local = np.stack([rad * np.cos(ang), rad * np.sin(ang), z], axis=1)
        pts = local @ shape.pose[:3, :3].T + shape.pose[:3, 3]
        covered = np.zeros(len(pts), bool)
        for c, rad in spheres:
            covered |= np.linalg.norm(pts - c, axis=1) <= rad + 1e-9
        assert covered.all(), (shape.kind, (~covered).sum())
        assert len(spheres) > 1


def test_sphere_clearances_never_above_coal_distances(erd_ur5):
    """The optimiser's clearances (spheres around the meshes) against coal's exact distances:
    where coal finds two bodies apart, the spheres never find them further apart (by more
    than 1 mm); and they are not absurdly conservative."""
    model, geom = erd_ur5
    scene = Scene([Obstacle.from_dict(dict(id='table', type='box', dimensions=[2, 2, 0.1],
                                           position=[0, 0, -0.06])),
                   Obstacle.from_dict(dict(id='ball', type='sphere', dimensions=[0.1],
                                           position=[0.4, 0.2, 0.3])),
                   Obstacle.from_dict(dict(id='post', type='cylinder', dimensions=[0.05, 0.6],
                                           position=[-0.3, 0.3, 0.3]))])
    clearance = Clearance(geom, scene, 0.0)
    checker = geom.checker(scene, 0.0)
    rng = np.random.default_rng(1)
    Q = rng.uniform(-math.pi, math.pi, (300, model.n))
    G = clearance.margins(Q) * SCALE
    names = [(checker._body[p.first], checker._body[p.second])
             for p in checker.geometry_model.collisionPairs]
    slack = []
    for i, q in enumerate(Q):
        exact = {}
        for (a, b), d in zip(names, checker.distances(q)):
            key = f'{a}/scene' if b in scene.obstacles else f'{a}/{b}'
            exact[key] = min(exact.get(key, np.inf), d)
        for j, name in enumerate(clearance.names):
            # (sphere pairs of two links never within 5 cm of each other are not terms)
            if 1e-4 < exact[name] < 0.05:
                assert G[i, j] <= exact[name] + 1e-3, (name, G[i, j], exact[name])
                if exact[name] < 0.1:
                    slack.append(exact[name] - G[i, j])
    assert np.median(slack) < 0.05


def test_security_margin_collisions_agree_with_distances(erd_ur5):
    model, geom = erd_ur5
    scene = Scene([Obstacle.from_dict(dict(id='table', type='box', dimensions=[2, 2, 0.1],
                                           position=[0, 0, -0.06]))])
    checker = geom.checker(scene, 0.02)
    rng = np.random.default_rng(2)
    for q in rng.uniform(-math.pi, math.pi, (100, model.n)):
        d = checker.distances(q)
        c = checker.violation(q)
        assert (c is None) == (d.min() >= 0.02)
        if c is not None:
            assert c.distance == pytest.approx(d.min(), abs=1e-9)


def test_a_stricter_check_holds_each_pair_its_own_distance(erd_ur5):
    """CollisionChecker.stricter: each pair held its own distance beyond the margin, against
    the pairs' exact distances (the follow's check of a motion that rides its clearance)."""
    model, geom = erd_ur5
    scene = Scene([Obstacle.from_dict(dict(id='table', type='box', dimensions=[2, 2, 0.1],
                                           position=[0, 0, -0.06]))])
    checker = geom.checker(scene, 0.02)
    rng = np.random.default_rng(3)
    extra = rng.uniform(0.0, 0.05, checker.pair_count)
    strict = checker.stricter(extra)
    flagged = 0
    for q in rng.uniform(-math.pi, math.pi, (100, model.n)):
        d = checker.distances(q)
        c = strict.violation(q)
        short = d < 0.02 + extra
        assert (c is None) == (not short.any())
        if c is not None:
            flagged += checker.violation(q) is None
            # the pair most short of its own distance, which it names
            k = int(np.argmin(d - 0.02 - extra))
            assert c.distance == pytest.approx(d[k], abs=1e-9)
            assert c.required == pytest.approx(0.02 + extra[k])
    assert flagged > 0   # configurations the margin alone passes
    # the original keeps its margin; one value per pair, none negative
    assert all((checker.violation(q) is None) == (checker.distances(q).min() >= 0.02)
               for q in rng.uniform(-math.pi, math.pi, (20, model.n)))
    with pytest.raises(ValueError, match='per pair'):
        checker.stricter(extra[:-1])
    with pytest.raises(ValueError, match='per pair'):
        checker.stricter(-extra)


def test_distances_screened_on_the_hulls_agree_with_the_meshes_below_the_screen(erd_ur5):
    """constraint_distances(within=w): a pair whose convex hulls are w apart is not measured
    on its meshes. Below w every constraint's distance is the meshes', and none is above
    (to GJK's tolerance on the hulls: a hull's distance came out up to 0.5 um above its
    mesh's)."""
    model, geom = erd_ur5
    scene = Scene([Obstacle.from_dict(dict(id='table', type='box', dimensions=[2, 2, 0.1],
                                           position=[0, 0, -0.06])),
                   Obstacle.from_dict(dict(id='box', type='box', dimensions=[0.2, 0.2, 0.3],
                                           position=[0.45, 0.0, 0.1]))])
    checker = geom.checker(scene, 0.01)
    names = sorted({f'{lk}/scene' for lk in geom.moving} | {f'{a}/{b}' for a, b in geom.pairs})
    q = np.random.default_rng(4).uniform(-math.pi, math.pi, (60, model.n))
    full = checker.constraint_distances(q, names)
    for w in (0.02, np.linspace(0.0, 0.1, len(names))):
        screened = checker.constraint_distances(q, names, within=w)
        limit = np.broadcast_to(w, full.shape)
        np.testing.assert_allclose(np.minimum(screened, limit), np.minimum(full, limit),
                                   rtol=0, atol=2e-6)
        assert np.all(screened <= full + 2e-6)
    # screened pairs do occur (the box is far from most configurations' links)
    assert np.any(checker.constraint_distances(q, names, within=0.02) < full - 1e-6)


def test_trajectory_check_finds_a_pass_between_far_samples(erd_ur5):
    """Two samples on either side of a post: the step rule checks the motion between them."""
    model, geom = erd_ur5
    scene = Scene([Obstacle.from_dict(dict(id='post', type='cylinder', dimensions=[0.04, 2.0],
                                           position=[0.0, 0.55, 0.5]))])
    checker = geom.checker(scene, 0.01)
    q0, q1 = np.array([-0.5, -1.0, 0.8]), np.array([2.5, -1.0, 0.8])
    assert checker.violation(q0) is None and checker.violation(q1) is None
    contact = checker.check(np.array([0.0, 1.0]), np.vstack([q0, q1]))
    assert contact is not None and contact.body_b == 'post' and 0 < contact.time < 1
    # brute force agrees that the straight motion hits the post
    dense = np.linspace(q0, q1, 2000)
    assert any(checker.violation(q) is not None for q in dense)


def test_trajectory_check_of_a_curved_motion_agrees_with_brute_force(erd_ur5):
    """A curved motion sampled coarsely, its configurations in between from ``interpolate``:
    the first contact is the brute-force check's first (to its step), the motion between the
    checked configurations is within STEP, and ``interpolate`` is called once per refinement
    round, not once per segment."""
    model, geom = erd_ur5
    scene = Scene([Obstacle.from_dict(dict(id='post', type='cylinder', dimensions=[0.04, 2.0],
                                           position=[0.0, 0.55, 0.5]))])
    checker = geom.checker(scene, 0.01)

    def path(t):
        t = np.atleast_1d(t)[:, None]
        return np.hstack([-0.5 + 3.0 * t, -1.0 + 0.3 * np.sin(3 * t), 0.8 + 0.2 * t ** 2])

    calls = []

    def interpolate(times):
        calls.append(len(times))
        return path(times)

    t = np.linspace(0.0, 1.0, 6)
    contact = checker.check(t, path(t), interpolate)
    fine = np.linspace(0.0, 1.0, 20001)
    first = next(tt for tt, q in zip(fine, path(fine)) if checker.violation(q) is not None)
    assert contact is not None and contact.body_b == 'post'
    assert abs(contact.time - first) < 0.01 and len(calls) <= 3
    # nothing in the way: every configuration checked, none more than STEP from the next
    free = geom.checker(Scene(), 0.01)
    calls.clear()
    assert free.check(t, path(t), interpolate) is None and len(calls) <= 3
    calls.clear()
    times, rows, sample = free._dense(t, path(t), interpolate)
    assert np.all(np.diff(times) > 0) and np.max(free._motion_bound(rows)) <= \
        free.STEP * 1.0001 and len(calls) <= 3
    assert np.array_equal(times[sample], t) and np.array_equal(rows[sample], path(t))


def test_bundled_ur5_has_collision_geometry():
    model = RobotModel(bundled_urdf('ur5'))
    geom = robot_geometry(model, bundled_srdf('ur5'))
    assert set(geom.links) >= {'base_link', 'upper_arm_link', 'forearm_link', 'wrist_3_link'}
    checker = geom.checker(Scene(), 0.01)
    # the home poses are clear of self-collision
    for q in (np.zeros(6), np.array([0, -1.57, 0, -1.57, 0, 0])):
        assert checker.violation(q) is None
    # a folded elbow is not
    assert checker.violation(np.array([0, -1.0, 3.0, 0, 0, 0])) is not None
    shapes = read_collision_shapes(model.urdf_text, MeshResolver())
    assert all(s.kind == 'cylinder' for v in shapes.values() for s in v)


def test_a_requests_obstacles_add_to_the_workcell_and_never_replace_its_objects():
    """A request obstacle named as a workcell object was planned instead of it (a 1 cm sphere
    far away for the box the arm then went 176 mm into: found by a hostile-user run)."""
    box = Obstacle.from_dict(dict(id='box', type='box', dimensions=[0.2, 0.2, 0.2],
                                  position=[0.4, 0.0, 0.3]))
    far = Obstacle.from_dict(dict(id='box', type='sphere', dimensions=[0.01],
                                  position=[3.0, 3.0, 3.0]))
    cell = Scene([box])
    with pytest.raises(InvalidRequest, match="'box' has the id of an object already in the "
                                             "workcell") as info:
        cell.merged([far])
    assert info.value.field == 'obstacles'
    with pytest.raises(InvalidRequest, match="already in the request's obstacles"):
        Scene().merged([far, far])
    other = Obstacle.from_dict(dict(id='cup', type='sphere', dimensions=[0.05]))
    merged = cell.merged(o for o in [other])   # any iterable, a generator too
    assert sorted(merged.obstacles) == ['box', 'cup'] and sorted(cell.obstacles) == ['box']
