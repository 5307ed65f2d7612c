cmake_minimum_required(VERSION 3.8)
project(riemannian_planner_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PlanStatus.msg"
  "srv/PlanTrajectory.srv"
  "action/PlanTrajectory.action"
  DEPENDENCIES builtin_interfaces sensor_msgs trajectory_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
