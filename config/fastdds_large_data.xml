<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for large images (720p, 1080p rgb8) between processes on one host.

  The default shared-memory segment (512 kB) cannot hold such a frame, and best-effort frames are
  then lost in transport. What matters is the PUBLISHER's segment: load this file in the camera
  driver's process (and in ihoi_node, whose ~/debug_image is as large), before rclpy/rclcpp init:

    FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_large_data.xml ros2 run <camera_pkg> <node>

  ihoi.launch.py applies it to ihoi_node (launch argument fastdds_profile).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ihoi_shm_32mb</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>ihoi_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ihoi_large_data" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ihoi_shm_32mb</transport_id>
        <transport_id>ihoi_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
