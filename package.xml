<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>formation_ctrl</name>
  <version>0.1.0</version>
  <description>
    Decentralized formation control of unmanned vehicles: NN-adaptive leader-follower, constraint-force
    multibody and two-virtual-leader formation generation, with a simulated world, MCAP recording and
    bag evaluation.
  </description>
  <maintainer email="dev@formation-ctrl.invalid">formation_ctrl developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>msg_defs</depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
