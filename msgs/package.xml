<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flow_docking_msgs</name>
  <version>0.1.0</version>
  <description>Interfaces of the flow_docking node (docking from optical-flow divergence):
    msg/DockingStatus (~/status) and action/Dock. Build this package in a colcon workspace so
    that ROS 2 tools (ros2 topic echo, rqt, rosbag2) and clients can use them; the node itself
    is a Rust binary and does not need it.</description>
  <maintainer email="flow_docking@example.org">flow_docking maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>action_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
