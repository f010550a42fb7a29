cmake_minimum_required(VERSION 3.8)
project(flycns_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/BusPacket.msg"
  "msg/LimbState.msg"
  "msg/BodyState.msg"
  "msg/LimbCommand.msg"
  "msg/BusStats.msg"
  "msg/BusSlot.msg"
  "msg/SlotAck.msg"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
