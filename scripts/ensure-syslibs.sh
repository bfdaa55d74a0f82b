#!/usr/bin/env bash
# Make sure the system libraries open3d's wheel links against are present.
# As root on Debian/Ubuntu: install the missing ones with apt-get. Otherwise: say what to install.
set -euo pipefail
needed=(libusb-1.0-0 libgl1 libgomp1)
command -v dpkg-query >/dev/null 2>&1 || exit 0   # not Debian-like: nothing we can check
missing=()
for pkg in "${needed[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "installing system libraries for open3d: ${missing[*]}" >&2
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null 2>&1 \
    || { apt-get update -qq >/dev/null && apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null; }
else
  echo "occlude needs these system libraries for open3d: ${missing[*]} -- install them with: sudo apt-get install ${missing[*]}" >&2
  exit 1
fi
