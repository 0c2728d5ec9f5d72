<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- A vendored subset of tf2_msgs (ros2/geometry2, branch jazzy): msg/TFMessage only, the
     definition unchanged so its RIHS01 type hash is upstream's. Built into .venv by
     scripts/setup_env.sh only where tf2_msgs does not import (no wheel on the registry); colcon
     ignores it (COLCON_IGNORE): a ROS 2 install has the real package. -->
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs (TFMessage only), for a ROS 2 Jazzy environment made of wheels.</description>
  <maintainer email="dev@formation-ctrl.invalid">formation_ctrl developers</maintainer>
  <license>BSD-3-Clause</license>
  <author>Eitan Marder-Eppstein</author>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
