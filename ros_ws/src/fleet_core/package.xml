<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fleet_core</name>
  <version>0.1.0</version>
  <description>Pure-Python core: vessel model, graph, quantizers, controller (20)-(26), scenarios, in-process simulator. No ROS import.</description>
  <maintainer email="fleet@example.com">fleet</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rtamt (PyPI): the STL parser of fleet_core.requirements -->
  <exec_depend>python3-rtamt</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
