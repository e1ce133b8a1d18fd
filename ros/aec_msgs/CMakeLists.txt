# aec_msgs: the ROS 2 interface package of aec-events' own messages (docs/ros2.md).
# Built from the .msg files the Python codec reads (aec_events/msg), not from copies, so the
# type hashes on both sides are the same. The events travel as event_camera_msgs/msg/EventPacket,
# upstream's package, not this one.
cmake_minimum_required(VERSION 3.8)
project(aec_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# rosidl takes a file outside the package as "<absolute base>:<path below it>"
get_filename_component(AEC_EVENTS_DIR "${CMAKE_CURRENT_SOURCE_DIR}/../../aec_events" ABSOLUTE)

rosidl_generate_interfaces(${PROJECT_NAME}
  "${AEC_EVENTS_DIR}:msg/Gaze.msg"
  "${AEC_EVENTS_DIR}:msg/SaccadeMarker.msg"
  "${AEC_EVENTS_DIR}:msg/TorsionCommand.msg"
  "${AEC_EVENTS_DIR}:msg/Reward.msg"
  DEPENDENCIES std_msgs)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
