cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)

# The message packages' PyPI wheels export their Python targets with the include paths of the
# machine that built the wheels (/opt/python/...), which do not exist here, and CMake refuses
# a target with a missing include path. Point them at this interpreter's headers and numpy's.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
foreach(dependency builtin_interfaces std_msgs geometry_msgs)
  if(TARGET ${dependency}::${dependency}__rosidl_generator_py)
    set_target_properties(${dependency}::${dependency}__rosidl_generator_py PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES builtin_interfaces geometry_msgs
)

ament_package()
