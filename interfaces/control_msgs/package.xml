<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- The FollowJointTrajectory part of ros-controls' control_msgs (Jazzy, 5.x), built into
       the venv by `make venv` (interfaces/build.sh) because control_msgs has no PyPI wheel.
       Same package, action and message names and the same definitions as upstream, so the
       DDS type names and type hashes match and MoveIt, rqt and scripts can send goals. -->
  <name>control_msgs</name>
  <version>5.8.0</version>
  <description>control_msgs/action/FollowJointTrajectory and the tolerance messages it uses</description>
  <maintainer email="flexlink@example.invalid">flexlink</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>action_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>std_msgs</depend>
  <depend>trajectory_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
