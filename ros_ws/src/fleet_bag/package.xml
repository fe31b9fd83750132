<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fleet_bag</name>
  <version>0.1.0</version>
  <description>Pure-Python rosbag2 (MCAP, metadata v9) writer and fast reader for fleet tracking runs.</description>
  <maintainer email="fleet@example.com">fleet</maintainer>
  <license>Apache-2.0</license>

  <!-- rosbags / mcap are on PyPI; python3-rosbags and python3-mcap are not in the
       default rosdep database: install them with pip (or add custom rosdep keys). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-mcap</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
