<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>derg_ros</name>
  <version>0.1.0</version>
  <description>Distributed Explicit Reference Governor (D-ERG) for provably safe nano-quadrotor swarms: core library, offline simulator and ROS 2 nodes.</description>
  <maintainer email="derg-ros@example.com">derg_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- Keys of this package's own rosdep file (rosdep/derg_ros.yaml, installed to
       share/derg_ros/rosdep): PyPI packages that rosdistro does not resolve on Ubuntu
       24.04. Register it before rosdep install (README, "On a ROS 2 Jazzy machine"). -->
  <exec_depend>python3-numba-pip</exec_depend>
  <exec_depend>python3-threadpoolctl-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <!-- derg_campaign and derg_faults run their batches on Dask (python3-dask,
       python3-distributed on Ubuntu 24.04): pip install 'derg_ros[campaign]', as the
       nodes do not need it and rosdep keys for Dask are not assured. -->
  <exec_depend>python3-protobuf</exec_depend>
  <!-- The orca filter calls RVO2 through pyrvo, which no rosdep key ships:
       pip install pyrvo==0.4.3 without its dependencies (its ir-sim requirement is never imported;
       requirements-nodeps.txt). The other filters do not need it. -->

  <!-- scripts/multihost.sh (a source-tree tool, not installed) needs iproute2. Its loss
       option needs nftables, and its user-space netem (for kernels without sch_netem)
       iptables, libnetfilter-queue-dev and pip install 'derg_ros[netem]'
       (requirements-netem.txt). No double hyphen may stand in an XML comment. -->

  <test_depend>python3-pytest</test_depend>
  <!-- test/test_peers.py checks the peers' QPs against a real QP solver through qpsolvers,
       and benchmarks/bench_peers.py compares its OSQP, Clarabel and ProxQP backends: no
       rosdep key ships them, so pip install 'derg_ros[test,bench]'. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
