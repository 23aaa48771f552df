#!/bin/sh
# Install Debian's chromium for the browser tests (tests/test_visualize_browser.py): headless
# screenshots of exported meshcat pages, WebGL through SwiftShader. Idempotent: does nothing
# when /usr/bin/chromium is present; otherwise one `apt-get update`, then the install.
# Needs root (CI containers run as root); uses sudo when available otherwise.
set -eu

if [ -x /usr/bin/chromium ]; then
    echo "browser.sh: $(/usr/bin/chromium --version 2>/dev/null || echo chromium) already installed"
    exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then
        SUDO="sudo"
    else
        echo "browser.sh: need root (or sudo) to install chromium" >&2
        exit 1
    fi
fi

export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update
$SUDO apt-get install -y chromium
/usr/bin/chromium --version
