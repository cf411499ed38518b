<?xml version="1.0" encoding="UTF-8"?>
<!--
  clusterspace's default Cyclone DDS configuration: every packet stays on this machine (the
  loopback interface), and a ROS 2 node started with ROS's default environment on the same
  machine (Fast DDS: multicast discovery on 239.255.0.1:7400, unicast on 7410 + 2 * index)
  discovers clusterspace and is discovered by it:

  - participant discovery (SPDP) by multicast on lo (the kernel keeps multicast sent on lo on
    this host; multicast="true" because lo carries no MULTICAST flag by default, and Cyclone
    would otherwise not use it) AND by unicast to the first 32 participant indices on
    127.0.0.1, so either side may start first and discovery works even where multicast on lo
    is unavailable;
  - user data by unicast only;
  - Fast DDS peers (vendor id 1.15) are matched by type name, ignoring their XTypes type
    information, as rmw_cyclonedds_cpp peers are (see docs/ros2.md, "Type matching").

  Select it with CYCLONEDDS_URI=file:///path/to/cyclonedds-loopback.xml in the environment of
  every process (clusterspace fleet/control do this by default).
-->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo" multicast="true" />
      </Interfaces>
      <AllowMulticast>spdp</AllowMulticast>
    </General>
    <Compatibility>
      <IgnoreTypeInformation>1.15</IgnoreTypeInformation>
    </Compatibility>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <Peers>
        <Peer Address="127.0.0.1" />
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
