<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS (ROS 2 Jazzy: 2.14) profile for multi-megabyte best-effort samples on one
  machine: RGB-D point clouds of 640 x 480 points (about 10 MB) at 30 Hz.

  The default shared-memory segment (512 KiB) cannot hold one such sample, so best-effort
  clouds are fragmented and most frames are lost (measured: 0-7 of 600 frames reach an idle
  subscriber in 20 s).  A 64 MiB segment lets them through (585-599 of 600).  What counts
  is the segment of the *publishing* process: give this file to the camera driver too
  (FASTRTPS_DEFAULT_PROFILES_FILE=.../fastdds_large_data.xml).  `terrain_som run` uses it
  unless FASTRTPS_DEFAULT_PROFILES_FILE (or FASTDDS_DEFAULT_PROFILES_FILE) is set already.
  Segments live in /dev/shm; `fastdds shm clean` removes those of crashed processes.
  It also caps what a reader queues (the data_reader profile below): 1,000 samples.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>terrain_som_shm</transport_id>
        <type>SHM</type>
        <segment_size>67108864</segment_size>
        <port_queue_capacity>4096</port_queue_capacity>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>terrain_som_udp</transport_id>
        <type>UDPv4</type>
        <sendBufferSize>4194304</sendBufferSize>
        <receiveBufferSize>4194304</receiveBufferSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="terrain_som_large_data" is_default_profile="true">
      <rtps>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
        <userTransports>
          <transport_id>terrain_som_shm</transport_id>
          <transport_id>terrain_som_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
    <!-- KEEP_ALL readers (every odometry, IMU and battery sample) queue at most 1000 samples,
         as the best-effort inputs keep the last 1000: a node that falls behind a reliable
         publisher (a replay faster than the nodes) pushes back after 1000 samples instead
         of Fast DDS's default 5000 (100 s of 50 Hz odometry: the nodes then worked on poses
         that old while the clouds were current). -->
    <data_reader profile_name="terrain_som_reader" is_default_profile="true">
      <topic>
        <resourceLimitsQos>
          <max_samples>1000</max_samples>
          <max_samples_per_instance>1000</max_samples_per_instance>
        </resourceLimitsQos>
      </topic>
    </data_reader>
  </profiles>
</dds>
