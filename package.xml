<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>robossm_ros</name>
  <version>0.1.0</version>
  <description>
    In-context imitation learning (RoboSSM: Longhorn state-space policy prompted with demonstrations)
    served over ROS 2, with a LIBERO simulator bridge as a stand-in robot.
  </description>
  <maintainer email="maintainers@robossm-ros.invalid">robossm_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- policy_node is a managed (lifecycle) node; the launch files drive its transitions -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- decoding JPEG/PNG sensor_msgs/CompressedImage and resizing camera frames -->
  <exec_depend>python3-pil</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
