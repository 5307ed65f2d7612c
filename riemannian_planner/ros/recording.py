"""The plan log: ROS 2 messages in MCAP files that rosbag2, Foxglove and rosbags read.

Layout of a file (one per node run, rotated by size):

* profile ``ros2``; schemas ``ros2msg`` (the complete .msg text with every dependency after a line
  of 80 ``=`` and ``MSG: pkg/msg/Name``), messages CDR as rclpy serialises them;
* channel metadata ``offered_qos_profiles`` (and ``topic_type_hash`` where the interface
  package ships it);
* service traffic as Jazzy's service introspection records it: ``<service>/_service_event``
  topics of type ``riemannian_planner_interfaces/srv/PlanTrajectory_Event``, one event with the
  request (REQUEST_RECEIVED) and one with the response (RESPONSE_SENT) per call;
* the inputs that triggered topic plans (``/joint_states``, ``~/goal``) and the published
  trajectories and statuses on their own topics;
* the ``rosbag2`` metadata record when the file is closed.

Crash safety: every plan's messages form one chunk (with its message indexes), written, flushed
and fsync'ed when the plan is logged, so a killed node loses at most the plan in flight. What is
on disk stays readable by a streaming reader (``mcap``'s StreamReader, ``riemannian-replay``);
readers that need the summary at the end of the file (rosbags) read a finished copy that
:func:`recover` writes (the node recovers the unfinished files of earlier runs at start). Files
are created exclusively and never overwritten. Write failures (full or read-only disk) are reported
once; logging resumes on a new file when writing works again.

Live files: nodes share a log directory (the default ``$ROS_HOME/riemannian_planner`` is every
node's on a machine), so an unfinished file may be another node's live one. A writer holds an
advisory lock (``flock``) on its file for as long as it has it open; the OS drops it when the
process dies, however it dies. :func:`recover_directory` leaves locked files alone, and makes a
copy again when the file has grown since its copy was made (a copy of a live file, made by an
earlier version or on a file system without locks), replacing the earlier copy atomically.

Size: the MCAP writer with ROS 2 conventions (schemas, CDR, rosbag2 metadata, crash-safe chunks)
and its recovery of unfinished files are one file format.
"""
from __future__ import annotations

import datetime
import errno
import fcntl
import json
import logging
import os
import sys
import threading
import time
from typing import Callable, Dict, Optional

from mcap.writer import Writer

from .faults import SlowFile

__all__ = ['PlanLog', 'message_definition', 'QOS_RELIABLE', 'QOS_TRANSIENT_LOCAL']

_log = logging.getLogger(__name__)
_log.addHandler(logging.NullHandler())

_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
               'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}

_QOS = """- history: 3
  depth: 0
  reliability: {reliability}
  durability: {durability}
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: 1
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false"""
QOS_RELIABLE = _QOS.format(reliability=1, durability=2)
QOS_TRANSIENT_LOCAL = _QOS.format(reliability=1, durability=1)


def _share_dirs():
    dirs = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(os.path.join(prefix, 'share'))
    dirs.append(os.path.join(sys.prefix, 'share'))
    return dirs


def _interface_file(pkg: str, kind: str, name: str) -> str:
    for share in _share_dirs():
        path = os.path.join(share, pkg, kind, f'{name}.{kind}')
        if os.path.isfile(path):
            return path
    raise FileNotFoundError(f'interface {pkg}/{kind}/{name} not found in {_share_dirs()}')


def _qualified(pkg: str, text: str) -> str:
    """A service's or an action's part with its package's own message types written
    ``pkg/Name``: a reader resolves a bare name in the part's namespace (``pkg/srv/...``)."""
    out = []
    for line in text.splitlines():
        ftype = _field_type(line)
        if ftype and ftype not in _PRIMITIVES and ftype != 'Header' and '/' not in ftype and \
                not ftype.endswith(('_Request', '_Response')):
            line = line.replace(line.split()[0], f'{pkg}/{line.split()[0]}', 1)
        out.append(line)
    return '\n'.join(out) + ('\n' if text.endswith('\n') else '')


