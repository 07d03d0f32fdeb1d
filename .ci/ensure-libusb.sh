#!/usr/bin/env bash
# Open3D's Python wheel links against the system libusb-1.0 (Debian package libusb-1.0-0).
# Install it when missing; say clearly what to do when that is not possible.
set -u
if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  exit 0
fi
echo "frustal set-up: libusb-1.0 (needed by Open3D) is missing; installing Debian package libusb-1.0-0 ..."
SUDO=""
if [ "$(id -u)" != "0" ]; then
  if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then SUDO="sudo -n"; else SUDO="none"; fi
fi
if [ "$SUDO" != "none" ] && command -v apt-get >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  if $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || \
     { $SUDO apt-get update -q >/dev/null 2>&1 && $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1; }; then
    echo "frustal set-up: installed libusb-1.0-0"
    exit 0
  fi
fi
cat >&2 <<'MSG'
frustal set-up: ERROR: cannot install libusb-1.0, which Open3D needs (import open3d fails without it).
  Install it as an administrator, then run the command again:
    Debian/Ubuntu:  sudo apt-get install libusb-1.0-0
    Fedora/RHEL:    sudo dnf install libusb1
    conda:          conda install -c conda-forge libusb
MSG
exit 1
