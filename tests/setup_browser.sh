#!/usr/bin/env bash
# Installs Debian's Chromium for the headless-browser test (tests/test_sim_meshcat.py), which
# screenshots a Meshcat recording. Idempotent: returns at once when /usr/bin/chromium exists.
#
# Only the `chromium` package is needed: it depends on GTK, NSS, fontconfig and friends and
# ships its own software WebGL (SwiftShader, /usr/lib/chromium/libvk_swiftshader.so), so no
# Mesa or X server is required. fonts-liberation (a Recommends) is added so the page's text
# (Meshcat's "Open Controls" button) renders with real glyphs on a bare machine.
#
# As root (CI) an install failure fails this script, so the test run stops loudly; without
# root (a developer machine without Chromium) it only warns, and the test skips with a reason.
set -euo pipefail

CHROMIUM=/usr/bin/chromium
PACKAGES=(chromium fonts-liberation)

if [ -x "$CHROMIUM" ]; then
    exit 0
fi

if [ "$(id -u)" -eq 0 ]; then
    SUDO=()
elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    SUDO=(sudo -n)
else
    echo "setup_browser.sh: $CHROMIUM is missing and this user cannot install packages;" \
        "run 'apt-get install chromium' as root. tests/test_sim_meshcat.py will be skipped." >&2
    exit 0
fi

if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup_browser.sh: $CHROMIUM is missing and apt-get is not available;" \
        "tests/test_sim_meshcat.py will be skipped." >&2
    exit 0
fi

echo "setup_browser.sh: installing ${PACKAGES[*]} ..." >&2
export DEBIAN_FRONTEND=noninteractive
"${SUDO[@]}" apt-get update -qq
"${SUDO[@]}" apt-get install -y -qq --no-install-recommends "${PACKAGES[@]}" >/dev/null

if [ ! -x "$CHROMIUM" ]; then
    echo "setup_browser.sh: apt-get finished but $CHROMIUM is still missing" >&2
    exit 1
fi
echo "setup_browser.sh: $("$CHROMIUM" --version 2>/dev/null | head -n 1)" >&2
