cmake_minimum_required(VERSION 3.22)
project(propanom_msgs)

# Built from the ROS 2 Jazzy pip wheels, not from a sourced ROS install. Two fix-ups make
# rosidl work there (measured in shared/notes/ros2-from-pip.md); both are no-ops on a
# regular ROS install.

find_package(ament_cmake REQUIRED)

# 1. The typesupport lookup reads the ament index through AMENT_PREFIX_PATH, which the wheels
#    never set: prepend the prefix where ament_cmake was found.
get_filename_component(_propanom_ament_prefix "${ament_cmake_DIR}/../../.." ABSOLUTE)
if(DEFINED ENV{AMENT_PREFIX_PATH})
  set(ENV{AMENT_PREFIX_PATH} "${_propanom_ament_prefix}:$ENV{AMENT_PREFIX_PATH}")
else()
  set(ENV{AMENT_PREFIX_PATH} "${_propanom_ament_prefix}")
endif()

find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)

# 2. The message wheels export the include dirs of the machine they were built on: point every
#    imported rosidl Python generator target at this interpreter's Python and NumPy headers.
get_property(_propanom_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _propanom_targets)
  if(_target MATCHES "__rosidl_generator_py$")
    set_target_properties(${_target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Setting.msg"
  "msg/SensorFrame.msg"
  "msg/ValveStates.msg"
  "msg/AnomalyTruth.msg"
  "msg/TrialInfo.msg"
  "msg/DetectionFractions.msg"
  "msg/ClassProbabilities.msg"
  "msg/OperatorState.msg"
  "msg/MonitorInputs.msg"
  "msg/NodeReady.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
