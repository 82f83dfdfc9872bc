#!/usr/bin/env bash
# Install Debian's chromium + chromium-driver for the browser tests (tests/test_viewer_browser.py).
# Idempotent. Exit status: 0 when /usr/bin/chromium (and /usr/bin/chromedriver) are there and
# run afterwards; 1 when they cannot be installed (no apt-get, not root and no passwordless
# sudo, apt-get failed, or the installed browser does not start). .ci/run stops on that unless
# JAXADMM_CI_ALLOW_SKIPS=1 (then the browser tests skip and say why).
set -u

CHROMIUM=/usr/bin/chromium
DRIVER=/usr/bin/chromedriver

fail() {
    echo "install_browser: $*; the browser tests cannot run" >&2
    exit 1
}

check() {
    [ -x "$CHROMIUM" ] && [ -x "$DRIVER" ] || return 1
    local v
    v="$("$CHROMIUM" --version 2>/dev/null | tail -n 1)" || return 1
    [ -n "$v" ] || return 1
    echo "install_browser: $v; $("$DRIVER" --version 2>/dev/null | head -n 1)"
}

if check; then
    echo "install_browser: already installed"
    exit 0
fi
command -v apt-get >/dev/null 2>&1 || fail "apt-get not available"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        SUDO="sudo -n"
    else
        fail "not root and no passwordless sudo"
    fi
fi
APT_OPTS=(-o Acquire::Retries=3 -o DPkg::Lock::Timeout=120)
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get "${APT_OPTS[@]}" update -q \
    || fail "apt-get update failed"
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get "${APT_OPTS[@]}" install -y -q \
    chromium chromium-driver || fail "apt-get install chromium chromium-driver failed"
check || fail "chromium installed but $CHROMIUM --version does not run"
echo "install_browser: installed"
exit 0
