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

Lifecycle (a managed node, ``rclpy.lifecycle``; ``~/change_state`` and the other services of
lifecycle_msgs): ``configure`` loads the model and builds and compiles its functions and starts
the worker; ``activate`` starts serving; ``deactivate`` stops: the plan under way stops at its
next solver step, it and every waiting request are answered ``NOT_ACTIVE``, and later requests
(service, action, topic goal) are refused with that code; ``cleanup`` stops the worker and
releases the model (the plan log's file is finished); ``shutdown`` does what is needed of these
from any state. ``autostart`` (default true) configures and activates at start. The node
publishes its health on ``/diagnostics`` (:mod:`.diagnostics`) every second and on a change.

Size: the node's callbacks (service, action, topics, parameters, robot descriptions, the
workcell's topic and services) and their hand-over to the scheduler, and the lifecycle
transitions that start and stop those parts; the scheduling itself (:mod:`.scheduler`), the
answers and error codes (:mod:`.answers`), the request solving
(:mod:`riemannian_planner.search.request`), the workcell's messages and markers (:mod:`.scene`),
the log (:mod:`.recording`) and the health's statuses (:mod:`.diagnostics`) are modules of their
own.
"""
from __future__ import annotations

import collections
import copy
import datetime
import json
import math
import os
import sys
import threading
import time
import traceback
import xml.etree.ElementTree as ET
from typing import Optional

import numpy as np
import rclpy
import yaml
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, HistoryPolicy
from rclpy.task import Future
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from service_msgs.msg import ServiceEventInfo
from trajectory_msgs.msg import JointTrajectory

from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
from visualization_msgs.msg import MarkerArray

from riemannian_planner_interfaces.msg import CollisionObject, PlanStatus
from riemannian_planner_interfaces.srv import ApplyCollisionObjects, ClearScene, PlanTrajectory

from . import diagnostics
from . import faults
from .parameters import PARAMETERS, RUNTIME_PARAMETERS, NodeConfig, workcell_parameters
from . import scene as scene_msgs
from ..clearance import Clearance
from ..collision import RobotGeometry, robot_geometry
from ..sampling import quintic_interpolation
from .conversions import PlanCall, result_to_joint_trajectory
from ..exceptions import Cancelled, InvalidRequest, ModelError, PlannerError, TimedOut
from .answers import (E, GOAL_TYPE, RESULT_TYPE, SRV_EVENT, Answer, Job, describe_active,
                      error_code)
from .recording import QOS_TRANSIENT_LOCAL, PlanLog, recover_directory
from ..limits import load_joint_limits
from ..model import RobotModel, bundled_urdf, default_srdf, load_urdf_text
from ..search import Planner, exceeded_limits
from ..search.settings import MAX_TIME_BUDGET
from .scheduler import Scheduler

__all__ = ['PlannerNode', 'main']

# A depth far above any burst a client sends: requests must reach the node's own queue, which
# answers "busy" beyond max_queue (at the default depth of 10 a burst of 24 lost 12-14).
REQUEST_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


def _crash_answer(exc: BaseException) -> Answer:
    return Answer(False, E.CRASH, f'internal error: {type(exc).__name__}: {exc}',
                  JointTrajectory())


def _code_name(code: int) -> str:
    names = [k for k, v in vars(E).items() if k.isupper() and v == code]
    return f'{names[0] if names else "CODE"} ({code})'


# How long past its request's time limit a deactivation waits for the plan under way (which
# stops at its next solver step, well before its limit): a plan ends by its limit plus the
# solver step then running.
STOP_WAIT = 10.0


class PlannerNode(LifecycleNode):
    """The planning node. See the module docstring for its interfaces."""

    def __init__(self, **kwargs):
        super().__init__('riemannian_planner', **kwargs)
        self._declare_parameters()
        self.config = NodeConfig.from_parameters(self._parameter_values())
        self._io_group = MutuallyExclusiveCallbackGroup()
        self._plan_group = ReentrantCallbackGroup()
        self._robot_description_msg = None
        self.stats = collections.Counter()
        #: set while the node is active: requests are planned (see on_activate)
        self._serving = threading.Event()
        self._stop_reason = 'not active'   # what the last _stop_serving said
        self._releasing = False   # a cleanup or shutdown is stopping the worker
        # Held while a request is admitted and while serving stops (no request slips past a
        # deactivation's drain).
        self._state_lock = threading.Lock()
        self._scene_lock = threading.Lock()   # self.scene, against a plan's last check
        #: the planner (None while unconfigured) and its scheduler (None: not configured)
        self.planner: Optional[Planner] = None
        self.scheduler: Optional[Scheduler] = None
        self._generation = 0   # counts configurations: a model built for an earlier one waits
        self._configure_error = None
        self._robot_name = ''
        self._last_plan = None   # (wall-clock ns, answer) of the last finished plan
        self._last_error = ''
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
        self._urdf_text = ''
        # The measured state, joint by joint: name -> (position, velocity, receipt time), of
        # the names the robot model knows (several publishers each give some of them)
        self._measured = {}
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
        self._traj_pub = self.create_publisher(JointTrajectory, '~/trajectory', 10)
        self._status_pub = self.create_publisher(PlanStatus, '~/status', 10)
        latched_markers = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                     history=HistoryPolicy.KEEP_LAST)
        self._scene_pub = self.create_publisher(MarkerArray, '~/scene_markers', latched_markers)
        self._path_pub = self.create_publisher(MarkerArray, '~/planned_path', 10)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Absolute: the robot's diagnostics aggregate there whatever the node's namespace.
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_lock = threading.Lock()
        self._diag_last = None
        self.create_timer(1.0, lambda: self.publish_diagnostics(force=True),
                          callback_group=MutuallyExclusiveCallbackGroup())
        #: the node spins itself while it waits for a robot description (in the constructor,
        #: before any executor; a transition's wait leaves it to the executor's threads)
        self._spin_self = True
        if self.config.autostart:
            # As before the lifecycle: a start that cannot configure stops with the reason,
            # and the requests' interfaces appear once the node serves.
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise self._configure_error or ModelError('configure failed')
            if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                raise PlannerError('activate failed')
        else:
            self.get_logger().info(
                f'unconfigured (autostart false): configure and activate it through '
                f'{self.resolve_service_name("~/change_state")} (ros2 lifecycle set '
                f'{self.get_fully_qualified_name()} configure, then activate)')
        self._spin_self = False
        self._create_request_interfaces()
        self.publish_diagnostics()

    def _create_request_interfaces(self):
        """The requests' service, action and topic, and the workcell's (they refuse what the
        lifecycle state does not allow)."""
        self.create_subscription(JointState, '~/goal', self._on_goal, 10,
                                 callback_group=self._io_group)
        self.create_service(PlanTrajectory, '~/plan', self._on_plan_service,
                            qos_profile=REQUEST_QOS, callback_group=self._plan_group)
        self._action = ActionServer(self, PlanAction, '~/plan_trajectory',
                                    execute_callback=self._on_action_execute,
                                    goal_callback=lambda goal: GoalResponse.ACCEPT,
                                    cancel_callback=self._on_cancel,
                                    callback_group=self._plan_group,
                                    goal_service_qos_profile=REQUEST_QOS,
                                    result_service_qos_profile=REQUEST_QOS,
                                    cancel_service_qos_profile=REQUEST_QOS)
        self.create_subscription(CollisionObject, '~/collision_object', self._on_collision_object,
                                 100, callback_group=self._io_group)
        self.create_service(ApplyCollisionObjects, '~/apply_collision_objects',
                            self._on_apply_objects, callback_group=self._io_group)
        self.create_service(ClearScene, '~/clear_scene', self._on_clear_scene,
                            callback_group=self._io_group)

    def _report(self, level: str, message: str):
        if level == 'error':
            self.stats['worker_errors'] += 1
            self.get_logger().error(message)
        else:
            self.get_logger().warning(message)
        self.publish_diagnostics()

    # --- lifecycle -------------------------------------------------------------------------

    @property
    def lifecycle_state(self) -> str:
        """The lifecycle state's label: unconfigured, inactive, active, finalized, or a
        transition's (configuring, ...)."""
        return self._state_machine.current_state[1]

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the model, build and compile its functions, start the worker (the slow part,
        before the system goes live); the parameters and the workcell are read afresh."""
        t0 = time.monotonic()
        try:
            self.config = NodeConfig.from_parameters(self._parameter_values())
            self.scene = self.config.scene()
            urdf, source = self._initial_robot_description()
            planner = self._make_planner(urdf)
        except Exception as exc:  # noqa: BLE001 - refused with its reason; still unconfigured
            self._configure_error = exc
            self.get_logger().error(f'configure failed, the node stays unconfigured: '
                                    f'{type(exc).__name__}: {exc}')
            return TransitionCallbackReturn.FAILURE
        self._configure_error = None
        self.get_logger().info(
            f'robot model from {source}: {planner.model.n} planning joints '
            f'({", ".join(planner.model.joint_names)}), cost {self.config.cost}, '
            f'search {self.config.search}; configured in {time.monotonic() - t0:.2f} s')
        scheduler = Scheduler(self._execute, self._abort, self.config.max_queue,
                              report=self._report)
        scheduler.call_between(self._recover_logs)
        scheduler.start()
        with self._diag_lock:
            self.scheduler = scheduler   # first: a configured node (a planner) has a worker
            self._install_planner(planner, planner.model.urdf_text)
        self._publish_scene()
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._serving.set()
        self.get_logger().info(f'ready: service {self.resolve_service_name("~/plan")}, '
                               f'plan log in {self.config.resolved_log_dir}')
        self.publish_diagnostics()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_serving('deactivated')
        self.get_logger().info('inactive: requests are refused (NOT_ACTIVE) until activated')
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info('unconfigured: the model is released')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_serving('shutting down')
        self._release()
        self.get_logger().info('finalized: requests are refused (NOT_ACTIVE); stop the '
                               'process to end it')
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.get_logger().error(f'a lifecycle transition from {state.label} raised; the '
                                'node is unconfigured')
        self._stop_serving('failing')
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _not_active(self, what: str = '') -> Answer:
        """The answer of a request the node's lifecycle state does not plan (NOT_ACTIVE)."""
        self.stats['refused_inactive'] += 1
        state, name = self.lifecycle_state, self.get_fully_qualified_name()
        if state == 'finalized':
            todo = 'it was shut down: start the node again'
        elif state == 'unconfigured':
            todo = f'configure and activate it (ros2 lifecycle set {name} configure, then ' \
                   'activate) and try again'
        else:
            todo = f'activate it (ros2 lifecycle set {name} activate) and try again'
        return Answer(False, E.NOT_ACTIVE, what or f'the node is {state}: it does not plan; '
                      f'{todo}', JointTrajectory())

    def _stop_serving(self, why: str):
        """Refuse from now on; the waiting requests and topic goal are answered NOT_ACTIVE and
        the plan under way stops at its next solver step (answered NOT_ACTIVE too)."""
        with self._state_lock:
            was = self._serving.is_set()
            self._stop_reason = why
            self._serving.clear()
            waiting = self.scheduler.drain() if self.scheduler is not None else []
        for job in waiting:
            self._refuse(job, self._not_active(f'the node was {why} before this request was '
                                               'planned; activate it and try again'))
        if waiting:
            self.get_logger().warning(f'{why}: {len(waiting)} waiting request(s) answered '
                                      'NOT_ACTIVE')
        scheduler = self.scheduler
        if was and scheduler is not None:
            # Nothing plans once this returns (a cleanup may release the model next).
            wait = self.config.time_limit + STOP_WAIT
            end = time.monotonic() + wait
            while scheduler.busy and time.monotonic() < end:
                time.sleep(0.01)
            if scheduler.busy:
                self.get_logger().error(f'{why}: the plan under way did not stop within '
                                        f'{wait:g} s')
        self.publish_diagnostics()

    def _refuse(self, job: Job, answer: Answer):
        """Answer a job that is not planned (a topic goal's answer is its ~/status)."""
        if job.source == 'topic':
            # plan_id 0: not a plan (plans count 1, 2, ...)
            status = PlanStatus(plan_id=0, source='topic', success=False,
                                error_code=answer.error_code, message=answer.message)
            status.stamp = self.get_clock().now().to_msg()
            self._publish(self._status_pub, status)
        self._answer(job, answer)

    def _release(self):
        """Stop the worker, release the model, finish the log's file (configured -> not)."""
        scheduler = self.scheduler
        if scheduler is not None:
            self._releasing = True   # the health reports say "stopping", not "worker dead"
            scheduler.stop()
            for job in scheduler.drain():   # none: serving stopped first
                self._refuse(job, self._not_active())
        with self._diag_lock:   # no health report sees half of it
            if scheduler is not None:
                self.stats['restarts'] += scheduler.restarts
                self.scheduler = None
            self._generation += 1   # a model being built for this configuration is dropped
            if self.planner is not None:
                self.planner.retire()
                self.planner = None
            self._urdf_text = ''
            self._releasing = False
        self.log.close()
        self.publish_diagnostics()

    # --- diagnostics -----------------------------------------------------------------------

    def _health(self) -> diagnostics.Health:
        planner, scheduler, log = self.planner, self.scheduler, self.log
        stage, building, compile_error = '', False, ''
        if planner is not None:
            prob = planner.built_problem(planner.settings.cost)
            if prob is not None:
                stage, building = prob.stage, prob.building
                compile_error = prob.compile_error or ''
            else:
                stage = 'interpreted'
        last = self._last_plan
        stamp, result, solve_time = '', '', 0.0
        if last is not None:
            ns, answer = last
            stamp = datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc).isoformat()
            result, solve_time = _code_name(answer.error_code), answer.solve_time
        return diagnostics.Health(
            node=self.get_name(), state=self.lifecycle_state, configured=planner is not None,
            robot=self._robot_name if planner is not None else '',
            joints=tuple(planner.model.joint_names) if planner is not None else (),
            configure_error=str(self._configure_error or ''),
            stage=stage, building=building, compile_error=compile_error,
            worker_alive=scheduler is not None and scheduler.alive, stopping=self._releasing,
            restarts=self.stats['restarts'] + (scheduler.restarts if scheduler else 0),
            queued=scheduler.queued if scheduler is not None else 0,
            busy=scheduler is not None and scheduler.busy,
            plans=self.stats['plans'], succeeded=self.stats['success'],
            failed=self.stats['failure'], refused_busy=self.stats['busy'],
            refused_inactive=self.stats['refused_inactive'], last_plan_stamp=stamp,
            last_plan_result=result, last_solve_time=float(solve_time),
            last_error=self._last_error, log_failed=log.failed, log_error=log.error,
            log_missed=log.missed, log_resumptions=log.resumptions, log_path=log.path or '')

    def publish_diagnostics(self, force: bool = False):
        """Publish the health on /diagnostics when it changed (a status's level or message),
        or always with ``force`` (the 1 Hz timer)."""
        if not self.context.ok():   # the process is ending (after SIGINT): nobody listens
            return
        try:
            with self._diag_lock:
                array = diagnostics.diagnostic_array(self._health(),
                                                     self.get_clock().now().to_msg())
                sig = diagnostics.signature(array)
                if not force and sig == self._diag_last:
                    return
                self._diag_last = sig
                self._diag_pub.publish(array)
        except Exception as exc:  # noqa: BLE001 - health reports must not stop the node
            self.get_logger().error(f'publishing diagnostics failed: {type(exc).__name__}: '
                                    f'{exc}', throttle_duration_sec=10.0)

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
            planner, scheduler = self.planner, self.scheduler
            if planner is None or scheduler is None:
                # Unconfigured: checked against the model at the next configure.
                self.config = cfg
                return SetParametersResult(successful=True)
            settings = cfg.planner_settings(planner.model.n)
            limits = None
            if 'joint_limits_file' in changes:
                limits = load_joint_limits(planner.model, cfg.joint_limits_file)
                # New limits are constants of the barrier functions' code: compiled here,
                # while plans go on with the old ones (this call answers once they are), and
                # loaded from the cache between plans. Compiled between plans, with a cold
                # cache, they held the waiting requests 55-90 s (a hostile-user run).
                try:
                    planner.compile_limits_ahead(limits.with_clearance(
                        planner.limits.clearance))
                except Exception as exc:  # noqa: BLE001 - set_limits builds them then
                    self.get_logger().warning(f'limits not compiled ahead: {exc}')
        except Exception as exc:  # noqa: BLE001 - a bad value is refused, the node goes on
            return SetParametersResult(successful=False, reason=f'{type(exc).__name__}: {exc}')
        self.config = cfg
        scheduler.max_queue = cfg.max_queue

        def apply(planner=planner):
            planner.settings = settings  # between plans: a running plan keeps its own
            clearance = planner.limits.clearance
            if limits is not None:
                planner.set_limits(limits.with_clearance(clearance))
            if clearance is not None and clearance.margin != cfg.clearance:
                planner.set_scene(self.scene, cfg.clearance)
            planner.prepare()   # a new cost, search mode or enforce_limits: built now
        scheduler.call_between(apply)
        return SetParametersResult(successful=True)

    # --- robot model -----------------------------------------------------------------------

    def _initial_robot_description(self):
        if self.config.robot_description:
            return self.config.robot_description, 'the robot_description parameter'
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.config.robot_description_timeout and \
                self._robot_description_msg is None:
            if self._spin_self:   # autostart, in the constructor
                rclpy.spin_once(self, timeout_sec=0.05)
            else:   # a transition: the executor's other threads deliver it
                time.sleep(0.05)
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
        if geometry is None and self.config.collision_checking and len(self.scene):
            # Planning on would send motions through the workcell without a word: a
            # robot_state_publisher that republishes a description without collision tags
            # must not turn the table off (refused, as any bad description is)
            raise ModelError(
                f'the robot description has no <collision> elements, so nothing could keep '
                f'the motions clear of the scene\'s {len(self.scene)} objects '
                f'({", ".join(self.scene.obstacles)}): give a description with collision '
                'geometry, or collision_checking false to plan without any')
        if geometry is not None:
            limits = limits.with_clearance(Clearance(geometry, self.scene, self.config.clearance))
        planner = Planner(model, self.config.planner_settings(model.n), limits)
        planner.prepare()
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
        # The newest one configures the node next time; a configured node builds it now.
        self._robot_description_msg = msg.data
        if self.planner is None:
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
            generation = self._generation
            try:
                faults.raise_once('model', self._faults)
                planner = self._make_planner(urdf)
                if 'model_delay' in self._faults:
                    self.get_logger().info('fault injection: the built model waits '
                                           f'{self._faults["model_delay"]} s')
                    time.sleep(float(self._faults['model_delay']))
            except Exception as exc:  # noqa: BLE001 - any failure refuses the model, no more
                self.stats['models_refused'] += 1
                self.get_logger().error(f'new robot_description refused, keeping the current '
                                        f'model: {type(exc).__name__}: {exc}')
                continue
            scheduler = self.scheduler
            if generation != self._generation or scheduler is None:
                planner.retire()   # built for a configuration that was cleaned up since
                self.get_logger().info('a robot_description built for an earlier '
                                       'configuration is dropped (the next configure reads '
                                       'the newest one)')
                continue
            self.get_logger().info(f'new robot_description built in '
                                   f'{time.monotonic() - t0:.2f} s; it serves the next plans')
            scheduler.call_between(
                lambda p=planner, u=urdf, g=generation: self._install_model(p, u, g))

    def _install_planner(self, planner: Planner, urdf: str):
        self.planner = planner
        self._urdf_text = urdf
        try:
            self._robot_name = ET.fromstring(urdf).get('name') or ''
        except ET.ParseError:  # pragma: no cover - the model was built from it
            self._robot_name = ''
        if self.config.collision_checking and planner.limits.clearance is None:
            self.get_logger().warning(
                'the robot description has no <collision> elements: its links are not '
                'checked against each other, and obstacles are refused until a description '
                'with collision geometry is installed')
        free = planner.limits.unlimited()
        if free and self.config.enforce_limits:
            self.get_logger().warning(
                f'{free}: the robot description gives none or 0, which is no limit (as '
                'MoveIt reads it); a joint_limits.yaml (joint_limits_file) may set one')

    def _install_model(self, planner: Planner, urdf: str, generation: int):
        """In the worker, between plans: later plans use the new model."""
        if generation != self._generation or self.planner is None:
            planner.retire()
            return
        self.planner.retire()
        self._install_planner(planner, urdf)
        self._apply_scene()   # (a scene change during its build went to the old planner)
        self.stats['models_installed'] += 1
        self.log.write_plan([(f'{self.get_fully_qualified_name()}/robot_description',
                              'std_msgs/msg/String', String(data=urdf), self._now_ns(),
                              QOS_TRANSIENT_LOCAL)])
        self.get_logger().info(f'new robot_description: {planner.model.n} planning joints '
                               f'({", ".join(planner.model.joint_names)})')
        self.publish_diagnostics()

    # --- the workcell ----------------------------------------------------------------------

    @property
    def base_frame(self) -> str:
        return scene_msgs.root_link(self._urdf_text)

    def _set_scene(self, scene):
        """Hold ``scene`` from the next plan on (applied between plans). It waits while a
        plan's answer is checked against the scene and goes out (Node._finish)."""
        with self._scene_lock:
            self.scene = scene
        self.scheduler.call_between(self._apply_scene)
        self._publish_scene()

    def _apply_scene(self):
        """In the worker, between plans: the planner in force holds the node's scene (the
        planner then, not when the change arrived: a model swap may have come between)."""
        planner = self.planner
        if planner is not None and planner.limits.clearance is not None and \
                planner.limits.clearance.scene is not self.scene:
            planner.set_scene(self.scene)

    def _publish_scene(self):
        self._scene_pub.publish(scene_msgs.scene_markers(self.scene, self.base_frame))

    def _no_geometry(self) -> str:
        """Why the workcell cannot change now ('' when it can)."""
        if self.planner is None:
            state = self.lifecycle_state
            return f'the node is {state}: it holds no robot model to place objects against' + (
                '; configure it first' if state == 'unconfigured' else '')
        if self.planner.limits.clearance is None:
            return 'the node holds no collision geometry (collision_checking is false or ' \
                   'the URDF has no <collision> elements)'
        return ''

    def _apply(self, objects) -> str:
        """Apply CollisionObject messages (all or none); the error's text when refused."""
        if self._no_geometry():
            return self._no_geometry()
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
        # (unconfigured, no scene is in force: the next configure reads the parameters')
        response.object_count = len(self.scene) if self.planner is not None else 0
        response.message = error or f'the scene holds {len(self.scene)} objects'
        return response

    def _on_clear_scene(self, request, response):
        if self._no_geometry():
            response.success, response.message = False, self._no_geometry()
            return response
        self._set_scene(self.scene.__class__((), self.scene.max_objects))
        response.success, response.message = True, 'the scene is empty'
        return response

    # --- inputs ----------------------------------------------------------------------------

    def _on_joint_states(self, msg: JointState):
        """Merge a /joint_states message into the measured state, joint by joint.

        Names the robot does not have (a gripper's, another device's on the same topic) are
        left out, as MoveIt's state monitor does: one of them made every plan from the
        measured state fail. Each joint keeps the time its own value arrived, so a
        publisher that stops makes its joints stale while the others stay fresh."""
        if len(msg.position) != len(msg.name):
            return   # (a velocity- or effort-only driver's message: no positions to merge)
        planner = self.planner
        known = None if planner is None else self._measurable(planner.model)
        now = time.monotonic()
        items = [(n, p, v) for n, p, v in self._js_items(msg) if known is None or n in known]
        with self._js_lock:
            for name, p, v in items:
                self._measured[name] = (p, v, now)
            if len(self._measured) > self.MAX_MEASURED:   # (names kept before a model)
                newest = sorted(self._measured.items(), key=lambda kv: kv[1][2])
                self._measured = dict(newest[-self.MAX_MEASURED:])

    #: the most joint names the measured state keeps while no model says which count
    MAX_MEASURED = 1024

    @staticmethod
    def _measurable(model) -> frozenset:
        """The joints the measured state is made of: the planned ones. A locked joint's
        measured value is not held to its lock (a gripper locked in the model opens and
        closes while the arm plans: its fingers' values made every plan from the measured
        state fail), nor is a mimic joint's to its leader."""
        return frozenset(model.joint_names)

    @staticmethod
    def _js_items(msg):
        vel = list(msg.velocity) if len(msg.velocity) == len(msg.name) else [0.0] * len(msg.name)
        pos = list(msg.position) if len(msg.position) == len(msg.name) else [float('nan')] * len(
            msg.name)
        return zip(msg.name, pos, vel)

    def _current_state(self, model) -> JointState:
        """The measured state of the joints ``model`` knows; every planning joint's value no
        older than joint_states_timeout."""
        known = self._measurable(model)
        with self._js_lock:
            measured = {n: x for n, x in self._measured.items() if n in known}
        if not measured:
            raise InvalidRequest('the start state is empty and no /joint_states message '
                                 'naming the robot\'s joints has arrived', 'joint_states')
        now, limit = time.monotonic(), self.config.joint_states_timeout
        missing = [j for j in model.joint_names if j not in measured]
        if missing:
            raise InvalidRequest(f'the start state is empty and /joint_states has not given '
                                 f'planning joint(s) {", ".join(missing)}', 'joint_states')
        stale = [(now - measured[j][2], j) for j in model.joint_names
                 if now - measured[j][2] > limit]
        if stale:
            age = max(stale)[0]
            raise InvalidRequest(
                f'the start state is empty and the latest /joint_states value of '
                f'{", ".join(j for _, j in stale)} is {age:.2f} s old (limit {limit} s)',
                'joint_states')
        js = JointState(name=list(measured))
        js.position = [float(measured[n][0]) for n in js.name]
        js.velocity = [float(measured[n][1]) for n in js.name]
        return js

    def _new_job(self, source, start, goal, duration, cost, search, time_budget=0.0,
                 **kw) -> Job:
        now = time.monotonic()
        # An exhaustive search has its budget instead of the time limit (a bad budget is
        # refused by the planner, within the time limit).
        limit = self.config.time_limit
        budget = float(time_budget) or self.config.time_budget
        if (search or self.config.search) == 'exhaustive' and math.isfinite(budget) and \
                0 < budget <= MAX_TIME_BUDGET:
            limit = budget
        return Job(source, start, goal, duration, cost, search, received_ns=self._now_ns(),
                   received=now, deadline=now + limit, time_budget=float(time_budget), **kw)

    def _on_goal(self, msg: JointState):
        job = self._new_job('topic', JointState(), msg, 0.0, '', '')
        with self._state_lock:
            if self._serving.is_set():
                self.scheduler.offer_goal(job)
                return
        answer = self._not_active()
        self.get_logger().warning(f'topic goal refused: {answer.message}',
                                  throttle_duration_sec=5.0)
        self._refuse(job, answer)
        self.publish_diagnostics()

    def _now_ns(self) -> int:
        """The node clock (simulated time under use_sim_time), for every stamp it writes."""
        return self.get_clock().now().nanoseconds

    # --- service and action ----------------------------------------------------------------

    def _submit(self, job: Job) -> Optional[Answer]:
        job.future = Future(executor=self.executor)
        job.future.add_done_callback(lambda _: None)  # wakes the executor on completion
        with self._state_lock:
            if not self._serving.is_set():
                return self._not_active()
            accepted = self.scheduler.submit(job)
        if not accepted:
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
            await self._sleep(slot - now)
        return answer

    async def _on_plan_service(self, request, response):
        job = self._new_job('service', request.start, request.goal, request.duration,
                            request.cost, request.search, request.time_budget,
                            request_msg=request, obstacles=tuple(request.obstacles))
        busy = self._submit(job)
        answer = await self._paced(busy if busy is not None else await job.future)
        return answer.fill(response)

    def _on_cancel(self, goal_handle) -> CancelResponse:
        """Accept every cancel; a goal still waiting in the queue leaves it and is answered
        at once (it waited for the plan before it, up to its whole time limit, and then ended
        TIMED_OUT instead of CANCELED). A goal being planned stops at its next poll."""
        scheduler = self.scheduler
        if scheduler is not None:
            for job in scheduler.withdraw(lambda job: job.goal_handle is goal_handle):
                self.stats['cancelled_waiting'] += 1
                self._refuse(job, Answer(False, E.PREEMPTED, 'cancelled while it waited in the '
                                         'queue: not planned', JointTrajectory()))
        return CancelResponse.ACCEPT

    async def _sleep(self, seconds: float):
        """Wait without holding an executor thread."""
        done = Future(executor=self.executor)
        timer = None

        def fire():
            timer.cancel()
            if not done.done():
                done.set_result(None)
        timer = self.create_timer(seconds, fire, callback_group=self._plan_group)
        await done
        self.destroy_timer(timer)

    async def _on_action_execute(self, goal_handle):
        g = goal_handle.request
        job = self._new_job('action', g.start, g.goal, g.duration, g.cost, g.search,
                            g.time_budget, goal_handle=goal_handle, request_msg=g,
                            obstacles=tuple(g.obstacles))
        busy = self._submit(job)
        if busy is None and goal_handle.is_cancel_requested:
            # (cancelled before it was queued: the cancel callback found nothing to withdraw)
            self._on_cancel(goal_handle)
        answer = await self._paced(busy if busy is not None else await job.future)
        result = answer.fill(PlanAction.Result())
        # (A goal withdrawn from the queue is answered in its cancel callback, before the
        # action server marks it canceling: wait for that, briefly.)
        for _ in range(100):
            if answer.error_code != E.PREEMPTED or goal_handle.is_cancel_requested:
                break
            await self._sleep(0.01)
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
        if not self._serving.is_set():   # taken just as the node stopped serving
            self._refuse(job, self._not_active('the node stopped serving before this request '
                                               'was planned; activate it and try again'))
            return
        self.stats['plans'] += 1
        try:
            answer, start_used = self._plan(job)
        except Exception as exc:  # noqa: BLE001 - the node must keep serving
            self.get_logger().error(f'unexpected error in a plan: {type(exc).__name__}: {exc}\n'
                                    f'{traceback.format_exc()}')
            answer, start_used = _crash_answer(exc), None
        answer = self._finish(job, answer, start_used)
        if job.source == 'topic' and answer.error_code == \
                E.MOTION_PLAN_INVALIDATED_BY_ENVIRONMENT_CHANGE and job.replans < self.REPLANS:
            # A topic goal stands until a newer one arrives: planned again in the new scene
            # (unless a newer goal waits).
            again = self._new_job('topic', JointState(), job.goal, 0.0, '', '')
            again.replans = job.replans + 1
            with self._state_lock:
                if self._serving.is_set():
                    self.scheduler.offer_goal(again, replace=False)

    #: times a topic goal is planned again after scene changes invalidated its plans
    REPLANS = 3

    def _abort(self, job: Job, exc: BaseException):
        """Answer a job whose execution raised or whose worker died."""
        self._finish(job, _crash_answer(exc), None)

    def _finish(self, job: Job, answer: Answer, start_used) -> Answer:
        """Count, publish and log a job's answer, then answer it (whatever the logging does);
        a successful plan is first held to the scene in force (:meth:`_held_to_the_scene_now`;
        the scene lock is held until the answer is out). Returns the answer given."""
        with self._scene_lock:
            answer = self._held_to_the_scene_now(job, answer)
            self._finish_locked(job, answer, start_used)
        return answer

    def _finish_locked(self, job: Job, answer: Answer, start_used):
        self.stats['success' if answer.success else 'failure'] += 1
        self._last_plan = (time.time_ns(), answer)
        if not answer.success:
            self._last_error = f'{_code_name(answer.error_code)}: {answer.message}'
        try:
            self._publish_and_log(job, answer, start_used)
        except Exception as exc:  # noqa: BLE001 - the answer must still go out
            self.get_logger().error(f'publishing or logging a plan failed: {exc}\n'
                                    f'{traceback.format_exc()}')
        finally:
            self._answer(job, answer)
            self.publish_diagnostics()

    def _plan(self, job: Job):
        job.started_ns = self._now_ns()
        t_plan = time.monotonic()
        planner = self.planner  # a model swap between plans does not affect this one
        # What this plan holds, for its log record: the workcell, limits and settings in
        # force now (a change during the plan applies from the next one; logged as it was at
        # the end, a box added 1 s into a plan was recorded with it, and replay found the
        # goal in collision).
        job.held = self._held(planner)
        model = planner.model
        # The start it plans from: the request's, or the measured state (None until measured:
        # a plan refused before it logs no /joint_states, which `riemannian-replay --play`
        # would publish as an empty state)
        start_msg = None if job.source == 'topic' or not job.start.name else job.start
        try:
            if time.monotonic() >= job.deadline:
                limit = job.deadline - job.received
                raise TimedOut(limit, message=(
                    f'the request waited {time.monotonic() - job.received:.3g} s for the '
                    f'planner, past its time limit of {limit:.3g} s (behind other requests, '
                    'or while the planner rebuilt its functions after a change of its model, '
                    'limits or workcell)'))
            if start_msg is None:
                start_msg = self._current_state(model)
            call = PlanCall.of(model, start_msg, job.goal, job.duration, job.cost, job.search,
                               job.time_budget, job.obstacles, self.base_frame)
            handle = job.goal_handle
            last = [0.0]

            def should_stop():
                faults.raise_once('solver', self._faults)
                return (handle is not None and handle.is_cancel_requested) or \
                    not self._serving.is_set()

            def feedback(info):
                if handle is None or time.monotonic() - last[0] < 0.05:
                    return
                last[0] = time.monotonic()
                fb = PlanAction.Feedback(strategy=info['strategy'],
                                         continuation_step=int(info['continuation_step']),
                                         iteration=int(info['iteration']),
                                         residual=float(info['residual']),
                                         best_cost=float(info['best_cost']),
                                         basins=int(info.get('basins', 0)))
                handle.publish_feedback(fb)

            result = call.solve(planner, self.config, should_stop=should_stop,
                                feedback=feedback, deadline=job.deadline)
            if not self._serving.is_set():
                # An exhaustive search stopped by a deactivation answers with its best; the
                # node answers as it does for every plan a deactivation stops.
                raise Cancelled('stopped by the lifecycle')
            if 'plan_delay' in self._faults:
                time.sleep(float(self._faults['plan_delay']))
            if 'corrupt_result' in self._faults:
                kinds = self._faults['corrupt_result'].split(',')
                result = faults.corrupt(result, kinds[self.stats['corruptions'] % len(kinds)],
                                        model.lower)
                self.stats['corruptions'] += 1
            problem = call.check(planner, result)
            if problem is not None:
                return Answer(False, E.INVALID_MOTION_PLAN,
                              f'the solver returned a trajectory that fails a check: {problem}',
                              JointTrajectory()), start_msg
            clearance = planner.limits.clearance
            if clearance is not None and result.limits_enforced:
                # (checked against the scene in force when it goes out: _finish)
                job.checked_scene = clearance.scene
                job.recheck = lambda scene: self._not_clear_of(clearance, call, result, scene)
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
                          active_constraints=describe_active(result.active_constraints),
                          basins=int(result.basins), basin_costs=list(result.basin_costs)
                          ), start_msg
        except (PlannerError, ModelError) as exc:
            # A failure's solve time is the time spent before it (a time-out's is the limit
            # plus the step that was running when the limit passed).
            best = getattr(exc, 'best_duration', None)  # a duration search cut short
            shortest = getattr(exc, 'shortest_feasible', None)  # infeasible at its duration
            code, message = error_code(exc), str(exc)
            if isinstance(exc, Cancelled) and not self._serving.is_set() and not (
                    job.goal_handle is not None and job.goal_handle.is_cancel_requested):
                code = E.NOT_ACTIVE
                message = (f'the node was {self._stop_reason} while this request was '
                           'planned: planning stopped; activate it and try again')
            return Answer(False, code, message, JointTrajectory(),
                          duration=float(best) if best is not None else 0.0,
                          solve_time=time.monotonic() - t_plan,
                          shortest_feasible_duration=float(shortest or 0.0)), start_msg

    def _not_clear_of(self, clearance, call, result, scene) -> Optional[str]:
        """How a plan's trajectory is not clear of ``scene`` with the request's own obstacles
        (coal, on the exact shapes, along the controller's interpolation), or None."""
        traj = result.trajectory
        checker = clearance.geometry.checker(scene.merged(call.obstacles), clearance.margin)
        contact = checker.check(traj.t, traj.q, lambda t: quintic_interpolation(
            traj.t, traj.q, traj.v, traj.a, t)[0])
        return None if contact is None else contact.describe(checker.margin)

    def _held_to_the_scene_now(self, job: Job, answer: Answer) -> Answer:
        """The answer, or MOTION_PLAN_INVALIDATED_BY_ENVIRONMENT_CHANGE when the scene changed
        since its plan was checked and the plan is not clear of the scene in force. Called
        with the scene lock held (released during each check), so that no scene change lands
        between the last check and the answer going out.

        A scene change applies from the next plan, so a plan that was running when an
        obstacle arrived was planned without it: a box added 1 s into a topic goal's plan, on
        its path, was gone through by 109 mm, and the trajectory went out to the controller.
        """
        recheck = job.recheck
        while answer.success and recheck is not None and self.scene is not job.checked_scene:
            if time.monotonic() > job.deadline + 1.0:
                problem = ('the scene kept changing while this plan was checked against it, '
                           'past the time limit')
            else:
                scene = self.scene
                self._scene_lock.release()
                try:
                    problem = recheck(scene)
                finally:
                    self._scene_lock.acquire()
                job.checked_scene = scene
                if problem is not None:
                    problem = ('the scene changed while this request was planned, and the plan '
                               f'is not clear of the scene in force now: {problem}')
            if problem is not None:
                again = job.source == 'topic' and job.replans < self.REPLANS
                return Answer(False, E.MOTION_PLAN_INVALIDATED_BY_ENVIRONMENT_CHANGE,
                              problem + '; nothing was sent: plan again' + (
                                  ' (the node plans this topic goal again, unless a newer '
                                  'one arrived)' if again else ''),
                              JointTrajectory(), duration=answer.duration,
                              solve_time=answer.solve_time)
        return answer

    def _publish_path(self, model, result):
        frame = scene_msgs.end_effector_frame(model)
        if frame is None or result.trajectory is None:
            return
        q = result.trajectory.q
        step = max(1, len(q) // 200)
        pts = np.asarray(model.frame_position(frame).map(len(q[::step]))(q[::step].T)).T
        self._publish(self._path_pub, scene_msgs.path_markers(pts, self.base_frame))

    def _publish_and_log(self, job: Job, answer: Answer, start_used):
        now = self._now_ns()
        status = PlanStatus(plan_id=self.stats['plans'], source=job.source,
                            success=answer.success,
                            error_code=answer.error_code, message=answer.message,
                            cost=float(answer.cost), duration=float(answer.duration),
                            solve_time=float(answer.solve_time), iterations=answer.iterations,
                            strategy=answer.strategy)
        status.stamp = self.get_clock().now().to_msg()
        self._publish(self._status_pub, status)
        name = self.get_fully_qualified_name()
        held = job.held or self._held(self.planner)
        limits, scene = held
        # The request's own obstacles; those refused are recorded as refused, so that replay
        # answers as the node did.
        try:
            scene['request_objects'] = [scene_msgs.request_obstacle(
                o, self.base_frame).to_dict() for o in job.obstacles]
        except PlannerError as exc:
            scene['request_objects'], scene['request_objects_refused'] = [], str(exc)
        # The limits and settings in force with every plan (replay holds the same ones), and
        # the workcell (and the request's own obstacles): replay plans in it.
        records = [(f'{name}/limits', 'std_msgs/msg/String', String(data=json.dumps(limits)),
                    job.received_ns),
                   (f'{name}/scene', 'std_msgs/msg/String', String(data=json.dumps(scene)),
                    job.received_ns)]
        published = None
        if start_used is not None and (job.source == 'topic' or not job.start.name):
            # The measured state it started from (a topic goal's, a request's with an empty
            # start): replay plans from it, where the request holds none
            records.append((self._joint_states_topic, 'sensor_msgs/msg/JointState', start_used,
                            job.started_ns))
        if job.source == 'topic':
            records.append((f'{name}/goal', 'sensor_msgs/msg/JointState', job.goal,
                            job.received_ns))
            if answer.success:
                published = answer.trajectory
                if not self.config.publish_effort:
                    published = copy.deepcopy(published)
                    for p in published.points:
                        p.effort = []
                self._publish(self._traj_pub, published)
                records.append((f'{name}/trajectory', 'trajectory_msgs/msg/JointTrajectory',
                                published, now))
        elif job.source == 'service':
            records.extend(self._service_events(job, answer, name, now))
        else:
            # Every field of the goal, its obstacles and time budget too: replay makes the
            # same call (logged without them, a goal the node refused was replayed as a plan)
            goal = PlanAction.Goal(start=job.start, goal=job.goal, duration=job.duration,
                                   cost=job.cost, search=job.search,
                                   obstacles=list(job.obstacles),
                                   time_budget=float(job.time_budget))
            records.append((f'{name}/plan_trajectory/goal', GOAL_TYPE, goal, job.received_ns))
            records.append((f'{name}/plan_trajectory/result', RESULT_TYPE,
                            answer.fill(PlanAction.Result()), now))
        records.append((f'{name}/status', 'riemannian_planner_interfaces/msg/PlanStatus',
                        status, now + 1))
        if not self.log.write_plan(records):
            self.stats['log_failures'] += 1

    def _publish(self, publisher, msg):
        """Publish, unless the process is ending (SIGINT shut the context down while the
        plan under way stopped): its record is logged all the same."""
        try:
            publisher.publish(msg)
        except Exception:  # noqa: BLE001 - only while the context ends
            if self.context.ok():
                raise

    def _held(self, planner) -> tuple:
        """The planner's limits and settings (the defaults a request's empty fields take)
        and its workcell, as a plan's log records them: (limits record, scene record)."""
        clearance = planner.limits.clearance
        st = planner.settings
        limits = dict(enforced=bool(st.enforce_limits), joints=planner.limits.to_dict(),
                      settings=dict(cost=st.cost, search=st.search, time_limit=st.time_limit,
                                    time_budget=st.time_budget, samples=st.samples,
                                    interpolation_tolerance=st.interpolation_tolerance))
        scene = dict(enabled=clearance is not None,
                     margin=clearance.margin if clearance is not None else self.config.clearance,
                     objects=(clearance.scene if clearance is not None else self.scene).to_list())
        return limits, scene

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
        """The process ends (from any state): as a lifecycle shutdown."""
        self._stop_serving('shutting down')
        self._release()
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
