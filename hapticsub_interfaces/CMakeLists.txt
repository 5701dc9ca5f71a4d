cmake_minimum_required(VERSION 3.20)
project(hapticsub_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/HapticFrame.msg"
  "msg/LocalForceModel.msg"
  "msg/SubdivisionEvent.msg"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

# The ROS wheels were built in a manylinux image: the Python and numpy include folders
# recorded in their exported generator_py targets (/opt/python/cp311-cp311/...) do not exist
# here, and CMake refuses a target that links them. Point such folders at this
# interpreter's headers and numpy's (a no-op on a ROS install, whose folders exist).
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
execute_process(
  COMMAND "${Python3_EXECUTABLE}" -c "import numpy; print(numpy.get_include())"
  OUTPUT_VARIABLE _numpy_include OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    continue()
  endif()
  set(_fixed "")
  foreach(_dir IN LISTS _dirs)
    if(NOT IS_ABSOLUTE "${_dir}" OR EXISTS "${_dir}")
      list(APPEND _fixed "${_dir}")
    elseif(_dir MATCHES "/numpy/")
      list(APPEND _fixed "${_numpy_include}")
    elseif(_dir MATCHES "/include/python3")
      list(APPEND _fixed ${Python3_INCLUDE_DIRS})
    else()
      message(STATUS "${_target}: dropping the missing include folder ${_dir}")
    endif()
  endforeach()
  set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
