#!/bin/sh
# Set up scanbot on a fresh Debian (Python 3.11, as root) or any machine with python3 and venv:
# installs the Debian packages that are missing, then a virtual environment in .venv with scanbot
# and its test tools. Safe to run again.
set -eu
cd "$(dirname "$0")"

need=""
python3 -c "import venv, ensurepip" 2>/dev/null || need="$need python3-venv python3-pip"
# Open3D (capture and recon) loads these shared libraries at import (../shared/NOTES-open3d.md)
for pair in libusb-1.0.so.0:libusb-1.0-0 libEGL.so.1:libegl1 libGL.so.1:libgl1; do
    lib=${pair%%:*}; pkg=${pair##*:}
    ldconfig -p 2>/dev/null | grep -q "$lib" || need="$need $pkg"
done
# the browser test of scanbot view and report.html (tests/test_view.py) drives Debian's Chromium
command -v chromium >/dev/null 2>&1 || need="$need chromium"
if [ -n "$need" ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "setup: installing Debian packages:$need"
        DEBIAN_FRONTEND=noninteractive apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $need >/dev/null
    else
        echo "setup: missing$need; install them (as root: apt-get install$need) and run again" >&2
        exit 1
    fi
fi

if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[test]"
# numba compiles the planner's kernels on first use (about 15 s on 2 cores) and caches them beside the
# sources: plan a small generated floor once here, so that the first `scanbot plan` does not wait for it
echo "setup: compiling the planner's kernels"
.venv/bin/python -c "from scanbot.synthetic import office_floor; from scanbot.plan.planner import plan; \
plan(office_floor(8.0, 6.0, resolution_m=0.1, seed=0))" >/dev/null 2>&1 \
    || echo "setup: compiling the planner's kernels failed; the first plan will compile them" >&2
echo "setup: ready (.venv/bin/scanbot)"