def _own_text(type_name: str) -> str:
    """The .msg text of a type; service parts and events are cut from the .srv."""
    pkg, kind, name = type_name.split('/')
    if kind != 'msg':
        return _qualified(pkg, _part_text(pkg, kind, name, type_name))
    return _part_text(pkg, kind, name, type_name)


def _part_text(pkg: str, kind: str, name: str, type_name: str) -> str:
    if kind == 'msg':
        with open(_interface_file(pkg, 'msg', name), encoding='utf-8') as f:
            return f.read()
    base, _, part = name.rpartition('_')
    if kind == 'action' and part in ('Goal', 'Result', 'Feedback'):
        with open(_interface_file(pkg, 'action', base), encoding='utf-8') as f:
            sections = f.read().split('\n---')
        text = sections[('Goal', 'Result', 'Feedback').index(part)]
        return text.strip('\n') + '\n'
    if kind != 'srv' or part not in ('Request', 'Response', 'Event'):
        raise ValueError(f'unsupported interface type {type_name}')
    if part == 'Event':
        return (f'service_msgs/ServiceEventInfo info\n{base}_Request[<=1] request\n'
                f'{base}_Response[<=1] response\n')
    with open(_interface_file(pkg, 'srv', base), encoding='utf-8') as f:
        request, _, response = f.read().partition('\n---')
    return request.strip('\n') + '\n' if part == 'Request' else response.strip('\n') + '\n'


def _field_type(line: str) -> str:
    """The type of the field a definition line declares ('' for a comment or a constant),
    without its array bounds."""
    parts = line.split('#', 1)[0].split()
    if len(parts) < 2 or '=' in parts[1]:
        return ''
    return parts[0].split('[', 1)[0].split('<=', 1)[0]


def _dependencies(type_name: str, text: str):
    pkg, kind, _ = type_name.split('/')
    out = []
    for line in text.splitlines():
        ftype = _field_type(line)
        if not ftype or ftype in _PRIMITIVES:
            continue
        if ftype == 'Header':
            out.append('std_msgs/msg/Header')
        elif '/' in ftype:
            fpkg, fname = ftype.split('/')[0], ftype.split('/')[-1]
            out.append(f'{fpkg}/msg/{fname}')
        elif kind == 'srv' and ftype.endswith(('_Request', '_Response')):
            out.append(f'{pkg}/srv/{ftype}')  # the parts of a service event
        else:
            out.append(f'{pkg}/msg/{ftype}')
    return out


