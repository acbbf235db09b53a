#!/usr/bin/env bash
# Make sure Debian packages are installed: apt-get install them when running as root,
# otherwise print the exact command and fail. Usage: tools/need-debian-packages.sh PKG...
# Only what the project runs is installed (--no-install-recommends: qemu-system-arm's
# recommends alone bring GTK, GStreamer, PulseAudio and SDL); apt's own output goes to
# build/apt.log, and a line per step here says what happens.
set -euo pipefail
missing=()
for pkg in "$@"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
    build="$(cd "$(dirname "$0")/.." && pwd)/build"
    mkdir -p "$build"
    log="$build/apt.log"
    export DEBIAN_FRONTEND=noninteractive
    echo "apt-get: updating the package lists (output: build/apt.log)"
    apt-get update >>"$log" 2>&1 || echo "apt-get update failed (the lists on disk are used; see build/apt.log)"
    echo "apt-get: installing ${missing[*]} without recommends (output: build/apt.log)"
    if ! apt-get install -y --no-install-recommends "${missing[@]}" >>"$log" 2>&1; then
        echo "error: apt-get install ${missing[*]} failed; the end of build/apt.log:" >&2
        tail -n 20 "$log" >&2
        exit 1
    fi
    echo "apt-get: installed ${missing[*]}"
else
    echo "error: missing Debian packages: ${missing[*]}" >&2
    echo "run:   sudo apt-get install -y --no-install-recommends ${missing[*]}" >&2
    exit 1
fi
