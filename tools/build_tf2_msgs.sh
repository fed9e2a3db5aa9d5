#!/usr/bin/env bash
# Build tf2_msgs (TFMessage, what /tf carries) into the virtual environment VENV.
#   bash tools/build_tf2_msgs.sh VENV
# Every ROS install has it (ros-jazzy-tf2-msgs), but PyPI has no wheel of it. It builds here
# from its one message, `geometry_msgs/TransformStamped[] transforms`, with cmake and the rosidl
# generators that PyPI does have (requirements.txt): the same definition gives the same type
# hash as Jazzy's (a test checks it). About 20 s.
set -euo pipefail
venv=$(cd "$1" && pwd)
python="$venv/bin/python"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The wheels' exported cmake files name the include folders of the machine that built them;
# point them at this venv's Python and numpy.
py_include=$("$python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
np_include=$("$python" -c 'import numpy; print(numpy.get_include())')
{ grep -rlZ '/opt/python/cp311-cp311' "$venv"/share/*/cmake 2>/dev/null || true; } \
  | xargs -0 -r sed -i \
      -e "s#/opt/python/cp311-cp311/include/python3.11#$py_include#g" \
      -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$np_include#g"

source="$work/src/tf2_msgs"
mkdir -p "$source/msg"
echo 'geometry_msgs/TransformStamped[] transforms' > "$source/msg/TFMessage.msg"
cat > "$source/package.xml" <<'XML'
<?xml version="1.0"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.36.0</version>
  <description>tf2_msgs/msg/TFMessage only, built by wmr_control's tools/setup.sh</description>
  <maintainer email="wmr-control@example.com">wmr_control developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export><build_type>ament_cmake</build_type></export>
</package>
XML
cat > "$source/CMakeLists.txt" <<'CMAKE'
cmake_minimum_required(VERSION 3.16)
project(tf2_msgs)
find_package(ament_cmake REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME} "msg/TFMessage.msg" DEPENDENCIES geometry_msgs)
ament_export_dependencies(rosidl_default_runtime)
ament_package()
CMAKE

export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv" PATH="$venv/bin:$PATH"
if ! { cmake -S "$source" -B "$work/build" -DCMAKE_INSTALL_PREFIX="$venv" \
         -DPython3_EXECUTABLE="$python" -DBUILD_TESTING=OFF \
       && cmake --build "$work/build" -j "$(nproc)" \
       && cmake --install "$work/build"; } > "$work/build.log" 2>&1; then
  tail -n 40 "$work/build.log" >&2
  echo "build_tf2_msgs: the build failed (the log's end is above)" >&2
  exit 1
fi
"$python" -c 'import tf2_msgs.msg' || { echo 'build_tf2_msgs: built, but not importable' >&2;
                                        exit 1; }
