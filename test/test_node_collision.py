"""The node among obstacles: the two-link arm (links with collision cylinders) and a disc in its
plane, from the parameters file and through the run-time interface; MoveIt's codes for a start
or goal in collision; refusals with a reason; the log replays the scene."""
import glob
import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import Pose
from sensor_msgs.msg import JointState
from shape_msgs.msg import SolidPrimitive

from riemannian_planner import collision_figures
from riemannian_planner.collision import Obstacle, RobotGeometry, Scene
from riemannian_planner.model import RobotModel
from riemannian_planner_interfaces.msg import CollisionObject
from riemannian_planner_interfaces.srv import ApplyCollisionObjects, ClearScene, PlanTrajectory

from ros_helpers import (ROOT, NodeProcess, connected_client, description_publisher,
                         parameter_setter, ros_client_node, two_link_params, wait_for)
from test_node import NAMES, Q0, QT, call, request

E = PlanTrajectory.Response
# The disc: a cylinder whose axis is the arm's joint axis (y), above the straight motion.
DISC = dict(id='disc', type='cylinder', dimensions=[0.25, 0.4], position=[0.2, 0.0, 1.45],
            orientation=[math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])


def two_link_with_collisions(path):
    """The paper's two-link arm with a cylinder of radius 5 cm around each link, as a file."""
    path.write_text(collision_figures.two_link_with_collisions())
    return str(path)


def _disc_msg(oid='box', pose=(0.2, 0.0, 1.45), op=CollisionObject.ADD, frame='base_link',
              size=(0.3, 0.4, 0.3)):
    msg = CollisionObject(id=oid, operation=op)
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = pose
    msg.pose.orientation.w = 1.0
    msg.primitives = [SolidPrimitive(type=SolidPrimitive.BOX, dimensions=list(size))]
    msg.primitive_poses = [Pose()]
    msg.primitive_poses[0].orientation.w = 1.0
    return msg


def test_a_move_sets_the_object_pose_and_keeps_its_primitives_relative_poses():
    """MoveIt's MOVE gives the object's new pose: the same MOVE twice leaves it where the
    first put it, and a primitive offset from the object keeps its offset (a MOVE used to be
    composed with the ADD's pose: a box moved to a goal's wrist went on past it, and the plan
    went through where the user had put it)."""
    from riemannian_planner.ros.scene import apply_objects
    add = _disc_msg(pose=(0.5, 0.5, 1.0))
    add.primitive_poses[0].position.x = 0.1   # a primitive 0.1 m along the object's x
    scene = apply_objects(Scene(), [add], 'base_link')
    assert np.allclose(scene.obstacles['box'].shapes[0].pose[:3, 3], (0.6, 0.5, 1.0))
    move = _disc_msg(pose=(0.0, -0.6, 0.45), op=CollisionObject.MOVE)
    move.primitives, move.primitive_poses = [], []
    for _ in range(2):
        scene = apply_objects(scene, [move], 'base_link')
        assert np.allclose(scene.obstacles['box'].shapes[0].pose[:3, 3], (0.1, -0.6, 0.45))


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_collision_client', 20 + os.getpid() % 60) as node:
        yield node


@pytest.fixture(scope='module')
def cell(tmp_path_factory, ros):
    d = tmp_path_factory.mktemp('collision')
    urdf = two_link_with_collisions(d / 'two_link.urdf')
    params = two_link_params(d / 'params.yaml', d / 'logs', urdf_path=urdf,
                             workcell_objects=['disc'], search='global')
    import yaml
    data = yaml.safe_load(open(params))
    data['riemannian_planner']['ros__parameters']['workcell'] = {'disc': {
        k: v for k, v in DISC.items() if k != 'id'}}
    yaml.safe_dump(data, open(params, 'w'))
    proc = NodeProcess(params, d / 'node.log')
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    apply = ros.create_client(ApplyCollisionObjects, '/riemannian_planner/apply_collision_objects')
    clear = ros.create_client(ClearScene, '/riemannian_planner/clear_scene')
    assert apply.wait_for_service(timeout_sec=30) and clear.wait_for_service(timeout_sec=30)
    model = RobotModel(urdf)
    yield dict(proc=proc, client=client, apply=apply, clear=clear, dir=d, model=model,
               geometry=RobotGeometry(model))
    proc.kill()


