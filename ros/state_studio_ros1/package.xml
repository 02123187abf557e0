<?xml version="1.0"?>
<package format="2">
  <name>state_studio_ros1</name>
  <version>0.1.0</version>
  <description>
    State Studio's recognizers as a ROS 1 node: a launch file and a wrapper around `studio ros1`
    (state-studio installed with pip, in a venv or system-wide). Copy this folder into a catkin
    workspace's src/ (or put its parent on ROS_PACKAGE_PATH); nothing to build.
  </description>
  <maintainer email="state-studio@example.org">State Studio</maintainer>
  <license>MIT</license>
  <buildtool_depend>catkin</buildtool_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
</package>
