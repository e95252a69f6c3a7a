cmake_minimum_required(VERSION 3.21)  # IMPORTED_TARGETS (wheel_python_targets.cmake)
project(flexlink_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

include(${CMAKE_CURRENT_SOURCE_DIR}/../wheel_python_targets.cmake)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/LinkState.msg"
  DEPENDENCIES std_msgs
)

ament_package()