def _clearance(cell, answer, scene):
    pts = answer.trajectory.points
    q = np.array([p.positions for p in pts])
    checker = cell['geometry'].checker(scene, 0.0)
    return min(checker.closest(x).distance for x in q)


def test_plans_around_the_workcell_and_obstacles_change_the_next_plan(cell):
    client = cell['client']
    disc = Scene([Obstacle.from_dict(DISC)])
    first = call(client, request())
    assert first.success, first.message
    assert 'clear of 1 obstacles' in first.message
    assert _clearance(cell, first, disc) >= 0.01 - 1e-6
    # a box added at run time where the first motion went: the next plan goes round it
    q = np.array([p.positions for p in first.trajectory.points])
    tip = np.stack([np.cos(q[:, 0]) + np.cos(q[:, 0] + q[:, 1]),
                    np.sin(q[:, 0]) + np.sin(q[:, 0] + q[:, 1])], axis=1)
    ends = np.array([Q0, QT])
    for frac in (0.5, 0.4, 0.6, 0.3, 0.7):   # on the tip's path, clear of the start and goal
        mid = tip[int(frac * (len(tip) - 1))]
        trial = Scene([Obstacle.from_dict(dict(id='box', type='box', dimensions=[0.1, 0.4, 0.1],
                                               position=[mid[0], 0.0, mid[1]]))])
        if all(cell['geometry'].checker(trial, 0.03).violation(x) is None for x in ends):
            break
    box = _disc_msg(pose=(float(mid[0]), 0.0, float(mid[1])), size=(0.1, 0.4, 0.1))
    out = call(cell['apply'], ApplyCollisionObjects.Request(objects=[box]))
    assert out.success and out.object_count == 2, out.message
    second = call(client, request())
    assert second.success, second.message
    both = Scene([Obstacle.from_dict(DISC), Obstacle.from_dict(dict(
        id='box', type='box', dimensions=[0.1, 0.4, 0.1], position=[mid[0], 0.0, mid[1]]))])
    assert _clearance(cell, second, both) >= 0.01 - 1e-6
    assert abs(second.cost - first.cost) > 1e-3 * first.cost
    # removed again: the first plan comes back
    gone = _disc_msg(op=CollisionObject.REMOVE)
    assert call(cell['apply'], ApplyCollisionObjects.Request(objects=[gone])).success
    third = call(client, request())
    assert third.success and third.cost == pytest.approx(first.cost, rel=1e-6)
    # cleared: the disc (a parameters' object) goes too
    assert call(cell['clear'], ClearScene.Request()).success
    free = call(client, request())
    assert free.success and 'clear of 0 obstacles' in free.message
    assert free.cost <= first.cost * (1 + 1e-9)
    # a request's own obstacle: this request alone
    req = request()
    req.obstacles = [_disc_msg(pose=(float(mid[0]), 0.0, float(mid[1])), size=(0.1, 0.4, 0.1))]
    own = call(client, req)
    assert own.success and 'clear of 1 obstacles' in own.message
    again = call(client, request())
    assert again.cost == pytest.approx(free.cost, rel=1e-6)
    # the disc back, for the tests below
    disc_msg = _disc_msg(oid='disc', pose=tuple(DISC['position']))
    disc_msg.pose.orientation.x, disc_msg.pose.orientation.w = math.sqrt(0.5), math.sqrt(0.5)
    disc_msg.primitives = [SolidPrimitive(type=SolidPrimitive.CYLINDER, dimensions=[0.4, 0.25])]
    assert call(cell['apply'], ApplyCollisionObjects.Request(objects=[disc_msg])).success
    back = call(client, request())
    assert back.cost == pytest.approx(first.cost, rel=1e-6)


