<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fleet_api</name>
  <version>0.1.0</version>
  <description>The Python API of the fleet: scenarios in code, simulate, run, load_run, study; results of one shape from every mode, requirements checked on each.</description>
  <maintainer email="fleet@example.com">fleet</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>fleet_core</exec_depend>
  <exec_depend>fleet_bag</exec_depend>
  <exec_depend>fleet_analysis</exec_depend>
  <exec_depend>fleet_bringup</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
