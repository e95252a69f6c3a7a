<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <!-- The TFMessage part of ROS 2's tf2_msgs, built into the venv by `make venv`
       (interfaces/build.sh) because tf2_msgs has no PyPI wheel. Same package and message
       names and the same definition as upstream, so the DDS type name and the type hash
       match and RViz, Foxglove and ros2 bag read our /tf and /tf_static. -->
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/msg/TFMessage, for publishing /tf and /tf_static from rclpy</description>
  <maintainer email="flexlink@example.invalid">flexlink</maintainer>
  <license>BSD-3-Clause</license>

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
