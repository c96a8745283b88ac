#!/usr/bin/env bash
# Runs every test of the workspace: `cargo test --workspace`, then the gateway's system tests
# and the map's page test, that talk to real external programs (Debian's prometheus and
# chromium, Python eclipse-zenoh).
# Those are `#[ignore]`d in a plain `cargo test`; here they are installed first when missing
# (needs root for apt-get, as on CI and the team's machines) and run with `--ignored`, in the
# same build. ROADPROF_SKIP_EXTERNAL=1 skips the install and those tests (and says so).
# Extra arguments go to both `cargo test` runs (e.g. `--release`).
# The examples (evaluation suites and benchmarks run by hand) are not built here: they hold no
# test, and code-generating and linking eight of them lengthens a cold build on 2 cores.
# `.ci/run`'s `cargo clippy --all-targets` type-checks them, so they cannot rot.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --lib --bins --tests "$@"
if [ "${ROADPROF_SKIP_EXTERNAL:-0}" = 1 ]; then
    echo "scripts/test.sh: ROADPROF_SKIP_EXTERNAL=1: the gateway's external-program tests were NOT run" >&2
    exit 0
fi
bash .ci/install-test-deps.sh
# `--workspace` keeps the feature set of the first run: nothing is rebuilt.
cargo test --workspace --test system "$@" -- --ignored
