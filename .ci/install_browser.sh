#!/usr/bin/env bash
# Install Debian's chromium + chromium-driver for the browser tests (tests/test_viewer_browser.py).
# Idempotent; never fails the CI: without apt (or root) it says the browser tests will skip.
set -u

if [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; then
    echo "install_browser: chromium already installed ($(/usr/bin/chromium --version 2>/dev/null | tail -n 1))"
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install_browser: apt-get not available; browser tests will skip"
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        SUDO="sudo -n"
    else
        echo "install_browser: not root and no passwordless sudo; browser tests will skip"
        exit 0
    fi
fi
export DEBIAN_FRONTEND=noninteractive
if $SUDO apt-get update -q && $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver; then
    echo "install_browser: installed $(/usr/bin/chromium --version 2>/dev/null | tail -n 1)"
else
    echo "install_browser: apt-get failed; browser tests will skip"
fi
exit 0
