#!/usr/bin/env bash
# Debian packages LocoHarv needs: EGL and Mesa's software renderer for MuJoCo's offscreen
# rendering on the CPU, and Chromium for the operator console's browser tests (Playwright drives
# /usr/bin/chromium; it never downloads a browser), and libusb for pyrealsense2. Installs only
# what is missing (needs root or sudo).
set -euo pipefail
packages=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 chromium libusb-1.0-0)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "system-deps: all present (${packages[*]})"
  exit 0
fi
echo "system-deps: installing ${missing[*]}"
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
$sudo apt-get update -q
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q --no-install-recommends "${missing[@]}"
