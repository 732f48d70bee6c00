# rosdep keys of derg_ros that rosdistro does not define for Ubuntu 24.04 (noble):
# PyPI packages, installed by `rosdep install` through pip. Register this file once:
#   echo "yaml file://$(ros2 pkg prefix derg_ros)/share/derg_ros/rosdep/derg_ros.yaml" \
#     | sudo tee /etc/ros/rosdep/sources.list.d/50-derg_ros.list && rosdep update
# (before the first build: the path of this file in the source tree). The versions the
# project is tested with are pinned in requirements.txt and requirements-ros.txt.
python3-mcap-ros2-support-pip:      # the recorder's MCAP log (ros2 bag, Foxglove read it)
  debian:
    pip:
      packages: [mcap-ros2-support]
  ubuntu:
    pip:
      packages: [mcap-ros2-support]
python3-numba-pip:                  # rosdistro's python3-numba stops at focal
  debian:
    pip:
      packages: [numba]
  ubuntu:
    pip:
      packages: [numba]
python3-threadpoolctl-pip:          # one BLAS thread for the offline design
  debian:
    pip:
      packages: [threadpoolctl]
  ubuntu:
    pip:
      packages: [threadpoolctl]
