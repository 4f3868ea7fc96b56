<?xml version="1.0" encoding="UTF-8"?>
<!-- Keep Cyclone DDS on this machine (loopback, unicast discovery), as the tests do:
     export CYCLONEDDS_URI=file://$PWD/config/cyclonedds-loopback.xml -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain id="any">
    <General>
      <Interfaces><NetworkInterface name="lo"/></Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <Peers><Peer address="localhost"/></Peers>
      <!-- participant announcements once a second, well inside the 10 s lease (see
           cyclonedds-host.xml.template; README "When a part fails") -->
      <SPDPInterval>1 s</SPDPInterval>
    </Discovery>
  </Domain>
</CycloneDDS>
