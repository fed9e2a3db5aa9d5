# rosdep rules for what rosdistro has no key for (yet), by pip. Add it to rosdep's sources once:
#   echo "yaml file://$PWD/rosdep/wmr_control.yaml" | \
#     sudo tee /etc/ros/rosdep/sources.list.d/50-wmr-control.list && rosdep update
python3-foxglove-sdk-pip:
  debian:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
python3-numba-pip:
  debian:
    pip:
      packages: [numba]
  ubuntu:
    pip:
      packages: [numba]
