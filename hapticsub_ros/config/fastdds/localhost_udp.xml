<?xml version="1.0" encoding="UTF-8" ?>
<!--
  hapticsub_ros: the reach of ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (this host only) over
  UDPv4 alone, without Fast DDS's shared-memory transport. The nodes' entry points apply it
  (hapticsub_ros/nodes/transport.py) unless the user set a profile or transport of their own;
  docs/nodes.md says why and what it costs.

  - Only UDPv4 (useBuiltinTransports false): a peer killed with SIGKILL leaves no shared-memory
    port behind that a live participant blocks on or stops delivering through
    (eProsima/Fast-DDS#5469, #5053).
  - Sockets on the loopback interface only (interfaceWhiteList: without it Fast DDS binds
    its input sockets to every interface), discovery and data locators on 127.0.0.1: nothing
    from another host reaches these participants, and they advertise no address another
    host could use. No multicast locator (a unicast one is given), so discovery is
    by the initial peer 127.0.0.1, as rmw_fastrtps does for LOCALHOST.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>hapticsub_udp_localhost</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="hapticsub_localhost_udp" is_default_profile="true">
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
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
      <userTransports>
        <transport_id>hapticsub_udp_localhost</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
