# What rosdistro says of the rosdep keys derg_ros uses (facts for test/test_package.py,
# taken by hand from ros/rosdistro rosdep/python.yaml at commit
# 000730dc5f916eb05b15d3f183bd1c17bf1b4722): key -> its rule for Ubuntu, and the PyPI name
# of the same package. A key that rosdistro does not resolve on noble (python3-numba: bionic
# and focal only) or does not have (threadpoolctl, mcap-ros2-support) is defined in
# rosdep/derg_ros.yaml instead.
python_yaml:
  python3-matplotlib: {ubuntu: [python3-matplotlib], pypi: matplotlib}
  python3-numpy: {ubuntu: [python3-numpy], pypi: numpy}
  python3-protobuf: {ubuntu: [python3-protobuf], pypi: protobuf}
  python3-pytest: {ubuntu: [python3-pytest], pypi: pytest}
  python3-scipy: {ubuntu: [python3-scipy], pypi: scipy}
  python3-tqdm: {ubuntu: {'*': [python3-tqdm], xenial: null}, pypi: tqdm}
  python3-yaml: {ubuntu: [python3-yaml], pypi: pyyaml}
  python3-numba: {ubuntu: {bionic: [python3-numba], focal: [python3-numba]}, pypi: numba}
absent:        # looked for in the same file, not there
  - python3-threadpoolctl
  - python3-threadpoolctl-pip
  - python3-numba-pip
  - python3-mcap-ros2-support-pip
  - mcap-ros2-support-pip
# ROS 2 Jazzy packages (keys resolved from the distribution itself, ros-jazzy-*)
jazzy_packages: [rclpy, geometry_msgs, nav_msgs, std_msgs, visualization_msgs,
                 diagnostic_msgs, std_srvs, rcl_interfaces, ament_index_python, launch,
                 launch_ros]
