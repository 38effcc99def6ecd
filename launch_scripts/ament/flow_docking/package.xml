<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flow_docking</name>
  <version>0.1.0</version>
  <description>The flow_docking node (monocular docking from optical-flow divergence, a pure-Rust
    ROS 2 node) as an ament package: builds the Rust binary with cargo (a Rust toolchain,
    rust-version 1.89, must be on PATH, or set -DFLOW_DOCKING_CARGO=...) and installs it with its
    parameters file and dock.launch.py, for `ros2 run flow_docking flow_docking run` and
    `ros2 launch flow_docking dock.launch.py`.</description>
  <maintainer email="flow_docking@example.org">flow_docking maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>

  <exec_depend>flow_docking_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
