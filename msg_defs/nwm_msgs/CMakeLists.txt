cmake_minimum_required(VERSION 3.16)
project(nwm_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(nav_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PlanarAction.msg"
  "msg/ActionSequence.msg"
  "srv/PredictFutures.srv"
  "srv/ScorePaths.srv"
  "action/PlanTrajectory.action"
  "action/FollowRoute.action"
  DEPENDENCIES builtin_interfaces sensor_msgs nav_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
