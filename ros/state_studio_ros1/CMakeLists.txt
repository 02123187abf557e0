cmake_minimum_required(VERSION 3.0.2)
project(state_studio_ros1)
# Nothing to compile: the node is `studio ros1` (pip install state-studio); catkin installs the wrapper and launch files.
find_package(catkin REQUIRED)
catkin_package()
install(PROGRAMS scripts/studio_node DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
install(DIRECTORY launch config DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION})
