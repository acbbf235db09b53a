#!/usr/bin/env bash
# Create the project's virtual environment and install wmrtrack into it (editable).
# Usage: tools/bootstrap.sh PYTHON VENV
# On a fresh Debian/Ubuntu machine Python's venv module may be missing (package
# python3-venv): installed with apt-get when running as root, else the exact command
# is printed and the script fails.
set -euo pipefail
python=${1:-python3}
venv=${2:-.venv}
here=$(cd "$(dirname "$0")" && pwd)

if ! command -v "$python" >/dev/null 2>&1; then
    echo "error: $python not found; install Python >= 3.11 (Debian: apt-get install python3)" >&2
    exit 1
fi
if ! "$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
    echo "error: $("$python" --version 2>&1) is too old; wmrtrack needs Python >= 3.11" >&2
    exit 1
fi
if ! "$python" -c 'import venv, ensurepip' >/dev/null 2>&1; then
    ver=$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
    "$here/need-debian-packages.sh" "python${ver}-venv" || "$here/need-debian-packages.sh" python3-venv
fi
if [ ! -x "$venv/bin/python" ]; then
    "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --upgrade pip
"$venv/bin/python" -m pip install --quiet -e ".[test]"
echo "wmrtrack installed in $venv ($("$venv/bin/python" --version))"
