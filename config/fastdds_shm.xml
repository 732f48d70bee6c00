<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for one host: shared memory with a short port health check, and UDP on
  the loopback interface only. derg_run gives it to every node it starts (unless
  FASTRTPS_DEFAULT_PROFILES_FILE is set already, or the agents run in network namespaces);
  with `ros2 run`, export FASTRTPS_DEFAULT_PROFILES_FILE=<share/derg_ros/config>/fastdds_shm.xml.

  Why: when a participant joins a running graph (a goal player, a ros2 tool), a process that
  first sends to it opens a shared-memory port and health-checks it, holding the transport's
  lock for a third of healthy_check_timeout_ms (default 1000 ms: eProsima/Fast-DDS issue
  6535). Every publisher of that process waits, and a 500 Hz tick stalled 334-342 ms in about
  half of the benchmark runs. With 30 ms no stall over 22 ms was seen (docs/compiled_kernel.md).

  Each participant also announces itself every 0.5 s (Fast DDS: 3 s). A process that joins
  (a ros2 tool, a new agent) found a running one after 0.13-0.2 s or, every other start,
  after 1.8-2.8 s, waiting for that announcement; with 0.5 s, after 0.13-0.55 s
  (plain rclpy nodes; the param-list case of benchmarks/bench_startup.py).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>derg_shm</transport_id>
      <type>SHM</type>
      <healthy_check_timeout_ms>30</healthy_check_timeout_ms>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>derg_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="derg_one_host" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>derg_shm</transport_id>
        <transport_id>derg_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <discovery_config>
          <leaseAnnouncement>
            <sec>0</sec>
            <nanosec>500000000</nanosec>
          </leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
