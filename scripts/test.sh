#!/usr/bin/env bash
# Runs every test of the workspace: `cargo test --workspace`. The gateway's system tests talk to
# real external programs (Debian's prometheus and chromium, Python eclipse-zenoh); they are
# installed first when missing (needs root for apt-get, as on CI and the team's machines).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${ROADPROF_SKIP_EXTERNAL:-0}" != 1 ]; then
    bash .ci/install-test-deps.sh
fi
cargo test --workspace "$@"
