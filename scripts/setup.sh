#!/usr/bin/env bash
# Installs every Debian 12 package vlma needs (only those missing), then configures and
# builds into build/. Idempotent: on a built tree it takes seconds.
set -euo pipefail
cd "$(dirname "$0")/.."

# BUILD_PACKAGES build the programs; TEST_PACKAGES only the tests (CI installs both: PACKAGES).
BUILD_PACKAGES=(
  build-essential cmake ninja-build pkg-config git ca-certificates
  libeigen3-dev libopencv-dev libpcl-dev libceres-dev libsqlite3-dev
  libgrpc++-dev libgrpc-dev libprotobuf-dev protobuf-compiler protobuf-compiler-grpc
  golang-github-gogo-googleapis-dev  # only for google/api/{annotations,http}.proto
  libcpp-httplib-dev                 # REST/HTTP server of vlma-server (server/)
  zlib1g-dev curl python3
  libcli11-dev                       # command lines of vlma and vlma-sim (subcommands, --help)
  libyaml-cpp-dev                    # YAML of ROS camera_info, Kalibr, metadata.yaml, rosbag2
  libjsoncpp-dev                     # changes.json (vlma changes) and the change benchmark scorer
  # ROS 1 bags (io/bag/): Debian's rosbag storage library and message headers, no ROS runtime;
  # its bag.h includes pluginlib, class_loader and rcpputils headers.
  librosbag-storage-dev pluginlib-dev libclass-loader-dev librcpputils-dev
  libsensor-msgs-dev libnav-msgs-dev libgeometry-msgs-dev libtf2-msgs-dev
  liblz4-dev libzstd-dev             # MCAP chunk compression
  libarchive-dev                     # the upload tar reader (server/tar_reader.cpp)
  liblzf-dev                         # LZF of PCD binary_compressed (io/pointcloud.cpp)
)
TEST_PACKAGES=(
  libgtest-dev libgmock-dev
  chromium chromium-driver python3-selenium  # browser tests of the web page, demo screenshot
  openssl                            # tests: CAs and certificates for TLS / mutual TLS
  # Bag tests: bags written by Debian's python3-rosbag; images decoded by PIL; MCAP by npm.
  python3-rosbag python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-tf2-msgs
  python3-pil                        # (node and npm come with the machine; the MCAP tests skip without them)
)
PACKAGES=("${BUILD_PACKAGES[@]}" "${TEST_PACKAGES[@]}")
# VLMA_SETUP_PACKAGES=build: only BUILD_PACKAGES (the image build, -DVLMA_BUILD_TESTS=OFF).
[ "${VLMA_SETUP_PACKAGES:-all}" = build ] && PACKAGES=("${BUILD_PACKAGES[@]}")

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "[setup] installing ${#missing[@]} Debian packages: ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "[setup] all ${#PACKAGES[@]} Debian packages present"
fi
# VLMA_SETUP_ONLY=packages: stop here (the image's cached package layer).
[ "${VLMA_SETUP_ONLY:-}" = packages ] && exit 0

BUILD_DIR=${VLMA_BUILD_DIR:-build}
if [ ! -f "$BUILD_DIR/build.ninja" ]; then
  # VLMA_CMAKE_ARGS: extra configure options (the image build: -DVLMA_BUILD_TESTS=OFF).
  # shellcheck disable=SC2086
  cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=Release ${VLMA_CMAKE_ARGS:-}
fi
JOBS=${VLMA_JOBS:-$(nproc)}
# VLMA_TARGETS: build only these targets (space-separated; default: all).
# shellcheck disable=SC2086
cmake --build "$BUILD_DIR" -j "$JOBS" ${VLMA_TARGETS:+--target $VLMA_TARGETS}
echo "[setup] built into $BUILD_DIR/ (binaries in $BUILD_DIR/bin)"