def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of a type (``pkg/msg/Name`` or ``pkg/srv/Name_X``)."""
    main = _own_text(type_name)
    seen, order, stack = {type_name}, [], list(reversed(_dependencies(type_name, main)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = _own_text(dep)
        order.append((dep, text))
        stack.extend(reversed(_dependencies(dep, text)))
    parts = [main.rstrip('\n')]
    for dep, text in order:
        parts.append('=' * 80 + f'\nMSG: {dep}\n' + text.rstrip('\n'))
    return '\n'.join(parts) + '\n'


def _type_hash(type_name: str) -> Optional[str]:
    pkg, kind, name = type_name.split('/')
    base = name.rpartition('_')[0] if kind == 'srv' else name
    try:
        with open(_interface_file(pkg, kind, base).rsplit('.', 1)[0] + '.json',
                  encoding='utf-8') as f:
            for entry in json.load(f)['type_hashes']:
                if entry['type_name'] == type_name:
                    return entry['hash_string']
    except (OSError, KeyError, ValueError):
        return None
    return None


class CdrSerializer:
    """rclpy message -> CDR bytes, through rosbags' CDR serializer.

    ``rclpy.serialization.serialize_message`` of this distribution returns buffers longer than
    their CDR content for some types (``sensor_msgs/JointState`` gets 8 trailing bytes of
    uninitialised memory), which strict readers (rosbags) reject. The message is converted field
    by field to rosbags' dataclass of the same type (registered from the same ``ros2msg`` text
    the file carries) and serialised there; the tests check that rclpy deserialises the result.
    """

    def __init__(self):
        from rosbags.typesys import Stores, get_typestore
        self._store = get_typestore(Stores.ROS2_JAZZY)
        self._names = {}

    def _ensure(self, type_name: str) -> str:
        """Register a type from its ros2msg text; returns the name rosbags gives it.

        (rosbags 0.11 names service parts 'pkg/srv/msg/Name' but keeps action parts as ROS
        names them: the name is taken from what it registers.)
        """
        if type_name in self._names:
            return self._names[type_name]
        if type_name in self._store.types:
            self._names[type_name] = type_name
            return type_name
        from rosbags.typesys import get_types_from_msg
        types = get_types_from_msg(message_definition(type_name), type_name)
        self._store.register(types)
        self._names[type_name] = next(iter(types))
        return self._names[type_name]

    def _convert(self, msg, type_name: str):
        import numpy as np
        from rosidl_parser import definition as d
        cls = self._store.types[self._ensure(type_name)]
        fields = {}
        for name, slot in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES):
            value = getattr(msg, name)
            if isinstance(slot, d.NamespacedType):
                fields[name] = self._convert(value, '/'.join(slot.namespaces + [slot.name]))
            elif isinstance(slot, d.AbstractNestedType):  # sequences and arrays
                inner = slot.value_type
                if isinstance(inner, d.NamespacedType):
                    tname = '/'.join(inner.namespaces + [inner.name])
                    fields[name] = [self._convert(v, tname) for v in value]
                elif isinstance(inner, d.BasicType):
                    if inner.typename == 'char' and isinstance(value, (list, tuple)) and \
                            value and isinstance(value[0], (str, bytes)):
                        value = [ord(c) if isinstance(c, str) else c[0] for c in value]
                    fields[name] = np.asarray(value, dtype=_NUMPY[inner.typename])
                else:  # strings
                    fields[name] = list(value)
            else:
                # rclpy gives a byte (octet) as bytes of length 1 and a char as a str of one
                # character; rosbags takes their integers (CollisionObject's byte operation)
                if isinstance(value, bytes) and len(value) == 1:
                    value = value[0]
                elif isinstance(value, str) and isinstance(slot, d.BasicType) and \
                        slot.typename == 'char':
                    value = ord(value)
                fields[name] = value
        return cls(**fields)

    def __call__(self, msg, type_name: str) -> bytes:
        return bytes(self._store.serialize_cdr(self._convert(msg, type_name),
                                               self._ensure(type_name)))


_NUMPY = {'double': 'float64', 'float': 'float32', 'int8': 'int8', 'uint8': 'uint8',
          'int16': 'int16', 'uint16': 'uint16', 'int32': 'int32', 'uint32': 'uint32',
          'int64': 'int64', 'uint64': 'uint64', 'boolean': 'bool', 'octet': 'uint8',
          'char': 'uint8'}


class PlanLog:
    """Writes the node's plans to MCAP files in ``log_dir``.

    Args:
        log_dir: folder of the files (created).
        prefix: file name prefix (the node name).
        max_bytes: a file larger than this is closed and a new one started.
        serialize: (msg, type_name) -> CDR bytes; default :class:`CdrSerializer`.
        report: called with a message when logging stops or resumes (the node logs it).
        preamble: returns records written at the start of every file (the node logs its
            robot description and parameters there, so that a file replays on its own).
        write_delay: fault injection (:mod:`riemannian_planner.ros.faults`): write files in 4 KiB
            pieces this many seconds apart; 0: normal writes.
        path: write this one file (created exclusively; ``max_bytes`` then only closes it):
            ``riemannian-batch --mcap``.
    """

    def __init__(self, log_dir: str, prefix: str, max_bytes: int,
                 serialize: Optional[Callable[[object, str], bytes]] = None,
                 report: Callable[[str], None] = lambda m: _log.warning(m),
                 preamble: Optional[Callable[[], list]] = None, write_delay: float = 0.0,
                 before_write: Optional[Callable[[], None]] = None,
                 path: Optional[str] = None):
        self._fixed_path = os.path.abspath(path) if path else None
        self.log_dir = os.path.abspath(os.path.expanduser(log_dir))
        self.prefix = prefix
        self.max_bytes = int(max_bytes)
        self._serialize = serialize or CdrSerializer()
        self._report = report
        self._preamble = preamble
        self._lock = threading.Lock()
        self._index = 0
        self._run = datetime.datetime.now().strftime('%Y%m%d-%H%M%S') + f'_{os.getpid()}'
        self._file = None
        self._writer = None
        self.path: Optional[str] = None
        self.paths = []
        self.failed = False
        self.missed = 0  # plans not logged in the current outage
        #: why writing stopped (the OS's words), while ``failed``; '' when writing works
        self.error = ''
        #: times logging resumed after an outage (health reports: "resumed")
        self.resumptions = 0
        self._retry_at = 0.0
        self._write_delay = float(write_delay)
        self._before_write = before_write  # fault injection: may raise
        self._plans_in_file = 0
        self._unlocked_reported = False
        self._reset_counts()

    def _reset_counts(self):
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._counts: Dict[str, int] = {}
        self._types: Dict[str, str] = {}
        self._qos: Dict[str, str] = {}
        self._first_ns = None
        self._last_ns = None

    # --- files -----------------------------------------------------------------------------

    def _open(self):
        os.makedirs(self.log_dir, exist_ok=True)
        if self._fixed_path is not None:   # one file, never a second one in its place
            if self.paths:
                raise OSError(f'{self._fixed_path} is already written')
            path = self._fixed_path
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        while self._fixed_path is None:
            self._index += 1
            path = os.path.join(self.log_dir, f'{self.prefix}_{self._run}_{self._index}.mcap')
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
                break
            except FileExistsError:
                continue
        self._lock_live(fd, path)
        self._file = os.fdopen(fd, 'wb')
        if self._write_delay > 0:
            self._file = SlowFile(self._file, self._write_delay)
        self._plans_in_file = 0
        self._writer = Writer(self._file, use_chunking=True, use_summary_offsets=True,
                              enable_crcs=True)
        self._writer.start(profile='ros2', library='riemannian_planner')
        self._reset_counts()
        self.path = path
        self.paths.append(path)

    def _lock_live(self, fd: int, path: str):
        """Mark the new file as being written, for other processes' :func:`recover_directory`.

        The lock lives as long as the file is open here: closing it releases it, and so does the
        OS when the process dies. Blocking: a recovery may hold the lock of this file for the
        moment it takes to find it empty (created, not yet locked), and no longer. Without locks
        (a file system that has none) the file is written all the same: logging matters more.
        """
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as exc:
            if not self._unlocked_reported:
                self._unlocked_reported = True
                self._report(f'plan log: cannot lock {path} ({exc.strerror or exc}); a node '
                             f'sharing {self.log_dir} may take it for the log of a crashed run')

    def _close_current(self):
        if self._writer is None:
            return
        try:
            self._writer.add_metadata('rosbag2', {
                'serialized_metadata': self._bag_metadata(), 'ROS_DISTRO': 'jazzy'})
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self._writer = None
            self._file = None

    def _bag_metadata(self) -> str:
        first = self._first_ns or 0
        duration = (self._last_ns or first) - first
        topics = []
        for topic, count in self._counts.items():
            qos = self._qos[topic].replace('\n', '\n          ')
            topics.append(
                f'    - topic_metadata:\n'
                f'        name: {topic}\n'
                f'        type: {self._types[topic]}\n'
                f'        serialization_format: cdr\n'
                f'        offered_qos_profiles: |\n          {qos}\n'
                f'        type_description_hash: {_type_hash(self._types[topic]) or ""}\n'
                f'      message_count: {count}')
        name = os.path.basename(self.path or '')
        return ('rosbag2_bagfile_information:\n'
                '  version: 9\n'
                '  storage_identifier: mcap\n'
                f'  duration:\n    nanoseconds: {duration}\n'
                f'  starting_time:\n    nanoseconds_since_epoch: {first}\n'
                f'  message_count: {sum(self._counts.values())}\n'
                '  topics_with_message_count:\n' + ('\n'.join(topics) if topics else '    []')
                + '\n  compression_format: ""\n  compression_mode: ""\n'
                f'  relative_file_paths:\n    - {name}\n'
                '  custom_data: {}\n  ros_distro: jazzy\n')

    # --- writing ---------------------------------------------------------------------------

    def _channel(self, topic: str, type_name: str, qos: str) -> int:
        if topic in self._channels:
            return self._channels[topic]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding='ros2msg',
                data=message_definition(type_name).encode())
        meta = {'offered_qos_profiles': qos}
        h = _type_hash(type_name)
        if h:
            meta['topic_type_hash'] = h
        cid = self._writer.register_channel(topic=topic, message_encoding='cdr',
                                            schema_id=self._schemas[type_name], metadata=meta)
        self._channels[topic] = cid
        self._counts[topic] = 0
        self._types[topic] = type_name
        self._qos[topic] = qos
        return cid

    def write_plan(self, records) -> bool:
        """Write one plan's messages atomically with respect to crashes.

        Args:
            records: iterable of (topic, type_name, msg, log_time_ns[, qos]).

        Returns:
            True when written; False when logging is (still) failing.
        """
        with self._lock:
            now = time.monotonic()
            if self.failed and now < self._retry_at:
                self.missed += 1
                return False
            try:
                if self._before_write is not None:
                    self._before_write()
                if self._writer is None:
                    self._open()
                    records = list(self._preamble() if self._preamble else []) + list(records)
                encoded = []
                for rec in records:  # serialise everything before writing anything
                    try:
                        encoded.append((rec, self._serialize(rec[2], rec[1])))
                    except Exception as exc:  # noqa: BLE001 - one bad record must not stop it
                        self._report(f'plan log: cannot serialise a {rec[1]} on {rec[0]}: '
                                     f'{exc!r}; the record is skipped')
                for rec, data in encoded:
                    topic, type_name, msg, stamp = rec[:4]
                    qos = rec[4] if len(rec) > 4 else QOS_RELIABLE
                    cid = self._channel(topic, type_name, qos)
                    # log_time is when the record was written (non-decreasing in the file);
                    # publish_time keeps when the message was received or sent.
                    log_time = max(stamp, self._last_ns or 0)
                    self._writer.add_message(channel_id=cid, log_time=log_time, data=data,
                                             publish_time=stamp, sequence=self._counts[topic])
                    self._counts[topic] += 1
                    self._first_ns = log_time if self._first_ns is None else self._first_ns
                    self._last_ns = log_time
                self._writer.flush()  # closes the chunk: this plan is complete on disk
                self._file.flush()
                os.fsync(self._file.fileno())
                self._plans_in_file += 1
                if self.failed:
                    self.failed = False
                    self.error = ''
                    self.resumptions += 1
                    self._report(f'plan logging resumed: writing {self.path}; {self.missed} '
                                 f'plan(s) before this one were not logged')
                    self.missed = 0
                if self._file.tell() > self.max_bytes:
                    self._close_current()
                return True
            except OSError as exc:
                if not self.failed:
                    self._report(f'plan logging stopped: cannot write to {self.log_dir}: '
                                 f'{exc.strerror or exc}; planning continues, logging will '
                                 f'resume when the directory is writable again')
                self.failed = True
                self.error = str(exc.strerror or exc)
                self.missed += 1
                self._retry_at = now + 1.0
                # The current file may be damaged mid-record: abandon it (what was flushed
                # before stays readable; a file that never received a whole plan is removed)
                # and start a new one on the next success.
                self._abandon_current()
                return False
            except Exception as exc:  # noqa: BLE001 - a bug here must not lose the plans before
                # Not a disk problem: this plan is not logged; the current file (whose flushed
                # plans stay readable) is left and the next plan starts a new one.
                self._report(f'plan log: writing a plan failed ({type(exc).__name__}: {exc}); '
                             'this plan is not logged, the next one starts a new file')
                self.missed += 1
                self._abandon_current()
                return False

    def _abandon_current(self):
        try:
            if self._file is not None:
                self._file.close()
        except OSError:
            pass
        self._writer = None
        self._file = None
        if self._plans_in_file == 0 and self.path is not None:
            try:
                os.unlink(self.path)
                self.paths.remove(self.path)
            except (OSError, ValueError):
                pass
            self.path = None

    def close(self):
        with self._lock:
            try:
                self._close_current()
            except OSError as exc:
                self._report(f'plan log {self.path} could not be closed cleanly: {exc}')


MCAP_MAGIC = b'\x89MCAP0\r\n'


def is_finished(path: str) -> bool:
    """True when the file ends with the MCAP magic (it was closed properly)."""
    try:
        with open(path, 'rb') as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
            return f.read() == MCAP_MAGIC
    except OSError:
        return False


RECOVERED = '.recovered.mcap'
#: the metadata record of a recovered copy: which file it copies, of how many bytes then
RECOVERY_METADATA = 'riemannian_planner_recovery'
# flock's failures that say the file system has no locks (rather than that a writer has one)
_NO_LOCKS = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)


def recover(path: str, out_path: Optional[str] = None) -> tuple:
    """Write a finished copy of an unfinished (crashed) log: every complete record, in order,
    but those of a chunk whose CRC fails (damaged bytes), which are left out and named in the
    reason.

    The original is not modified; the copy (created exclusively) ends with a
    :data:`RECOVERY_METADATA` record of the original's size when the copy began, by which
    :func:`recover_directory` tells whether the original has grown since. Returns (out_path,
    messages copied, why reading stopped).
    """
    from mcap.records import Channel, Chunk, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
    out_path = out_path or path[:-len('.mcap')] + RECOVERED
    schemas, channels, written_schema, written_channel = {}, {}, {}, {}
    count, stopped, damaged = 0, '', 0
    fd = os.open(out_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    with open(path, 'rb') as src, os.fdopen(fd, 'wb') as dst:
        # the size before reading: a file growing meanwhile (no lock) is copied again later
        size = os.fstat(src.fileno()).st_size
        writer = Writer(dst)
        writer.start(profile='ros2', library='riemannian_planner (recovered)')

        def copy(record):
            nonlocal count
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, record.metadata)
            elif isinstance(record, Message):
                ch = channels.get(record.channel_id)
                if ch is None or ch.schema_id not in schemas:   # defined in a damaged chunk
                    return
                if ch.schema_id not in written_schema:
                    sc = schemas[ch.schema_id]
                    written_schema[ch.schema_id] = writer.register_schema(
                        sc.name, sc.encoding, sc.data)
                if ch.id not in written_channel:
                    written_channel[ch.id] = writer.register_channel(
                        ch.topic, ch.message_encoding, written_schema[ch.schema_id],
                        ch.metadata)
                writer.add_message(written_channel[ch.id], record.log_time, record.data,
                                   record.publish_time, record.sequence)
                count += 1
        try:
            # Chunk by chunk: one whose CRC fails (its bytes damaged) is left out and the
            # reading goes on (the records are length-prefixed: the later chunks, whole
            # plans, are still read); a truncated record ends the copy.
            for record in StreamReader(src, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except Exception:  # noqa: BLE001 - CRC, decompression: a damaged chunk
                        damaged += 1
                        continue
                    for r in inner:
                        copy(r)
                else:
                    copy(record)
        except Exception as exc:  # noqa: BLE001 - a truncated record ends the copy
            stopped = f'{type(exc).__name__}: {exc}'
        if damaged:
            stopped = (f'{damaged} damaged chunk{"s" if damaged > 1 else ""} (CRC) left out'
                       + (f'; {stopped}' if stopped else ''))
        writer.add_metadata(RECOVERY_METADATA, {
            'source': os.path.basename(path), 'source_bytes': str(size),
            'messages': str(count)})
        writer.finish()
        dst.flush()
        os.fsync(dst.fileno())
    return out_path, count, stopped


def _copy_state(copy_path: str) -> Optional[tuple]:
    """(size of the original when the copy was made, or None when the copy does not say;
    messages in the copy) of a recovered copy; None when there is no copy."""
    from mcap.reader import make_reader
    if not os.path.exists(copy_path):
        return None
    size, messages = None, 0
    try:
        with open(copy_path, 'rb') as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None and summary.statistics is not None:
                messages = summary.statistics.message_count
            for record in reader.iter_metadata():
                if record.name == RECOVERY_METADATA:
                    size = int(record.metadata['source_bytes'])
    except Exception:  # noqa: BLE001 - a damaged copy is made again, as if it said nothing
        return None, 0
    return size, messages


def _recover_unless_live(path: str) -> Optional[tuple]:
    """:func:`recover` a file unless its writer is alive or its copy is up to date.

    The file's lock is taken for the whole copy: a writer takes it before writing anything, so
    a file this finds unlocked and not empty has no writer any more (the lock taken here is a
    shared one: a second process may recover the same file meanwhile, into a temporary file of
    its own, and the last rename wins, a whole copy either way). The new copy
    is written under a temporary name (not a ``.mcap`` one, that no one takes for a log) and
    renamed over the earlier one: a reader sees the one or the other, whole.
    """
    fd = os.open(path, os.O_RDONLY)
    try:
        try:
            # shared: a read-only descriptor may take no exclusive lock where flock is
            # emulated by POSIX locks (NFS: EBADF); a live writer's exclusive one still
            # refuses it, and two recoveries at once each copy to their own temporary file
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return None   # a live writer's
        except OSError as exc:
            if exc.errno not in _NO_LOCKS:
                raise
            # No locks on this file system: a live file cannot be told from a dead one. It is
            # recovered as before locks; a copy of a live one is made again once it has grown.
        size = os.fstat(fd).st_size
        if size == 0:
            return None   # nothing written (or just created, its writer waiting for the lock)
        out_path = path[:-len('.mcap')] + RECOVERED
        earlier = _copy_state(out_path)
        if earlier is not None and earlier[0] == size:
            return None   # made from the file as it is
        tmp = os.path.join(os.path.dirname(path),
                           f'.{os.path.basename(out_path)}.{os.getpid()}.tmp')
        try:
            os.unlink(tmp)   # left by a recovery killed midway, in a process of this pid
        except FileNotFoundError:
            pass
        try:
            _, count, stopped = recover(path, tmp)
            if earlier is not None and count < earlier[1]:
                # The file holds fewer messages than its copy: damaged since. The copy, which
                # has more, stays.
                _log.warning('%s: a new copy would hold %d messages, the copy %s has %d: kept',
                             path, count, out_path, earlier[1])
                return None
            os.replace(tmp, out_path)
            tmp = None
        finally:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
        return out_path, count, stopped
    finally:
        os.close(fd)   # (and its lock)


def recover_directory(log_dir: str, exclude=()) -> list:
    """Recover the unfinished logs in ``log_dir`` of writers that have gone (crashed runs).

    Left alone: finished files, files another process is writing (it holds their lock), empty
    files, and files whose recovered copy was made from them as they are now (the size the
    copy records). A file that has grown since its copy was made is copied again, its new copy
    replacing the earlier one. Returns (copy, messages copied, why reading stopped) of each
    copy made.
    """
    done = []
    if not os.path.isdir(log_dir):
        return done
    for name in sorted(os.listdir(log_dir)):
        path = os.path.join(log_dir, name)
        if not name.endswith('.mcap') or name.endswith(RECOVERED) or path in exclude:
            continue
        if is_finished(path):
            continue
        try:
            result = _recover_unless_live(path)
        except OSError as exc:
            _log.warning('cannot recover %s: %s', path, exc)
            continue
        if result is not None:
            done.append(result)
    return done
