<?xml version="1.0" encoding="UTF-8" ?>
<!--
  config/fastdds.xml (heartbeat 20 ms, announcements 0.5 s: see its comment) on UDP over the loopback
  interface only, without the shared-memory transport.  Use it with
      export FASTRTPS_DEFAULT_PROFILES_FILE=<this file> ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
  in every process of the cell.  SUBNET here only means "the profile chooses the transports": with
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, rmw_fastrtps (Jazzy) replaces the profile's transports with its own
  shared memory + UDP pair (a profile with no transport at all still communicates under LOCALHOST and fails to
  create its participant under SUBNET: measured 2026-12-20).  The interface whitelist (127.0.0.1) and the
  localhost initial peers keep every packet on this host, as LOCALHOST does; maxInitialPeersRange 32 is the
  number of participants (processes) on the host that find each other, as rmw's LOCALHOST setting.

  Why without shared memory: a process killed with kill -9 leaves its shared-memory port behind; the next
  participant that takes the same port (a restarted controller takes the lowest free one: the dead one's)
  finds it a "zombie", removes the segment and creates a new one, while the other participants go on
  writing into the removed segment (Fast DDS 2.14; eProsima/Fast-DDS PR #4728/#4737, issues #5053, #5469).
  Then the new controller receives nothing, neither data nor discovery, while everything it sends arrives:
  the restart blackout of issue 10 (a restarted controller active, its /diagnostics seen, drive_publishers 0).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>fts_cell_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="fts_cell_participant" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>fts_cell_udp_loopback</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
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
