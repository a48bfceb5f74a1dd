#!/usr/bin/env bash
# Installs everything shiftstack needs to build and test on Debian 12 (bookworm). Idempotent.
# Run as root (or with sudo available).
set -euo pipefail

PKGS=(
  build-essential cmake pkg-config git
  libopenexr-dev openexr
  libopenimageio-dev openimageio-tools libopencv-core-dev
  libtbb-dev libembree-dev libglm-dev libpng-dev libdeflate-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  nlohmann-json3-dev libcli11-dev libtinyobjloader-dev libtinygltf-dev
  python3-numpy python3-skimage python3-opencv python3-matplotlib
  time bc clang-format clang-14 libclang-rt-14-dev
  slurm-wlm munge
)

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

missing=()
for p in "${PKGS[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  echo "install-deps: all ${#PKGS[@]} packages already installed"
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
