<?xml version="1.0" encoding="UTF-8" ?>
<!-- The default profile of propanom's DDS writers under rmw_fastrtps_cpp (Fast DDS), used
     unless FASTRTPS_DEFAULT_PROFILES_FILE or FASTDDS_DEFAULT_PROFILES_FILE names another
     (propanom_sim.ros.interfaces.use_dds_profile). ROS QoS (history, depth, reliability,
     durability) still come from each topic's QosSpec; this sets only what ROS QoS cannot:
     the reliable writer's heartbeat period, 5 ms instead of 3 s, so that readers in other
     processes acknowledge promptly and a rate-0 source is not paced by the heartbeat. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="propanom_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>5000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
