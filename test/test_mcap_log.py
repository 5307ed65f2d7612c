"""The plan log on its own: schemas, an unwritable directory, recovery of unfinished files."""
import os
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


def test_recovery_leaves_out_a_damaged_chunk_and_keeps_the_later_plans(tmp_path):
    """A crashed log whose second plan's chunk has a byte changed: its CRC fails, so that
    chunk is left out and named, and the third plan is still copied (the reading stopped at
    the damaged chunk, and lost it)."""
    import io
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    log = PlanLog(str(tmp_path), 'n', 10 ** 7)
    for k in range(3):
        log.write_plan(_records(k))
    crashed = str(tmp_path / 'crashed.mcap')
    shutil.copy(log.path, crashed)
    log.close()
    data = open(crashed, 'rb').read()
    # (the chunks' places, from the finished file: the crashed one is its beginning)
    f, ends = io.BytesIO(open(log.path, 'rb').read()), []
    for record in StreamReader(f, emit_chunks=True).records:
        if isinstance(record, Chunk):
            ends.append(f.tell())   # a chunk record ends with its (compressed) data
    assert len(ends) == 3
    at = ends[1] - 5
    with open(crashed, 'wb') as out:
        out.write(data[:at] + bytes([data[at] ^ 0x5a]) + data[at + 1:])
    out, count, why = recover(crashed)
    assert count == 2 and '1 damaged chunk (CRC) left out' in why, why
    contents = read_log(out)
    assert contents.error is None
    assert [m.position[0] for _, _, _, m in contents.messages] == [0.0, 2.0]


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
    # One byte changed anywhere in the first chunk (a plan's records): its CRC no longer
    # holds. Read without the check, 31 of these 59 decompressed silently to other values
    # (such damage was re-planned as an invented regression of 200-digit numbers).
    flipped = tmp_path / 'flipped.mcap'
    for at in range(120, 1300, 20):
        flipped.write_bytes(data[:at] + bytes([data[at] ^ 0x5a]) + data[at + 1:])
        assert read_log(str(flipped)).error is not None, at
    five = tmp_path / 'five.mcap'
    five.write_bytes(b'abcde')
    for path, words in ((truncated, 'reading stopped early'), (garbage, 'nothing readable'),
                        (flipped, 'reading stopped early'),
                        (five, 'not an MCAP log, or cut short')):
        out = subprocess.run(replay + [str(path)], capture_output=True, text=True, timeout=120)
        assert out.returncode == 2, out.stdout + out.stderr
        assert 'Traceback' not in out.stderr
        assert words in out.stdout + out.stderr
    out = subprocess.run(replay + [str(tmp_path / 'missing.mcap')], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 2 and 'no such file' in out.stderr
    out = subprocess.run(replay + [str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and 'a directory, not a log file' in out.stderr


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
        answer = SimpleNamespace(error_code=code, message=message, search=search)
        return SimpleNamespace(search=search, source='service',
                               start=SimpleNamespace(name=['joint1']), answer=answer)
    assert not_reproducible(plan()) == ''
    assert 'cancelled' in not_reproducible(plan(PlanTrajectory.Response.PREEMPTED))
    assert 'lifecycle' in not_reproducible(plan(PlanTrajectory.Response.NOT_ACTIVE))
    assert 'timed out' in not_reproducible(plan(PlanTrajectory.Response.TIMED_OUT))
    assert 'exhaustive' in not_reproducible(plan(search='exhaustive'))
    cut = f'constrained optimum (...); {CUT_SHORT}: the best answer found by then'
    assert 'cut short' in not_reproducible(plan(message=cut))
    assert 'cut short' in not_reproducible(plan(
        message='...; the time limit of 30 s cut the duration search short: ...'))


# A writer in a process of its own, as a second node sharing the log directory is: commands on
# stdin, one answer line each. 'plan' logs one plan, 'recover' runs what a node runs at start
# (the directory's unfinished logs but its own), 'path' names its file.
_WRITER = r'''
import json, sys, time
from sensor_msgs.msg import JointState
from riemannian_planner.ros.recording import PlanLog, recover_directory
log, k = PlanLog(sys.argv[1], sys.argv[2], 10 ** 7), 0
for line in sys.stdin:
    if line.strip() == 'plan':
        k += 1
        js = JointState(name=['a'], position=[float(k)])
        print(log.write_plan([('/joint_states', 'sensor_msgs/msg/JointState', js,
                               time.time_ns())]), flush=True)
    elif line.strip() == 'recover':
        print(json.dumps(recover_directory(sys.argv[1], exclude=log.paths)), flush=True)
    elif line.strip() == 'path':
        print(log.path, flush=True)
'''


class _Writer:
    def __init__(self, log_dir, prefix):
        import subprocess
        import sys
        self.proc = subprocess.Popen([sys.executable, '-c', _WRITER, str(log_dir), prefix],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def __call__(self, command):
        self.proc.stdin.write(command + '\n')
        self.proc.stdin.flush()
        answer = self.proc.stdout.readline()
        assert answer, f'the writer ended (status {self.proc.wait()})'
        return answer.strip()


def test_a_live_log_of_another_process_is_left_alone_and_recovered_after_its_crash(tmp_path):
    """Nodes sharing a log directory (the default one is shared by every node of a machine)
    took each other's live logs for crashed ones: the second node's start wrote a copy of the
    first's first plans, which then stood in for the real recovery after the first crashed."""
    import json
    import os
    import signal
    from riemannian_planner.ros.recording import recover_directory
    a, b = _Writer(tmp_path, 'a'), _Writer(tmp_path, 'b')
    try:
        assert [a('plan'), a('plan')] == ['True', 'True']
        path_a = a('path')
        assert b('plan') == 'True'
        path_b = b('path')
        assert json.loads(b('recover')) == []       # a is alive: its file is left alone
        assert json.loads(a('recover')) == []       # and b's by a
        assert a('plan') == 'True'
        a.proc.send_signal(signal.SIGKILL)         # a crash: the OS drops a's lock
        a.proc.wait()
        assert not is_finished(path_a)
        # The next start (here: this process) recovers a's file whole, and leaves b's.
        done = recover_directory(str(tmp_path))
        assert [(out, count) for out, count, _ in done] == \
            [(path_a[:-5] + '.recovered.mcap', 3)]
        assert is_finished(done[0][0])
        assert [m.position[0] for _, _, _, m in read_log(done[0][0]).messages] == [1.0, 2.0, 3.0]
        assert not os.path.exists(path_b[:-5] + '.recovered.mcap')
        assert recover_directory(str(tmp_path)) == []   # the copy is up to date
    finally:
        for w in (a, b):
            w.proc.kill()
            w.proc.wait()
            w.proc.stdin.close()
            w.proc.stdout.close()


def test_a_copy_of_a_log_that_has_grown_since_is_made_again(tmp_path, monkeypatch):
    """A copy made of fewer plans than the file holds now (its writer was alive then: a node of
    an earlier version, or a file system without locks) no longer blocks the recovery; nor
    does one of an earlier version, which does not record the size it copied."""
    from riemannian_planner.ros import recording
    logs = tmp_path / 'logs'
    log = PlanLog(str(tmp_path), 'n', 10 ** 7)
    for k in range(2):
        log.write_plan(_records(k))
    logs.mkdir()
    crashed, old = str(logs / 'n_crashed_1.mcap'), str(logs / 'n_old_1.mcap')
    shutil.copy(log.path, crashed)       # the file as its writer left it then
    shutil.copy(log.path, old)
    out, count, _ = recover(crashed)
    assert count == 2
    with monkeypatch.context() as m:     # (a copy without the record of its source's size)
        m.setattr(recording, 'RECOVERY_METADATA', 'something else')
        out_old, _, _ = recover(old)
    for k in range(2, 4):
        log.write_plan(_records(k))
    shutil.copy(log.path, crashed)       # ... and as it left it when it crashed
    shutil.copy(log.path, old)
    log.close()
    done = recording.recover_directory(str(logs))
    assert [(o, c) for o, c, _ in done] == [(out, 4), (out_old, 4)]
    for copy in (out, out_old):
        assert [m.position[0] for _, _, _, m in read_log(copy).messages] == [0, 1, 2, 3]
    assert sorted(os.listdir(logs)) == ['n_crashed_1.mcap', 'n_crashed_1.recovered.mcap',
                                        'n_old_1.mcap', 'n_old_1.recovered.mcap']
    assert recording.recover_directory(str(logs)) == []


def test_replay_of_a_directory_replays_a_log_or_its_recovered_copy_not_both(tmp_path):
    """``riemannian-replay dir/*.mcap`` re-planned the plans of an unfinished log twice: from
    the log and from its recovered copy. The copy is replayed (it is the finished file) unless
    the log holds more (the copy is stale: made while the log was being written)."""
    from riemannian_planner.ros.replay import one_of_each_log
    log = PlanLog(str(tmp_path), 'n', 10 ** 7)
    for k in range(2):
        log.write_plan(_records(k))
    crashed, other = str(tmp_path / 'crashed.mcap'), log.path
    shutil.copy(log.path, crashed)
    copy, _, _ = recover(crashed)
    assert one_of_each_log([crashed, copy, other])[0] == [copy, other]
    assert one_of_each_log([copy, crashed])[0] == [copy]
    log.write_plan(_records(2))
    shutil.copy(log.path, crashed)     # the log has grown since its copy was made
    log.close()
    assert one_of_each_log([crashed, copy, other])[0] == [crashed, other]
    assert one_of_each_log([crashed])[0] == [crashed]
