# Parameters of riemannian_planner_node (descriptions: riemannian_planner/config.py, or the
# node's parameter descriptors). Lists with one empty string / one 0.0 mean "none".
riemannian_planner:
  ros__parameters:
    # Lifecycle: true configures (loads the model, builds its functions) and activates at start;
    # false: the node starts unconfigured for a lifecycle manager (ros2 lifecycle set ...).
    autostart: true
    urdf_path: ''                 # '' with no robot_description: the bundled UR5
    robot_description: ''
    robot_description_timeout: 2.0   # waited in full when nobody publishes it
    # The paper's UR5 set-up: the first three joints move, the wrist is locked at 0.1 rad.
    planning_joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint]
    locked_joint_names: [wrist_1_joint, wrist_2_joint, wrist_3_joint]
    locked_joint_positions: [0.1, 0.1, 0.1]
    cost: torque                  # torque | acceleration | euclidean
    search: global                # global | local | exhaustive
    cometric: [0.0]               # row-major n*n; [0.0] = identity
    gravity: [0.0, 0.0, -9.81]
    joint_friction: true          # URDF <dynamics damping>, overridden below
    joint_friction_names: ['']
    joint_friction_values: [0.0]
    frame_drag_frame: ''          # e.g. tool0
    frame_drag_linear: 0.0
    frame_drag_angular: 0.0
    limit_names: ['']             # narrow URDF position limits, e.g. to stay above a table
    limit_lower: [0.0]
    limit_upper: [0.0]
    enforce_limits: true          # every position, velocity, effort, acceleration limit held
    joint_limits_file: ''         # MoveIt joint_limits.yaml narrowing the URDF's limits
    default_duration: 2.0
    duration_tolerance: 0.05      # duration 0: the shortest feasible duration to 5 %
    duration_scale: 1.0           # ... stretched by this factor
    interpolation_tolerance: 0.001  # the controller's quintic interpolation of the points
    collision_checking: true      # clear of the robot's own links and the workcell (URDF <collision>)
    clearance: 0.01               # [m] kept between link pairs and from obstacles
    robot_description_semantic: ''   # SRDF text: its <disable_collisions> pairs are not checked
    srdf_path: ''                 # ... or an SRDF file ('' with the bundled UR5: its own)
    mesh_directories: ['']        # where package:// meshes may be read (besides the ament index)
    workcell_objects: ['']        # e.g. [table]; each declared as below
    # workcell:
    #   table: {type: box, dimensions: [2.0, 2.0, 0.1], position: [0.0, 0.0, -0.051],
    #           orientation: [0.0, 0.0, 0.0, 1.0]}
    # dimensions as in a URDF: box [x, y, z] lengths, sphere [radius], cylinder [radius,
    # length] along its z (a CollisionObject's SolidPrimitive gives a cylinder as [height,
    # radius]: the topic and the services convert it)
    max_scene_objects: 32
    time_limit: 30.0
    time_budget: 60.0             # search: exhaustive explores this long [s] (or the request's)
    samples: 101
    segments: 20
    starts: 8
    threads: 2
    continuous_short_way: true    # continuous joints: the goal angle modulo 2 pi, the short way
    publish_effort: false
    joint_states_timeout: 1.0
    max_queue: 16
    log_dir: ''                   # '' = $ROS_HOME/riemannian_planner
    log_max_bytes: 100000000
