#!/usr/bin/env bash
# The whole test suite: installs what is missing, starts the services, then formatting,
# lints, the build and every test. This is the test command README.md shows. Each step says
# how long it took, so a slow CI run shows where its time went.
set -euo pipefail
cd "$(dirname "$0")/.."

started=$SECONDS
step() {
  local begun=$SECONDS
  "$@"
  echo "test.sh: '$*' took $((SECONDS - begun)) s ($((SECONDS - started)) s in all)" >&2
}

step bash scripts/install.sh
step bash scripts/services.sh

step cargo fmt --all --check
step cargo clippy --workspace --all-targets -- -D warnings
# The process tests in tests/ run the binaries, so they are built first.
step cargo build --workspace --bins
step cargo test --workspace --no-run
step cargo test --workspace
