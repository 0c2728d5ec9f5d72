<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS defaults of formation_ctrl (loaded through FASTRTPS_DEFAULT_PROFILES_FILE, set by
  formation_ctrl.rosenv.apply_defaults unless the user set one).

  Only the reliable-protocol timing is changed. Fast DDS announces a reliable writer's samples
  with a heartbeat every 3 s by default; a sample lost on the wire (a lossy link, or a full
  shared-memory port under load) is repaired at the next heartbeat, or when a later sample
  reveals the gap. A stream that stops while waiting for that sample (lockstep) or a one-off
  latched sample (run info, time origin) then stalls for up to 3 s. 100 ms bounds the stall.
  No transport or discovery setting is touched: discovery stays as ROS_AUTOMATIC_DISCOVERY_RANGE
  says (localhost).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="formation_ctrl_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
