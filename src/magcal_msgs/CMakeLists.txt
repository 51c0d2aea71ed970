cmake_minimum_required(VERSION 3.8)
project(magcal_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/FieldCommand.msg"
  "msg/ScalarField.msg"
  "msg/Calibration.msg"
  "msg/CalibrationStatus.msg"
  "srv/GetCalibration.srv"
  "srv/LoadCalibration.srv"
  "srv/SaveCalibration.srv"
  "srv/SetMethod.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
