<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (ROS 2 Jazzy's default middleware) for raw camera frames on one machine: a 16 MB shared-memory segment
  instead of the default 512 KB, which drops most 640x480 rgb8 frames (a frame is 900 KB), with UDP beside it for
  other hosts. Use it for the camera driver and the node alike:
    export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_large_frames.xml
  (docs/robot.md, "Raw images and shared memory").
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="studio_large_frames" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large</transport_id>
        <transport_id>udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