def test_start_or_goal_in_collision_gets_moveits_codes(cell):
    client = cell['client']
    inside = [1.434, 0.0]   # the arm stretched through the disc
    disc = Scene([Obstacle.from_dict(DISC)])
    assert cell['geometry'].checker(disc, 0.0).violation(np.array(inside)) is not None
    r = call(client, request(start=JointState(name=NAMES, position=inside)))
    assert not r.success and r.error_code == E.START_STATE_IN_COLLISION
    assert 'disc' in r.message and 'penetrate' in r.message
    r = call(client, request(goal=JointState(name=NAMES, position=inside)))
    assert not r.success and r.error_code == E.GOAL_IN_COLLISION and 'disc' in r.message
    assert call(client, request()).success   # it keeps serving


def test_a_description_without_collision_geometry_is_refused_while_the_scene_holds_objects(
        cell, ros, tmp_path):
    """A robot_state_publisher that republishes the URDF without its <collision> tags must not
    turn the workcell off: the description is refused with its reason and the node keeps the
    model it has (a start inside the disc is still START_STATE_IN_COLLISION). At start-up the
    same description with a workcell fails the configure, naming the objects."""
    from std_msgs.msg import String
    bare = open(os.path.join(ROOT, 'config', 'urdf', 'two_link.urdf')).read()
    assert '<collision' not in bare
    pub = description_publisher(ros)
    try:
        pub.publish(String(data=bare))
        assert wait_for(lambda: 'no <collision> elements' in cell['proc'].output(), 60), \
            cell['proc'].output()
    finally:
        ros.destroy_publisher(pub)   # (latched: it must not reach later nodes)
    inside = JointState(name=NAMES, position=[1.434, 0.0])
    r = call(cell['client'], request(start=inside))
    assert not r.success and r.error_code == E.START_STATE_IN_COLLISION, r.message
    assert call(cell['client'], request()).success
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs',
                             workcell_objects=['disc'])
    import yaml
    data = yaml.safe_load(open(params))
    data['riemannian_planner']['ros__parameters']['workcell'] = {'disc': {
        k: v for k, v in DISC.items() if k != 'id'}}
    yaml.safe_dump(data, open(params, 'w'))
    proc = NodeProcess(params, tmp_path / 'node.log')   # (its autostart configures it)
    try:
        assert wait_for(lambda: 'configure failed' in proc.output(), 60), proc.output()
        assert 'no <collision> elements' in proc.output() and '(disc)' in proc.output()
    finally:
        proc.kill()


@pytest.mark.parametrize('change, reason', [
    (dict(frame='world'), "unknown frame 'world'"),
    (dict(size=(0.2, -0.1, 0.2)), 'positive'),
    (dict(pose=(math.nan, 0.0, 1.0)), 'not finite'),
    (dict(op=CollisionObject.REMOVE, oid='nothing'), "no obstacle 'nothing'"),
])
def test_bad_obstacles_are_refused_with_a_reason(cell, change, reason):
    kwargs = dict(oid='bad')
    kwargs.update(change)
    out = call(cell['apply'], ApplyCollisionObjects.Request(objects=[_disc_msg(**kwargs)]))
    assert not out.success and reason in out.message, out.message
    assert out.object_count == 1    # the scene is as it was
    msg = _disc_msg(oid='weird')
    msg.primitives[0].type = SolidPrimitive.CONE
    msg.primitives[0].dimensions = [0.1, 0.1]
    out = call(cell['apply'], ApplyCollisionObjects.Request(objects=[msg]))
    assert not out.success and 'BOX, SPHERE and CYLINDER' in out.message
    r = call(cell['client'], request())
    assert r.success


def test_a_request_with_a_bad_obstacle_is_refused_and_the_log_replays_the_refusal(cell):
    """A request's own obstacle with a NaN pose is refused; its log records the refusal, so
    that the replay (below) answers as the node did (the obstacles used to be logged as none,
    and the replay planned it: 'success changed')."""
    req = request()
    req.obstacles = [_disc_msg(oid='nan', pose=(math.nan, 0.0, 1.0))]
    r = call(cell['client'], req)
    assert not r.success and 'not finite' in r.message, r.message


