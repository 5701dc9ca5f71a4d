<?xml version="1.0" encoding="UTF-8" ?>
<!--
  hapticsub_ros: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST with ROS_STATIC_PEERS, over UDPv4
  alone (see localhost_udp.xml for why). The static peers are other hosts, so these
  participants listen on every interface; discovery stays unicast (no multicast locator:
  a unicast one is given), to 127.0.0.1 here and to the peers, which rmw_fastrtps adds.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>hapticsub_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="hapticsub_localhost_udp_static_peers" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <!-- A killed peer is forgotten (its endpoints unmatched) 3 s after its last
               announcement, not Fast DDS's 20 s: the device driver's deafness watch
               (deaf_after_s, 4 s) then never mistakes a crashed simulation for one it
               cannot hear. Announcements every second keep live peers well inside it. -->
          <leaseDuration><sec>3</sec></leaseDuration>
          <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
        </discovery_config>
        <metatrafficUnicastLocatorList>
          <locator><udpv4/></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <userTransports>
        <transport_id>hapticsub_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
