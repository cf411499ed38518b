<?xml version="1.0" encoding="UTF-8"?>
<!--
  Cyclone DDS configuration for tests and CI: every packet stays on the loopback interface.
  Multicast is off, so discovery is unicast to 127.0.0.1; every participant takes a
  participant index (a fixed unicast port) and the peers are probed on the first
  MaxAutoParticipantIndex indices. Select it with
    CYCLONEDDS_URI=file:///path/to/cyclonedds-loopback.xml
  in the environment of every process (clusterspace fleet/control do this by default).
-->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo" />
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <Peers>
        <Peer Address="127.0.0.1" />
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
