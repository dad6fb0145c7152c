#!/usr/bin/env bash
# The whole test suite: installs what is missing, starts the services, then formatting,
# lints, the build and every test. This is the test command README.md shows.
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/install.sh
bash scripts/services.sh

cargo fmt --all --check
cargo clippy --workspace --all-targets -- -D warnings
# The process tests in tests/ run the binaries, so they are built first.
cargo build --workspace --bins
cargo test --workspace
