"""``riemannian_planner_node``: the ROS 2 planning node, a thin layer over the solver library.

Interfaces (``~`` is the node's name, ``/riemannian_planner`` by default):

* service ``~/plan`` and action ``~/plan_trajectory`` (riemannian_planner_interfaces);
* subscriptions ``joint_states`` (relative: ``/joint_states`` in the root namespace; the
  measured state), ``~/goal`` (``sensor_msgs/JointState``: plan from the latest measured
  state, velocity included, to this goal) and ``robot_description`` (``std_msgs/String``,
  transient local: a new URDF replaces the model for later plans);
* publications ``~/trajectory`` (``trajectory_msgs/JointTrajectory`` for a controller's
  ``~/joint_trajectory`` input) and ``~/status`` (``PlanStatus``, one per plan);
* the workcell: topic ``~/collision_object`` and service ``~/apply_collision_objects``
  (``CollisionObject``: ADD / REMOVE / MOVE), service ``~/clear_scene``; markers of the scene
  (``~/scene_markers``, transient local) and of each plan's end-effector path
  (``~/planned_path``), ``visualization_msgs/MarkerArray``.

Concurrency: one planning worker thread solves one request at a time (its scheduler,
:mod:`riemannian_planner.ros.scheduler`, supervises it: a worker that dies is restarted and the
request it was planning answered with an error); service and action callbacks are coroutines
that hand their request to the worker and await its answer, so no executor thread is blocked
while a plan runs. One request plans while at most ``max_queue`` wait; beyond that a request is
answered at once with ``PLANNING_FAILED`` and "busy". The services' and the action's QoS keep
every request (depth 1000), so none is dropped before this decision. Every request ends within
``time_limit`` of its arrival (plus the last solver step): a request that waited that long is
answered TIMED_OUT. Topic goals do not queue: only the newest goal waits, and it is planned
before the queued requests, but never twice in a row while requests wait.

A new ``robot_description`` is built in a thread of its own while the current model keeps
serving; it replaces the model between two plans, or is refused (logged with its reason).

Size: the node's callbacks (service, action, topics, parameters, robot descriptions, the
workcell's topic and services) and their hand-over to the scheduler; the scheduling itself
(:mod:`.scheduler`), the answers and error codes (:mod:`.answers`), the request solving
(:mod:`riemannian_planner.search.request`), the workcell's messages and markers (:mod:`.scene`)
and the log (:mod:`.recording`) are modules of their own.
"""
from __future__ import annotations

import collections
import copy
import json
import os
import sys
import threading
import time
import traceback
from typing import Optional

import numpy as np
import rclpy
import yaml
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, HistoryPolicy
from rclpy.task import Future
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from service_msgs.msg import ServiceEventInfo
from trajectory_msgs.msg import JointTrajectory

from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
from visualization_msgs.msg import MarkerArray

from riemannian_planner_interfaces.msg import CollisionObject, PlanStatus
from riemannian_planner_interfaces.srv import ApplyCollisionObjects, ClearScene, PlanTrajectory

from . import faults
from .parameters import PARAMETERS, RUNTIME_PARAMETERS, NodeConfig, workcell_parameters
from . import scene as scene_msgs
from ..clearance import Clearance
from ..collision import RobotGeometry, robot_geometry
from .conversions import check_trajectory, joint_state_to_vectors, result_to_joint_trajectory
from ..exceptions import InvalidRequest, ModelError, PlannerError, TimedOut
from .answers import (E, GOAL_TYPE, RESULT_TYPE, SRV_EVENT, Answer, Job, describe_active,
                      error_code)
from .recording import QOS_TRANSIENT_LOCAL, PlanLog, recover_directory
from ..limits import load_joint_limits
from ..model import RobotModel, bundled_urdf, default_srdf, load_urdf_text
from ..search import Planner, exceeded_limits
from ..search.request import solve
from .scheduler import Scheduler

__all__ = ['PlannerNode', 'main']

# A depth far above any burst a client sends: requests must reach the node's own queue, which
# answers "busy" beyond max_queue (at the default depth of 10 a burst of 24 lost 12-14).
REQUEST_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


def _crash_answer(exc: BaseException) -> Answer:
    return Answer(False, E.CRASH, f'internal error: {type(exc).__name__}: {exc}',
                  JointTrajectory())


