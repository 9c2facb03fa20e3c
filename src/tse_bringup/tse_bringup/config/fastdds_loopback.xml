<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the tse workspace: every participant talks over loopback only.
  - UDPv4 transport restricted to 127.0.0.1 by interfaceWhiteList,
  - shared-memory transport for same-host data, with a listening port of 16384 messages
    (Fast DDS's default is 512: about 50 ms of a 50x simulator's traffic. A reader stalled
    longer lost the rest, and reliable repair waits for the writer's heartbeat, so samples
    sent after the stall arrived up to 1.8 s late; bench/bench_dds_stall.py measures it),
  - builtin transports off (they would bind every interface),
  - discovery through the unicast initial peer 127.0.0.1.
  Start scripts and tests export FASTRTPS_DEFAULT_PROFILES_FILE to this file and refuse to
  start when the file named there is missing. To run across a plant network, copy this file,
  whitelist the plant NIC's address and list the peers' addresses as initial peers (README).
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>tse_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>tse_shm</transport_id>
        <type>SHM</type>
        <port_queue_capacity>16384</port_queue_capacity>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="tse_loopback_participant" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>tse_udp_loopback</transport_id>
          <transport_id>tse_shm</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
