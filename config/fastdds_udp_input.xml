<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for ihoi_node when the camera's process cannot be given
  fastdds_large_data.xml: the node offers only UDP, with 4 MiB socket buffers, so a camera with
  Fast DDS defaults sends its large frames over UDP instead of its 512 kB shared-memory segment.

  Needs the kernel to allow such buffers (once, as root):  sysctl -w net.core.rmem_max=4194304
  With the default limit (212992 bytes) most 720p frames are lost again. The node's own
  publishers use UDP too; prefer fastdds_large_data.xml on both sides where you can.

    ros2 launch ihoi_ros ihoi.launch.py fastdds_profile:=<share>/config/fastdds_udp_input.xml
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ihoi_udpv4_4mb</transport_id>
      <type>UDPv4</type>
      <receiveBufferSize>4194304</receiveBufferSize>
      <sendBufferSize>4194304</sendBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ihoi_udp_input" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ihoi_udpv4_4mb</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
