#!/usr/bin/env bash
# Build the message packages in interfaces/ and install them into the virtual environment's own
# prefix (VENV, default .venv). That prefix is laid out like the ROS wheels': libraries in
# VENV/lib, which the wheels' start-up hook (ros_wheels_bootstrapper) puts on LD_LIBRARY_PATH,
# Python modules in VENV/lib/pythonX.Y/site-packages, and the ament index in VENV/share, so
# nothing else has to be set for rclpy to load the new types.
# Usage: interfaces/build.sh [VENV]
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
venv="$(cd "${1:-.venv}" && pwd)"
build_root="$venv/build/interfaces"
# rosidl looks its typesupports up in the ament index of AMENT_PREFIX_PATH.
export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export PATH="$venv/bin:$PATH"
for package in tf2_msgs flexlink_msgs control_msgs; do
  build="$build_root/$package"
  rm -rf "$build" && mkdir -p "$build"
  log="$build/build.log"
  if ! { cmake -S "$here/$package" -B "$build" -DCMAKE_BUILD_TYPE=Release \
           -DCMAKE_PREFIX_PATH="$venv" -DCMAKE_INSTALL_PREFIX="$venv" \
           -DPython3_EXECUTABLE="$venv/bin/python" -DBUILD_TESTING=OFF \
         && cmake --build "$build" -j "$(nproc)" \
         && cmake --install "$build"; } >"$log" 2>&1; then
    tail -n 40 "$log" >&2
    echo "interfaces/build.sh: building $package failed; full log in $log" >&2
    exit 1
  fi
done
