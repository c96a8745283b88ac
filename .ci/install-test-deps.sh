#!/usr/bin/env bash
# Installs the external programs the gateway's system tests use: Debian's prometheus and
# chromium, and the eclipse-zenoh Python package. Non-interactive and idempotent: what is
# already installed is left as it is. Called by scripts/test.sh before it runs those tests
# (`cargo test --workspace --test system -- --ignored`).
set -euo pipefail
export DEBIAN_FRONTEND=noninteractive

need_apt=()
command -v prometheus >/dev/null 2>&1 || need_apt+=(prometheus)
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
if [ "${#need_apt[@]}" -gt 0 ]; then
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

PY="${PYTHON:-python3}"
zenoh_version() {
    "$PY" -c 'import importlib.metadata as m; print(m.version("eclipse-zenoh"))' 2>/dev/null
}
if [ "$(zenoh_version)" != "1.10.2" ]; then
    "$PY" -m pip install --quiet --disable-pip-version-check eclipse-zenoh==1.10.2 \
        || "$PY" -m pip install --quiet --disable-pip-version-check --break-system-packages eclipse-zenoh==1.10.2
fi
echo "test dependencies: prometheus $(prometheus --version 2>&1 | head -1 | awk '{print $3}'), $(chromium --version 2>/dev/null | head -1), python eclipse-zenoh $(zenoh_version)"
