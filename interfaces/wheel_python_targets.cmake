# Included by each message package here after the find_package() of its dependencies.
# The message packages' PyPI wheels export their Python targets with the include paths of the
# machine that built the wheels (/opt/python/...), which do not exist here, and CMake refuses a
# target with a missing include path. Point every such imported target (the dependencies' and
# theirs, e.g. service_msgs behind action_msgs) at this interpreter's and numpy's headers.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
get_property(imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(target IN LISTS imported_targets)
  if(target MATCHES "__rosidl_generator_py$")
    set_target_properties(${target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()
