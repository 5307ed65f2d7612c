# An object of the workcell, modelled on moveit_msgs/CollisionObject.
#
# header.frame_id: the robot's base frame (the URDF's root link) or '' for it; any other frame
# is refused (the planner has no transform tree).
std_msgs/Header header
# The object's name: ADD replaces an object of the same id, REMOVE and MOVE name one.
string id
# The object's pose in the base frame; its primitives are posed relative to it.
geometry_msgs/Pose pose
# BOX (x, y, z sizes), SPHERE (radius) and CYLINDER (height, radius) as shape_msgs defines
# them; every size positive and finite.
shape_msgs/SolidPrimitive[] primitives
geometry_msgs/Pose[] primitive_poses

byte ADD=0
byte REMOVE=1
byte MOVE=3
byte operation
