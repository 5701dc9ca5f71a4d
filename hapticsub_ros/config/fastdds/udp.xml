<?xml version="1.0" encoding="UTF-8" ?>
<!--
  hapticsub_ros: Fast DDS's default reach (multicast discovery on the subnet) over UDPv4
  alone, without its shared-memory transport (see localhost_udp.xml for why). The nodes'
  entry points apply it with ROS_AUTOMATIC_DISCOVERY_RANGE SUBNET or unset
  (hapticsub_ros/nodes/transport.py) unless the user set a profile or transport of their own.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>hapticsub_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="hapticsub_udp" is_default_profile="true">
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
      </builtin>
      <userTransports>
        <transport_id>hapticsub_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
