<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ihoi_ros</name>
  <version>0.1.0</version>
  <description>
    Reconstructs the 3D shape of a hand-held object from one RGB image: MediaPipe Hands, a fit of
    the project's own articulated hand model, an articulation-conditioned SDF network and marching
    cubes. Installs the ROS-free core (ihoi_core) and the perception node (ihoi_ros).
  </description>
  <maintainer email="ihoi@example.com">ihoi maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <!-- For launch/ihoi.launch.py on a full ROS install only; the node runs without them. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- torch==2.13.0 (CPU), mediapipe==0.10.21 and the rest come from requirements.txt (pip):
       they have no rosdep keys at the pinned versions. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
