<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fleet_runtime</name>
  <version>0.1.0</version>
  <description>The run's own nodes: lockstep and free-running fleet clocks, recorder, graph monitor, live view, bag player, node container.</description>
  <maintainer email="fleet@example.com">fleet</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>fleet_core</exec_depend>
  <exec_depend>fleet_ros</exec_depend>
  <exec_depend>fleet_bag</exec_depend>
  <exec_depend>vessel_sim</exec_depend>
  <exec_depend>quantizer_node</exec_depend>
  <exec_depend>vessel_controller</exec_depend>
  <exec_depend>leader_node</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <!-- the live view (live_view.py): foxglove-sdk from PyPI -->
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
