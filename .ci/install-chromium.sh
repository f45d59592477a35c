#!/bin/sh
# Install Debian's headless-capable Chromium for tests/test_rerun_browser.py.
# Never fails the CI run: without apt (or without root, or offline) it says why and exits 0,
# and the browser test then skips with "Chromium not found".
set -u
for b in chromium chromium-browser google-chrome; do
    if command -v "$b" >/dev/null 2>&1; then
        echo "install-chromium: $b already present ($(command -v "$b"))"
        exit 0
    fi
done
if ! command -v apt-get >/dev/null 2>&1; then
    echo "install-chromium: apt-get not available; skipping (the browser test will skip)"
    exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
        SUDO="sudo -n"
    else
        echo "install-chromium: not root and no passwordless sudo; skipping (the browser test will skip)"
        exit 0
    fi
fi
export DEBIAN_FRONTEND=noninteractive
if $SUDO apt-get update -q && $SUDO apt-get install -y -q chromium; then
    echo "install-chromium: installed $(command -v chromium)"
else
    echo "install-chromium: apt-get install chromium failed; skipping (the browser test will skip)"
fi
exit 0
