<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS settings for the fts_control cell (rmw_fastrtps_cpp, Fast DDS 2.14):
      export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>
  (the controller and simulator nodes use it by default; an explicit FASTRTPS_DEFAULT_PROFILES_FILE wins).

  heartbeatPeriod 20 ms (default 3 s): a reliable writer tells its readers what it has every 20 ms.
  A reader that lost a sample, or matched late, gets it (or its GAP) only after the next heartbeat;
  at 3 s a restarted controller waited 43-110 s before its first sample (a reader matched after the
  writer's initial GAP walks the writer's whole history, 256 sequence numbers per heartbeat, and a killed
  reader keeps up to 10 000 samples unacknowledged there), and a flooded reader that lost one sample
  stalled the lockstep cell 3 s (the liveness watchdog then latched a fault).  At 10 kHz the extra
  heartbeats are noise.

  leaseAnnouncement 0.5 s (default 3 s): a participant re-announces itself every 0.5 s, so one that
  (re)starts is found within 0.5 s even when its first announcements are missed.  The lease itself
  (20 s, when a silent participant counts as gone) is left alone.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="fts_cell_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="fts_cell_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>20000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
