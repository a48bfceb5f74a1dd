# shellcheck shell=bash
# Sourced by the Cycles benchmarks: installs Debian's `blender` if it is missing and this runs as
# root (only these benchmarks use it), else stops with a one-line error naming the caller.
if ! command -v blender > /dev/null; then
  if [ "$(id -u)" = 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q blender > /dev/null
  else
    echo "$(basename "$0"): blender not found (apt-get install blender, as root)" >&2
    exit 1
  fi
fi
