"""The plan log on its own: schemas, an unwritable directory, recovery of unfinished files."""
import shutil
import time

from sensor_msgs.msg import JointState

from riemannian_planner.ros.recording import (PlanLog, is_finished, message_definition, recover)
from riemannian_planner.ros.replay import read_log


def test_definitions_carry_their_dependencies():
    text = message_definition('trajectory_msgs/msg/JointTrajectory')
    assert 'JointTrajectoryPoint[] points' in text
    for dep in ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time',
                'trajectory_msgs/msg/JointTrajectoryPoint', 'builtin_interfaces/msg/Duration'):
        assert '=' * 80 + f'\nMSG: {dep}\n' in text
    ev = message_definition('riemannian_planner_interfaces/srv/PlanTrajectory_Event')
    assert ev.startswith('service_msgs/ServiceEventInfo info\n')
    assert 'MSG: riemannian_planner_interfaces/srv/PlanTrajectory_Request' in ev
    assert 'MSG: riemannian_planner_interfaces/srv/PlanTrajectory_Response' in ev


def _records(k):
    js = JointState(name=['a'], position=[float(k)])
    return [('/joint_states', 'sensor_msgs/msg/JointState', js, time.time_ns())]


def test_unwritable_directory_reports_once_and_resumes(tmp_path):
    blocker = tmp_path / 'logs'
    blocker.write_text('a file where the folder should be')
    reports = []
    log = PlanLog(str(blocker), 'n', 10 ** 7, report=reports.append)
    assert not log.write_plan(_records(1))
    assert not log.write_plan(_records(2))
    assert len(reports) == 1 and 'logging stopped' in reports[0]
    blocker.unlink()
    log._retry_at = 0.0  # (the log retries after a second; do not wait in the test)
    assert log.write_plan(_records(3))
    assert len(reports) == 2 and 'resumed' in reports[1]
    log.close()
    contents = read_log(log.path)
    assert [m.position[0] for _, _, _, m in contents.messages] == [3.0]


def test_recover_copies_every_complete_record(tmp_path):
    log = PlanLog(str(tmp_path), 'n', 10 ** 7)
    for k in range(3):
        log.write_plan(_records(k))
    crashed = str(tmp_path / 'crashed.mcap')
    shutil.copy(log.path, crashed)  # the file as a killed node leaves it
    log.close()
    with open(crashed, 'ab') as f:
        f.write(b'\x05garbage of a half-written record')
    assert not is_finished(crashed)
    out, count, why = recover(crashed)
    assert count == 3 and why and is_finished(out)
    contents = read_log(out)
    assert contents.error is None
    assert [m.position[0] for _, _, _, m in contents.messages] == [0.0, 1.0, 2.0]
    for _, _, _, m in contents.messages:
        assert isinstance(m, JointState)


def test_replay_of_corrupted_files_fails_clearly(tmp_path):
    import subprocess
    import sys
    replay = [sys.executable, '-m', 'riemannian_planner.ros.replay']
    log = PlanLog(str(tmp_path), 'n', 10 ** 7)
    for k in range(3):
        log.write_plan(_records(k))
    log.close()
    data = open(log.path, 'rb').read()
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(data[:len(data) // 2])
    garbage = tmp_path / 'garbage.mcap'
    garbage.write_bytes(b'not an mcap file at all' * 10)
    for path, words in ((truncated, 'reading stopped early'), (garbage, 'nothing readable')):
        out = subprocess.run(replay + [str(path)], capture_output=True, text=True, timeout=120)
        assert out.returncode == 2, out.stdout + out.stderr
        assert 'Traceback' not in out.stderr
        assert words in out.stdout + out.stderr
    out = subprocess.run(replay + [str(tmp_path / 'missing.mcap')], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and 'no such file' in out.stderr


def test_a_plan_request_with_obstacles_is_serialised_and_reads_back():
    """A request's obstacles (CollisionObject, whose operation is a byte: rclpy's bytes of
    length 1) were skipped by the plan log ('required argument is not an integer'): every plan
    with obstacles lost its request record (found by a hostile-user run)."""
    from geometry_msgs.msg import Pose
    from rclpy.serialization import deserialize_message
    from shape_msgs.msg import SolidPrimitive
    from riemannian_planner.ros.recording import CdrSerializer
    from riemannian_planner_interfaces.msg import CollisionObject
    from riemannian_planner_interfaces.srv import PlanTrajectory
    box = CollisionObject(id='box', operation=CollisionObject.MOVE,
                          primitives=[SolidPrimitive(type=SolidPrimitive.BOX,
                                                     dimensions=[0.2, 0.3, 0.4])],
                          primitive_poses=[Pose()])
    box.header.frame_id = 'base_link'
    req = PlanTrajectory.Request(duration=2.0, obstacles=[box])
    req.start.name = ['a']
    req.start.position = [0.5]
    data = CdrSerializer()(req, 'riemannian_planner_interfaces/srv/PlanTrajectory_Request')
    back = deserialize_message(data, PlanTrajectory.Request)
    assert back.obstacles[0].id == 'box' and back.obstacles[0].operation == CollisionObject.MOVE
    assert list(back.obstacles[0].primitives[0].dimensions) == [0.2, 0.3, 0.4]
    assert back.duration == 2.0 and list(back.start.position) == [0.5]


def test_replay_does_not_hold_a_re_plan_to_an_answer_that_was_not_reproducible():
    """Cancelled, timed out, exhaustive, and cut short by the node's time limit (the best found
    by then: a faster run may answer better) are skipped, each with its reason; an answer that
    finished in time is replayed."""
    from types import SimpleNamespace

    from riemannian_planner.ros.replay import not_reproducible
    from riemannian_planner.search.planner import CUT_SHORT
    from riemannian_planner_interfaces.srv import PlanTrajectory

    def plan(code=PlanTrajectory.Response.SUCCESS, message='converged', search='global'):
        return SimpleNamespace(search=search, answer=SimpleNamespace(
            error_code=code, message=message, search=search))
    assert not_reproducible(plan()) == ''
    assert 'cancelled' in not_reproducible(plan(PlanTrajectory.Response.PREEMPTED))
    assert 'timed out' in not_reproducible(plan(PlanTrajectory.Response.TIMED_OUT))
    assert 'exhaustive' in not_reproducible(plan(search='exhaustive'))
    cut = f'constrained optimum (...); {CUT_SHORT}: the best answer found by then'
    assert 'cut short' in not_reproducible(plan(message=cut))
    assert 'cut short' in not_reproducible(plan(
        message='...; the time limit of 30 s cut the duration search short: ...'))
