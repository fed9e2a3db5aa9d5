# rosdep rules for what rosdistro has no key for (yet). Add it to rosdep's sources once:
#   echo "yaml file://$PWD/rosdep/wmr_control.yaml" | \
#     sudo tee /etc/ros/rosdep/sources.list.d/50-wmr-control.list && rosdep update
python3-foxglove-sdk-pip:
  debian:
    pip:
      packages: [foxglove-sdk]
  ubuntu:
    pip:
      packages: [foxglove-sdk]