def test_a_plan_after_a_run_time_change_of_the_cost_replays_with_that_cost(cell, ros):
    """A request with no cost takes the node's, changed at run time: its log records the
    settings in force, and the replay (below) plans with them (it used to take the logged
    parameters' cost: 'cost changed')."""
    set_param = parameter_setter(ros, 30)

    torque = call(cell['client'], request())
    set_param('cost', 'acceleration')
    try:
        r = call(cell['client'], request())
        assert r.success, r.message
        assert abs(r.cost - torque.cost) > 1e-3 * abs(torque.cost)
    finally:
        set_param('cost', 'torque')


def test_the_log_replays_the_scene(cell):
    files = sorted(glob.glob(str(cell['dir'] / 'logs' / '*.mcap')))
    assert files
    cell['proc'].kill()
    out = subprocess.run([os.path.join(sys.prefix, 'bin', 'riemannian-replay'), *files],
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stdout + out.stderr
    assert ' 0 failed' in out.stdout and ' passed' in out.stdout, out.stdout


def _box_on_the_path(geometry, q):
    """A box (Scene, and its ADD message) where the two-link arm's tip goes along q, clear of
    the start and goal."""
    tip = np.stack([np.cos(q[:, 0]) + np.cos(q[:, 0] + q[:, 1]),
                    np.sin(q[:, 0]) + np.sin(q[:, 0] + q[:, 1])], axis=1)
    for frac in (0.5, 0.4, 0.6, 0.3, 0.7):
        mid = tip[int(frac * (len(tip) - 1))]
        box = Scene([Obstacle.from_dict(dict(id='box', type='box', dimensions=[0.1, 0.4, 0.1],
                                             position=[mid[0], 0.0, mid[1]]))])
        if all(geometry.checker(box, 0.03).violation(np.array(x)) is None for x in (Q0, QT)):
            break
    return box, _disc_msg(pose=(float(mid[0]), 0.0, float(mid[1])), size=(0.1, 0.4, 0.1))


def test_a_plan_the_scene_changed_under_is_checked_again_and_never_sent_through_it(tmp_path,
                                                                                   ros):
    """A scene change applies from the next plan; a plan that was running when a box was
    added on its path is checked again against the scene in force before it goes out:
    answered MOTION_PLAN_INVALIDATED_BY_ENVIRONMENT_CHANGE (MoveIt's -3), naming the bodies,
    with no trajectory, on the service; a topic goal is planned again in the new scene and its
    trajectory goes round the box. Every plan takes 2 s longer here (fault injection), so the
    box surely arrives while the plan runs. And a box that arrives while a new robot
    description's planner waits to be installed is held by it."""
    from trajectory_msgs.msg import JointTrajectory

    from riemannian_planner_interfaces.msg import PlanStatus
    urdf = two_link_with_collisions(tmp_path / 'two_link.urdf')
    # (a time limit of 15 s: the topic goal's replan, a search for the shortest duration
    # round the box, took over 30 s in a CI run; it must answer within the test's wait)
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', urdf_path=urdf,
                             time_limit=15.0)
    proc = NodeProcess(params, tmp_path / 'node.log',
                       env={'RIEMANNIAN_PLANNER_FAULTS': 'plan_delay=2;model_delay=2'})
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        apply = ros.create_client(ApplyCollisionObjects,
                                  '/riemannian_planner/apply_collision_objects')
        clear = ros.create_client(ClearScene, '/riemannian_planner/clear_scene')
        assert apply.wait_for_service(timeout_sec=30) and clear.wait_for_service(timeout_sec=30)
        statuses, trajectories = [], []
        ros.create_subscription(PlanStatus, '/riemannian_planner/status', statuses.append, 50)
        ros.create_subscription(JointTrajectory, '/riemannian_planner/trajectory',
                                trajectories.append, 50)
        geometry = RobotGeometry(RobotModel(urdf))
        first = call(client, request())
        assert first.success, first.message
        box, msg = _box_on_the_path(geometry, np.array([p.positions
                                                        for p in first.trajectory.points]))
        # the service: the box arrives 0.5 s into the plan
        pending = client.call_async(request())
        time.sleep(0.5)
        assert call(apply, ApplyCollisionObjects.Request(objects=[msg])).success
        assert wait_for(pending.done, 60)
        out = pending.result()
        assert not out.success
        assert out.error_code == E.MOTION_PLAN_INVALIDATED_BY_ENVIRONMENT_CHANGE, out.message
        assert 'scene changed' in out.message and 'box' in out.message, out.message
        assert not out.trajectory.points
        again = call(client, request())
        assert again.success and geometry.checker(box, 0.01 - 1e-6).check(
            np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in again.trajectory.points]),
            np.array([p.positions for p in again.trajectory.points])) is None
        # a topic goal (planned for the shortest duration: another motion): planned once in
        # the empty scene to find its path, then again with a box added on it meanwhile
        assert call(clear, ClearScene.Request()).success
        js_pub = ros.create_publisher(JointState, '/joint_states', 10)
        goal_pub = ros.create_publisher(JointState, '/riemannian_planner/goal', 10)
        stop = threading.Event()

        def publish_states():
            while not stop.is_set():
                js_pub.publish(JointState(name=NAMES, position=Q0))
                time.sleep(0.02)
        th = threading.Thread(target=publish_states, daemon=True)
        th.start()
        try:
            time.sleep(1.0)
            goal_pub.publish(JointState(name=NAMES, position=QT))
            assert wait_for(lambda: trajectories, 30)
            box, msg = _box_on_the_path(geometry, np.array(
                [p.positions for p in trajectories[0].points]))
            seen = len(statuses)
            goal_pub.publish(JointState(name=NAMES, position=QT))
            time.sleep(0.5)
            assert call(apply, ApplyCollisionObjects.Request(objects=[msg])).success
            assert wait_for(lambda: len([s for s in statuses[seen:]
                                         if s.source == 'topic']) >= 2, 60), \
                [(s.error_code, s.message) for s in statuses[seen:]]
        finally:
            stop.set()
            th.join()
        topic = [s for s in statuses[seen:] if s.source == 'topic']
        assert topic[0].error_code == E.MOTION_PLAN_INVALIDATED_BY_ENVIRONMENT_CHANGE, \
            topic[0].message
        assert 'plans this topic goal again' in topic[0].message
        # The replan: a trajectory clear of the box, or (the time limit) none; the
        # invalidated plan was never published either way.
        assert topic[1].success or topic[1].error_code == E.TIMED_OUT, topic[1].message
        time.sleep(0.5)
        assert len(trajectories) == (2 if topic[1].success else 1)
        if topic[1].success:
            tr = trajectories[1]
            t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                          for p in tr.points])
            assert geometry.checker(box, 0.01 - 1e-6).check(
                t, np.array([p.positions for p in tr.points])) is None
        # A new robot description whose planner was built before a box arrived: installed,
        # it holds the box (the change had gone to the old planner, and the new one planned
        # without it until the next change).
        from std_msgs.msg import String
        assert call(clear, ClearScene.Request()).success
        pub = description_publisher(ros)
        try:
            pub.publish(String(data=open(urdf).read() + '\n'))
            assert wait_for(lambda: 'the built model waits' in proc.output(), 60), \
                proc.output()
            assert call(apply, ApplyCollisionObjects.Request(objects=[msg])).success
            assert wait_for(lambda: 'new robot_description: 2 planning joints' in
                            proc.output(), 30), proc.output()
        finally:
            ros.destroy_publisher(pub)   # (latched: it must not reach later nodes)
        after = call(client, request())
        assert after.success and 'clear of 1 obstacles' in after.message, after.message
    finally:
        proc.kill()
