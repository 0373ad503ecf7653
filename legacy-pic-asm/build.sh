#!/usr/bin/env bash
# Builds the legacy PIC18F1220 firmware (build/joint-link{1..6}.hex, with .cod and .lst) and
# the gpsim bridge module (build/libgpsim-bridge.so) used by tests/src/gpsim/.
#
#   legacy-pic-asm/build.sh               build (incremental), logs on stderr
#   legacy-pic-asm/build.sh --print-env   the same, then print on stdout the environment the
#                                         system tests use to find the prebuilt files:
#                                         eval "$(legacy-pic-asm/build.sh --print-env)"
#
# A missing tool is an error naming its Debian package; nothing is skipped.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"

need() { # tool package
  command -v "$1" >/dev/null 2>&1 || {
    echo "error: $1 not found (Debian package $2); needed: gputils gpsim gpsim-dev libglib2.0-dev g++ make pkg-config" >&2
    exit 1
  }
}
need gpasm gputils
need gpsim gpsim
need g++ g++
need make make
need pkg-config pkg-config
[ -f /usr/include/gpsim/modules.h ] || {
  echo "error: /usr/include/gpsim/modules.h missing (Debian package gpsim-dev)" >&2
  exit 1
}
pkg-config --exists glib-2.0 || {
  echo "error: glib-2.0 not known to pkg-config (Debian package libglib2.0-dev; gpsim's headers include glib)" >&2
  exit 1
}

make -C "$here" hex bridge >&2

if [ "${1:-}" = "--print-env" ]; then
  printf 'export LEGACY_PIC_BUILD_DIR=%q\n' "$here/build"
fi
