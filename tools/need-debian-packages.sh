#!/usr/bin/env bash
# Make sure Debian packages are installed: apt-get install them when running as root,
# otherwise print the exact command and fail. Usage: tools/need-debian-packages.sh PKG...
set -euo pipefail
missing=()
for pkg in "$@"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq || true
    apt-get install -y -qq "${missing[@]}"
else
    echo "error: missing Debian packages: ${missing[*]}" >&2
    echo "run:   sudo apt-get install -y ${missing[*]}" >&2
    exit 1
fi