class PlannerNode(Node):
    """The planning node. See the module docstring for its interfaces."""

    def __init__(self, **kwargs):
        super().__init__('riemannian_planner', **kwargs)
        self._declare_parameters()
        self.config = NodeConfig.from_parameters(self._parameter_values())
        self._io_group = MutuallyExclusiveCallbackGroup()
        self._plan_group = ReentrantCallbackGroup()
        self._robot_description_msg = None
        self.stats = collections.Counter()
        self._answer_lock = threading.Lock()
        self._answer_next = 0.0
        self._faults = faults.active()
        if self._faults:
            self.get_logger().warning(f'FAULT INJECTION ACTIVE ({faults.ENV}): {self._faults}; '
                                      'this node damages its own results or log on purpose')
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST)
        self.create_subscription(String, 'robot_description', self._on_robot_description,
                                 latched, callback_group=self._io_group)
        self._urdf_dir = ''   # relative mesh names resolve here (a URDF file's directory)
        #: the workcell in force (the parameters', then the topic's and services' changes)
        self.scene = self.config.scene()
        urdf, source = self._initial_robot_description()
        self.planner = self._make_planner(urdf)
        self.get_logger().info(
            f'robot model from {source}: {self.planner.model.n} planning joints '
            f'({", ".join(self.planner.model.joint_names)}), cost {self.config.cost}, '
            f'search {self.config.search}')
        self._urdf_text = self.planner.model.urdf_text
        self._latest_js = None
        self._latest_js_time = 0.0
        self._js_lock = threading.Lock()
        # The model builder: the newest robot description waits here for its own thread.
        self._model_lock = threading.Lock()
        self._model_pending = None
        self._model_thread = None
        self.log = PlanLog(self.config.resolved_log_dir, self.get_name(),
                           self.config.log_max_bytes,
                           report=lambda m: self.get_logger().warning(m),
                           preamble=self._log_preamble,
                           write_delay=float(self._faults.get('log_write_delay', 0.0)),
                           before_write=lambda: faults.raise_once('logger', self._faults))
        # Relative: a namespaced node (or a remapping) finds its robot's joint states.
        self.create_subscription(JointState, 'joint_states', self._on_joint_states, 10,
                                 callback_group=self._io_group)
        self._joint_states_topic = self.resolve_topic_name('joint_states')
        self.create_subscription(JointState, '~/goal', self._on_goal, 10,
                                 callback_group=self._io_group)
        self._traj_pub = self.create_publisher(JointTrajectory, '~/trajectory', 10)
        self._status_pub = self.create_publisher(PlanStatus, '~/status', 10)
        self.create_service(PlanTrajectory, '~/plan', self._on_plan_service,
                            qos_profile=REQUEST_QOS, callback_group=self._plan_group)
        self._action = ActionServer(self, PlanAction, '~/plan_trajectory',
                                    execute_callback=self._on_action_execute,
                                    goal_callback=lambda goal: GoalResponse.ACCEPT,
                                    cancel_callback=lambda handle: CancelResponse.ACCEPT,
                                    callback_group=self._plan_group,
                                    goal_service_qos_profile=REQUEST_QOS,
                                    result_service_qos_profile=REQUEST_QOS,
                                    cancel_service_qos_profile=REQUEST_QOS)
        latched_markers = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                     history=HistoryPolicy.KEEP_LAST)
        self._scene_pub = self.create_publisher(MarkerArray, '~/scene_markers', latched_markers)
        self._path_pub = self.create_publisher(MarkerArray, '~/planned_path', 10)
        self.create_subscription(CollisionObject, '~/collision_object', self._on_collision_object,
                                 100, callback_group=self._io_group)
        self.create_service(ApplyCollisionObjects, '~/apply_collision_objects',
                            self._on_apply_objects, callback_group=self._io_group)
        self.create_service(ClearScene, '~/clear_scene', self._on_clear_scene,
                            callback_group=self._io_group)
        self._publish_scene()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.scheduler = Scheduler(self._execute, self._abort, self.config.max_queue,
                                   report=self._report)
        self.scheduler.call_between(self._recover_logs)
        self.scheduler.start()
        self.get_logger().info(f'ready: service {self.resolve_service_name("~/plan")}, '
                               f'plan log in {self.config.resolved_log_dir}')

    def _report(self, level: str, message: str):
        if level == 'error':
            self.stats['worker_errors'] += 1
            self.get_logger().error(message)
        else:
            self.get_logger().warning(message)

    # --- parameters ------------------------------------------------------------------------

    def _declare_parameters(self):
        table = dict(PARAMETERS)
        self.declare_parameter('workcell_objects', PARAMETERS['workcell_objects'][0],
                               ParameterDescriptor(description=PARAMETERS['workcell_objects'][1],
                                                   read_only=True))
        del table['workcell_objects']
        ids = [x for x in self.get_parameter('workcell_objects').value if x]
        #: the workcell objects' parameters, declared by the ids workcell_objects names
        self._workcell_parameters = workcell_parameters(ids)
        for name, default in self._workcell_parameters.items():
            self.declare_parameter(name, default, ParameterDescriptor(
                description='a workcell object (see workcell_objects)', read_only=True))
        for name, (default, description, read_only, rng) in table.items():
            d = ParameterDescriptor(description=description, read_only=read_only)
            if rng is not None and isinstance(default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(rng[0]),
                                                             to_value=float(rng[1]))]
            elif rng is not None and isinstance(default, int) and not isinstance(default, bool):
                d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]),
                                                step=1)]
            self.declare_parameter(name, default, d)

    def _parameter_values(self, overrides=None) -> dict:
        values = {name: self.get_parameter(name).value for name in
                  list(PARAMETERS) + list(self._workcell_parameters)}
        values.update(overrides or {})
        return values

    def _on_set_parameters(self, params):
        try:
            changes = {p.name: p.value for p in params}
            bad = [n for n in changes if n not in RUNTIME_PARAMETERS and n in PARAMETERS]
            if bad:
                return SetParametersResult(
                    successful=False, reason=f'{", ".join(bad)} cannot change at run time '
                                             '(they need a model rebuild): restart the node')
            cfg = NodeConfig.from_parameters(self._parameter_values(changes))
            settings = cfg.planner_settings(self.planner.model.n)
            limits = None
            if 'joint_limits_file' in changes:
                limits = load_joint_limits(self.planner.model, cfg.joint_limits_file)
        except Exception as exc:  # noqa: BLE001 - a bad value is refused, the node goes on
            return SetParametersResult(successful=False, reason=f'{type(exc).__name__}: {exc}')
        self.config = cfg
        self.scheduler.max_queue = cfg.max_queue

        def apply(planner=self.planner):
            planner.settings = settings  # between plans: a running plan keeps its own
            clearance = planner.limits.clearance
            if limits is not None:
                planner.set_limits(limits.with_clearance(clearance))
            if clearance is not None and clearance.margin != cfg.clearance:
                planner.set_scene(self.scene, cfg.clearance)
        self.scheduler.call_between(apply)
        return SetParametersResult(successful=True)

    # --- robot model -----------------------------------------------------------------------

    def _initial_robot_description(self):
        if self.config.robot_description:
            return self.config.robot_description, 'the robot_description parameter'
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.config.robot_description_timeout and \
                self._robot_description_msg is None:
            rclpy.spin_once(self, timeout_sec=0.05)
        if self._robot_description_msg is not None:
            return self._robot_description_msg, 'the robot_description topic'
        if self.config.urdf_path:
            self._urdf_dir = os.path.dirname(os.path.abspath(self.config.urdf_path))
            return load_urdf_text(self.config.urdf_path), f'urdf_path {self.config.urdf_path}'
        path = bundled_urdf('ur5')
        self._urdf_dir = os.path.dirname(path)
        return load_urdf_text(path), f'the bundled UR5 ({path})'

    def _make_planner(self, urdf: str) -> Planner:
        """The planner of a robot, with the default cost's functions built (and compiled).

        Building them is thousands of small CasADi calls that each release the GIL; done
        lazily in the first plan while a 1 kHz /joint_states stream keeps the executor busy,
        it took 15-20 s instead of 0.2 s. So they are built here: before the node serves, or
        in the model builder's thread when the robot description changes.
        """
        model = RobotModel(urdf, **self.config.model_kwargs())
        limits = load_joint_limits(model, self.config.joint_limits_file)
        geometry = self._geometry(model)
        if geometry is not None:
            limits = limits.with_clearance(Clearance(geometry, self.scene, self.config.clearance))
        planner = Planner(model, self.config.planner_settings(model.n), limits)
        planner.problem(planner.settings.cost)
        return planner

    def _geometry(self, model) -> Optional[RobotGeometry]:
        """The robot's collision geometry (None: collision_checking off, or no <collision>
        in the URDF). Meshes resolve through package:// (mesh_directories, the ament index) or
        beside the URDF file; an SRDF's disabled pairs are not checked."""
        cfg = self.config
        if not cfg.collision_checking:
            return None
        try:
            from ament_index_python.packages import get_package_share_directory as lookup
        except ImportError:  # pragma: no cover - rclpy brings it
            lookup = None
        srdf = cfg.robot_description_semantic or cfg.srdf_path or default_srdf(model.urdf_text)
        try:
            return robot_geometry(model, srdf, cfg.mesh_directories, self._urdf_dir, lookup)
        except ModelError as exc:
            raise ModelError(f'{exc} (the collision geometry: give mesh_directories the '
                             'directory that holds the package, or collision_checking false to '
                             'plan without any geometry)') from None

    def _on_robot_description(self, msg: String):
        if not hasattr(self, 'planner'):
            self._robot_description_msg = msg.data
            return
        with self._model_lock:
            if msg.data in (self._urdf_text, self._model_pending):
                return
            self._model_pending = msg.data
            if self._model_thread is None or not self._model_thread.is_alive():
                self._model_thread = threading.Thread(target=self._build_models, daemon=True,
                                                      name='riemannian_planner-model')
                self._model_thread.start()

    def _build_models(self):
        """The model builder's thread: builds the newest pending description (a description
        that arrives during a build waits; older waiting ones are superseded)."""
        while True:
            with self._model_lock:
                urdf, self._model_pending = self._model_pending, None
                if urdf is None:
                    self._model_thread = None
                    return
            t0 = time.monotonic()
            try:
                faults.raise_once('model', self._faults)
                planner = self._make_planner(urdf)
            except Exception as exc:  # noqa: BLE001 - any failure refuses the model, no more
                self.stats['models_refused'] += 1
                self.get_logger().error(f'new robot_description refused, keeping the current '
                                        f'model: {type(exc).__name__}: {exc}')
                continue
            self.get_logger().info(f'new robot_description built in '
                                   f'{time.monotonic() - t0:.2f} s; it serves the next plans')
            self.scheduler.call_between(lambda p=planner, u=urdf: self._install_model(p, u))

    def _install_model(self, planner: Planner, urdf: str):
        """In the worker, between plans: later plans use the new model."""
        self.planner.retire()
        self.planner = planner
        self._urdf_text = urdf
        self.stats['models_installed'] += 1
        self.log.write_plan([(f'{self.get_fully_qualified_name()}/robot_description',
                              'std_msgs/msg/String', String(data=urdf), self._now_ns(),
                              QOS_TRANSIENT_LOCAL)])
        self.get_logger().info(f'new robot_description: {planner.model.n} planning joints '
                               f'({", ".join(planner.model.joint_names)})')

    # --- the workcell ----------------------------------------------------------------------

    @property
    def base_frame(self) -> str:
        return scene_msgs.root_link(self._urdf_text)

    def _set_scene(self, scene):
        """Hold ``scene`` from the next plan on (applied between plans)."""
        self.scene = scene

        def apply(planner=self.planner):
            if planner.limits.clearance is not None:
                planner.set_scene(scene)
        self.scheduler.call_between(apply)
        self._publish_scene()

    def _publish_scene(self):
        self._scene_pub.publish(scene_msgs.scene_markers(self.scene, self.base_frame))

    def _apply(self, objects) -> str:
        """Apply CollisionObject messages (all or none); the error's text when refused."""
        if self.planner.limits.clearance is None:
            return 'the node holds no collision geometry (collision_checking is false or ' \
                   'the URDF has no <collision> elements)'
        try:
            new = scene_msgs.apply_objects(self.scene, objects, self.base_frame)
        except PlannerError as exc:
            self.stats['scene_refused'] += 1
            return str(exc)
        self._set_scene(new)
        return ''

    def _on_collision_object(self, msg: CollisionObject):
        error = self._apply([msg])
        if error:
            self.get_logger().warning(f'collision object refused: {error}')

    def _on_apply_objects(self, request, response):
        error = self._apply(request.objects)
        response.success = not error
        response.object_count = len(self.scene)
        response.message = error or f'the scene holds {len(self.scene)} objects'
        return response

    def _on_clear_scene(self, request, response):
        if self.planner.limits.clearance is None:
            response.success, response.message = False, 'the node holds no collision geometry'
            return response
        self._set_scene(self.scene.__class__((), self.scene.max_objects))
        response.success, response.message = True, 'the scene is empty'
        return response

    # --- inputs ----------------------------------------------------------------------------

    def _on_joint_states(self, msg: JointState):
        with self._js_lock:
            if self._latest_js is None or not msg.name or set(msg.name) >= set(
                    self._latest_js.name):
                self._latest_js = msg
            else:  # partial joint_states (several publishers): merge by name
                merged = {n: (p, v) for n, p, v in self._js_items(self._latest_js)}
                merged.update({n: (p, v) for n, p, v in self._js_items(msg)})
                m = JointState(header=msg.header, name=list(merged))
                m.position = [merged[n][0] for n in m.name]
                m.velocity = [merged[n][1] for n in m.name]
                self._latest_js = m
            self._latest_js_time = time.monotonic()

    @staticmethod
    def _js_items(msg):
        vel = list(msg.velocity) if len(msg.velocity) == len(msg.name) else [0.0] * len(msg.name)
        pos = list(msg.position) if len(msg.position) == len(msg.name) else [float('nan')] * len(
            msg.name)
        return zip(msg.name, pos, vel)

    def _current_state(self) -> JointState:
        with self._js_lock:
            js, t = self._latest_js, self._latest_js_time
        if js is None:
            raise InvalidRequest('the start state is empty and no /joint_states message has '
                                 'arrived', 'joint_states')
        age = time.monotonic() - t
        if age > self.config.joint_states_timeout:
            raise InvalidRequest(f'the start state is empty and the latest /joint_states is '
                                 f'{age:.2f} s old (limit {self.config.joint_states_timeout} s)',
                                 'joint_states')
        return js

    def _new_job(self, source, start, goal, duration, cost, search, **kw) -> Job:
        now = time.monotonic()
        return Job(source, start, goal, duration, cost, search, received_ns=self._now_ns(),
                   received=now, deadline=now + self.config.time_limit, **kw)

    def _on_goal(self, msg: JointState):
        self.scheduler.offer_goal(self._new_job('topic', JointState(), msg, 0.0, '', ''))

    def _now_ns(self) -> int:
        """The node clock (simulated time under use_sim_time), for every stamp it writes."""
        return self.get_clock().now().nanoseconds

    # --- service and action ----------------------------------------------------------------

    def _submit(self, job: Job) -> Optional[Answer]:
        job.future = Future(executor=self.executor)
        job.future.add_done_callback(lambda _: None)  # wakes the executor on completion
        if not self.scheduler.submit(job):
            self.stats['busy'] += 1
            q = self.config.max_queue
            return Answer(False, E.PLANNING_FAILED,
                          f'busy: a plan is running and {self.scheduler.queued} requests are '
                          f'waiting (max_queue {q}); try again later', JointTrajectory())
        return None

    # Answers go out at most one per ANSWER_SPACING seconds. DDS delivers every response of a
    # service to every client's response reader, which keeps 10 unread answers by default (the
    # services' QoS): a burst answered all at once overflowed the readers of a loaded client
    # process (1-9 of 100 answers lost; with busy answers 10 ms apart, 21 of 100 over 10
    # clients were still lost on a loaded machine). Spaced 20 ms, the last of 83 busy answers of
    # a burst of 100 leaves 1.7 s after its request. Clients that send bursts should still keep
    # a response history as deep as their bursts.
    ANSWER_SPACING = 0.02

    async def _paced(self, answer: Answer) -> Answer:
        with self._answer_lock:
            now = time.monotonic()
            slot = max(now, self._answer_next)
            self._answer_next = slot + self.ANSWER_SPACING
        if slot - now > 1e-4:
            done = Future(executor=self.executor)
            timer = None

            def fire():
                timer.cancel()
                if not done.done():
                    done.set_result(None)
            timer = self.create_timer(slot - now, fire, callback_group=self._plan_group)
            await done
            self.destroy_timer(timer)
        return answer

    async def _on_plan_service(self, request, response):
        job = self._new_job('service', request.start, request.goal, request.duration,
                            request.cost, request.search, request_msg=request,
                            obstacles=tuple(request.obstacles))
        busy = self._submit(job)
        answer = await self._paced(busy if busy is not None else await job.future)
        return answer.fill(response)

    async def _on_action_execute(self, goal_handle):
        g = goal_handle.request
        job = self._new_job('action', g.start, g.goal, g.duration, g.cost, g.search,
                            goal_handle=goal_handle, request_msg=g,
                            obstacles=tuple(g.obstacles))
        busy = self._submit(job)
        answer = await self._paced(busy if busy is not None else await job.future)
        result = answer.fill(PlanAction.Result())
        if answer.error_code == E.PREEMPTED and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif answer.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result

    # --- the worker ------------------------------------------------------------------------

    def _recover_logs(self):
        """Unfinished logs of earlier (crashed) runs get a finished copy."""
        try:
            for path, count, why in recover_directory(self.config.resolved_log_dir,
                                                      exclude=self.log.paths):
                self.get_logger().warning(f'recovered {count} messages of an unfinished plan '
                                          f'log into {path} ({why or "complete"})')
        except OSError as exc:
            self.get_logger().warning(f'could not recover earlier plan logs: {exc}')

    def _answer(self, job: Job, answer: Answer):
        """Answer a job once (a second answer, e.g. after a worker restart, is dropped)."""
        if job.answered:
            return
        job.answered = True
        if job.future is not None and not job.future.done():
            job.future.set_result(answer)

    def _execute(self, job: Job):
        """In the worker: plan one job, publish and log it, answer it."""
        faults.raise_once('worker', self._faults)
        self.stats['plans'] += 1
        try:
            answer, start_used = self._plan(job)
        except Exception as exc:  # noqa: BLE001 - the node must keep serving
            self.get_logger().error(f'unexpected error in a plan: {type(exc).__name__}: {exc}\n'
                                    f'{traceback.format_exc()}')
            answer, start_used = _crash_answer(exc), None
        self._finish(job, answer, start_used)

    def _abort(self, job: Job, exc: BaseException):
        """Answer a job whose execution raised or whose worker died."""
        self._finish(job, _crash_answer(exc), None)

    def _finish(self, job: Job, answer: Answer, start_used):
        """Count, publish and log a job's answer, then answer it (whatever the logging does)."""
        self.stats['success' if answer.success else 'failure'] += 1
        try:
            self._publish_and_log(job, answer, start_used)
        except Exception as exc:  # noqa: BLE001 - the answer must still go out
            self.get_logger().error(f'publishing or logging a plan failed: {exc}\n'
                                    f'{traceback.format_exc()}')
        finally:
            self._answer(job, answer)

    def _plan(self, job: Job):
        job.started_ns = self._now_ns()
        t_plan = time.monotonic()
        planner = self.planner  # a model swap between plans does not affect this one
        model = planner.model
        start_msg = job.start
        try:
            if time.monotonic() >= job.deadline:
                limit = job.deadline - job.received
                raise TimedOut(limit, message=(
                    f'the request waited {time.monotonic() - job.received:.3g} s for the '
                    f'planner, past its time limit of {limit:.3g} s (the queue was long: lower '
                    'max_queue or raise time_limit)'))
            if job.source == 'topic' or not start_msg.name:
                start_msg = self._current_state()
            q0, v0 = joint_state_to_vectors(start_msg, model, 'start')
            qT, vT = joint_state_to_vectors(job.goal, model, 'goal')
            handle = job.goal_handle
            last = [0.0]

            def should_stop():
                faults.raise_once('solver', self._faults)
                return handle is not None and handle.is_cancel_requested

            def feedback(info):
                if handle is None or time.monotonic() - last[0] < 0.05:
                    return
                last[0] = time.monotonic()
                fb = PlanAction.Feedback(strategy=info['strategy'],
                                         continuation_step=int(info['continuation_step']),
                                         iteration=int(info['iteration']),
                                         residual=float(info['residual']),
                                         best_cost=float(info['best_cost']))
                handle.publish_feedback(fb)

            cfg = self.config
            obstacles = [scene_msgs.obstacle_from_msg(o, self.base_frame)
                         for o in job.obstacles]
            result = solve(planner, q0, v0, qT, vT, job.duration, job.cost, job.search,
                           obstacles=obstacles,
                           default_duration=cfg.default_duration,
                           duration_tolerance=cfg.duration_tolerance,
                           duration_scale=cfg.duration_scale,
                           shortest_rotation=cfg.continuous_short_way, should_stop=should_stop,
                           feedback=feedback, deadline=job.deadline)
            if 'plan_delay' in self._faults:
                time.sleep(float(self._faults['plan_delay']))
            if 'corrupt_result' in self._faults:
                kinds = self._faults['corrupt_result'].split(',')
                result = faults.corrupt(result, kinds[self.stats['corruptions'] % len(kinds)],
                                        model.lower)
                self.stats['corruptions'] += 1
            start = np.concatenate([q0, v0])
            goal = np.concatenate([qT, vT])
            problem = check_trajectory(result, model, start, goal, limits=planner.limits,
                                       checker=planner.checker(
                                           planner.request_limits_of(obstacles)))
            if problem is not None:
                return Answer(False, E.INVALID_MOTION_PLAN,
                              f'the solver returned a trajectory that fails a check: {problem}',
                              JointTrajectory()), start_msg
            # Only in the opt-out mode can a returned trajectory exceed a limit.
            exceeded = [] if result.limits_enforced else exceeded_limits(result, model)
            message = result.message
            if exceeded:
                message += '; exceeds URDF limits at this duration: ' + ', '.join(exceeded)
            traj = result_to_joint_trajectory(result, with_effort=True)
            self._publish_path(model, result)
            return Answer(True, E.SUCCESS, message, traj, cost=result.cost,
                          interpolation_cost=result.interpolation_cost,
                          duration=result.duration, solve_time=result.solve_time,
                          iterations=result.iterations, search=result.search,
                          strategy=result.strategy, certified=result.certified,
                          residual=result.residual,
                          limits_exceeded=bool(exceeded),
                          limits_enforced=result.limits_enforced,
                          active_constraints=describe_active(result.active_constraints)
                          ), start_msg
        except (PlannerError, ModelError) as exc:
            # A failure's solve time is the time spent before it (a time-out's is the limit
            # plus the step that was running when the limit passed).
            best = getattr(exc, 'best_duration', None)  # a duration search cut short
            shortest = getattr(exc, 'shortest_feasible', None)  # infeasible at its duration
            return Answer(False, error_code(exc), str(exc), JointTrajectory(),
                          duration=float(best) if best is not None else 0.0,
                          solve_time=time.monotonic() - t_plan,
                          shortest_feasible_duration=float(shortest or 0.0)), start_msg

    def _publish_path(self, model, result):
        frame = scene_msgs.end_effector_frame(model)
        if frame is None or result.trajectory is None:
            return
        q = result.trajectory.q
        step = max(1, len(q) // 200)
        pts = np.asarray(model.frame_position(frame).map(len(q[::step]))(q[::step].T)).T
        self._path_pub.publish(scene_msgs.path_markers(pts, self.base_frame))

    def _publish_and_log(self, job: Job, answer: Answer, start_used):
        now = self._now_ns()
        status = PlanStatus(plan_id=self.stats['plans'], source=job.source,
                            success=answer.success,
                            error_code=answer.error_code, message=answer.message,
                            cost=float(answer.cost), duration=float(answer.duration),
                            solve_time=float(answer.solve_time), iterations=answer.iterations,
                            strategy=answer.strategy)
        status.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(status)
        name = self.get_fully_qualified_name()
        # The limits in force with every plan (replay holds the same ones).
        records = [(f'{name}/limits', 'std_msgs/msg/String', String(data=json.dumps(dict(
            enforced=bool(self.planner.settings.enforce_limits),
            joints=self.planner.limits.to_dict()))), job.received_ns),
            # The workcell in force (and the request's own obstacles): replay plans in it.
            (f'{name}/scene', 'std_msgs/msg/String', String(data=json.dumps(dict(
                enabled=self.planner.limits.clearance is not None,
                margin=self.config.clearance, objects=self.scene.to_list(),
                request_objects=[scene_msgs.obstacle_from_msg(o, self.base_frame).to_dict()
                                 for o in job.obstacles] if self._valid(job) else []))),
             job.received_ns)]
        published = None
        if job.source == 'topic':
            if start_used is not None:
                records.append((self._joint_states_topic, 'sensor_msgs/msg/JointState', start_used,
                                job.started_ns))
            records.append((f'{name}/goal', 'sensor_msgs/msg/JointState', job.goal,
                            job.received_ns))
            if answer.success:
                published = answer.trajectory
                if not self.config.publish_effort:
                    published = copy.deepcopy(published)
                    for p in published.points:
                        p.effort = []
                self._traj_pub.publish(published)
                records.append((f'{name}/trajectory', 'trajectory_msgs/msg/JointTrajectory',
                                published, now))
        elif job.source == 'service':
            records.extend(self._service_events(job, answer, name, now))
        else:
            goal = PlanAction.Goal(start=job.start, goal=job.goal, duration=job.duration,
                                   cost=job.cost, search=job.search)
            records.append((f'{name}/plan_trajectory/goal', GOAL_TYPE, goal, job.received_ns))
            records.append((f'{name}/plan_trajectory/result', RESULT_TYPE,
                            answer.fill(PlanAction.Result()), now))
        records.append((f'{name}/status', 'riemannian_planner_interfaces/msg/PlanStatus',
                        status, now + 1))
        if not self.log.write_plan(records):
            self.stats['log_failures'] += 1

    def _valid(self, job) -> bool:
        try:
            for o in job.obstacles:
                scene_msgs.obstacle_from_msg(o, self.base_frame)
            return True
        except PlannerError:
            return False

    def _log_preamble(self):
        """The robot description and the parameters, at the start of every log file."""
        name = self.get_fully_qualified_name()
        now = self._now_ns()
        params = yaml.safe_dump({name.lstrip('/'): {'ros__parameters': {
            k: v for k, v in self._parameter_values().items() if k != 'robot_description'}}})
        return [(f'{name}/robot_description', 'std_msgs/msg/String',
                 String(data=self._urdf_text), now, QOS_TRANSIENT_LOCAL),
                (f'{name}/parameters', 'std_msgs/msg/String', String(data=params), now,
                 QOS_TRANSIENT_LOCAL)]

    def _service_events(self, job, answer, name, now):
        self.stats['service_sequence'] += 1
        seq = self.stats['service_sequence']
        req_event = PlanTrajectory.Event()
        req_event.info = ServiceEventInfo(event_type=ServiceEventInfo.REQUEST_RECEIVED,
                                          sequence_number=seq)
        req_event.info.stamp.sec, req_event.info.stamp.nanosec = divmod(job.received_ns,
                                                                        1_000_000_000)
        req_event.request.append(job.request_msg)
        res_event = PlanTrajectory.Event()
        res_event.info = ServiceEventInfo(event_type=ServiceEventInfo.RESPONSE_SENT,
                                          sequence_number=seq)
        res_event.info.stamp.sec, res_event.info.stamp.nanosec = divmod(now, 1_000_000_000)
        res_event.response.append(answer.fill(PlanTrajectory.Response()))
        topic = f'{name}/plan/_service_event'
        return [(topic, SRV_EVENT, req_event, job.received_ns), (topic, SRV_EVENT, res_event,
                                                                 now)]

    def destroy_node(self):
        self.scheduler.stop()
        for job in self.scheduler.drain():
            self._answer(job, Answer(False, E.FAILURE, 'the node is shutting down',
                                     JointTrajectory()))
        self.log.close()
        super().destroy_node()


def main(args=None):
    # The worker thread's many short GIL-releasing calls (CasADi, LAPACK) each wait for the
    # executor's threads to give the GIL back; a shorter switch interval bounds that wait.
    sys.setswitchinterval(5e-4)
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = PlannerNode()
        except (PlannerError, ModelError) as exc:
            print(f'riemannian_planner_node: cannot start: {exc}', file=sys.stderr)
            return 1
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
