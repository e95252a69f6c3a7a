cmake_minimum_required(VERSION 3.16)
project(flexlink_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

# The message wheels export their Python targets with the build machine's include paths;
# point them at this interpreter's and numpy's headers (see interfaces/tf2_msgs).
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
foreach(dependency builtin_interfaces std_msgs)
  if(TARGET ${dependency}::${dependency}__rosidl_generator_py)
    set_target_properties(${dependency}::${dependency}__rosidl_generator_py PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/LinkState.msg"
  DEPENDENCIES std_msgs
)

ament_package()
