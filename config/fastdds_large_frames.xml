<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for raw camera frames larger than 512 KB between processes on one host (raw 640x480
  rgb8 is 922 KB, 1280x720 bgr8 2.76 MB). With Fast DDS's default transports such a frame goes through a
  512 KB shared-memory segment in 64 KB fragments, and with best-effort (sensor data) QoS it is lost:
  measured here, none of 20 frames of 640x480 or 1280x720 arrived (all of 510 KB did); with reliable
  QoS they arrive, slowly.
  This profile replaces the builtin transports with one shared-memory transport whose segment holds
  whole frames (32 MB), so best-effort frames arrive whole. Same host only: the data goes through shared
  memory; which participants are found is still ROS_AUTOMATIC_DISCOVERY_RANGE's (LOCALHOST here).

  Use it in the environment of the camera driver (the publisher) and of policy_node:
    export FASTDDS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix robossm_ros)/share/robossm_ros/config/fastdds_large_frames.xml
  A robot on another machine needs UDP: add a UDPv4 transport (or use <camera>.transport compressed).
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>shm_large_frames</transport_id>
        <type>SHM</type>
        <segment_size>33554432</segment_size>
        <maxMessageSize>16777216</maxMessageSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="robossm_large_frames" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>shm_large_frames</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
