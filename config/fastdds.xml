<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of the mre_control suite (Fast DDS 2.x, ROS 2 Jazzy's rmw_fastrtps).
  `mre run` points FASTRTPS_DEFAULT_PROFILES_FILE here unless it is already set; with
  `ros2 launch` or `ros2 run`, export it yourself:
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix mre_control)/share/mre_control/config/fastdds.xml

  One change from Fast DDS's defaults: the participant lease. A node killed with
  SIGKILL (or a crash, or a host that drops off the network) sends no goodbye, so its
  readers and writers stay in every other node's graph until its lease runs out:
  20 s by default, 5 s here. Measured (docs/reliability.md): a killed subscriber left
  the graph after 19.9 s with the defaults, 3.9 s with a 4 s lease. Meanwhile a
  writer still counts it as a subscriber (the plant's start-up gate counts them) and
  still sends to it. Announcements every 1 s keep a live node well inside the lease
  on a loaded machine (5 announcements in a row must be lost before it is dropped).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="mre_control" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>5</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
