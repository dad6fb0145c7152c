#!/usr/bin/env bash
# Installs what Huginn needs to build and test on Debian 12 (bookworm). Idempotent: it only
# installs what is missing, so running it again is quick.
set -euo pipefail

packages=(
  pkg-config clang libclang-dev              # bindgen, for ffmpeg-sys and opencv
  libopencv-dev                              # SIFT, essential matrices and PnP (huginn-pair)
  libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libavfilter-dev libavdevice-dev
  ffmpeg                                     # the command line, for benchmarks and test fixtures
  python3 python3-pip                        # the py360convert reference
  postgresql postgresql-client redis-server  # the stores (started by scripts/services.sh), psql for tests
  openssl                                    # certificates for the coordinator's TLS test
)

# A package counts as present when dpkg has it, or when what it provides is already on the
# machine from elsewhere (Python from pyenv, say).
provides() {
  case "$1" in
    python3) command -v python3 ;;
    python3-pip) python3 -m pip --version ;;
    postgresql) command -v pg_ctlcluster ;;
    postgresql-client) command -v psql ;;
    redis-server) command -v redis-server ;;
    *) false ;;
  esac >/dev/null 2>&1
}
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" && continue
  provides "$p" && continue
  missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  echo "install.sh: installing ${missing[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

here=$(cd "$(dirname "$0")/.." && pwd)
if ! python3 -c "import py360convert, PIL, numpy, onnx, onnxruntime" 2>/dev/null; then
  echo "install.sh: installing the Python reference (tests/reference/requirements.txt)"
  python3 -m pip install -q -r "$here/tests/reference/requirements.txt" 2>/dev/null \
    || python3 -m pip install -q --break-system-packages -r "$here/tests/reference/requirements.txt"
fi

if ! command -v cargo >/dev/null; then
  echo "install.sh: no Rust toolchain found. Install Rust 1.94 or newer with rustup (https://rustup.rs)." >&2
  exit 1
fi
version=$(cargo --version | awk '{print $2}')
if [ "$(printf '%s\n1.94.0\n' "$version" | sort -V | head -n1)" != "1.94.0" ]; then
  echo "install.sh: cargo $version is too old; Huginn needs Rust 1.94 or newer (rustup update)." >&2
  exit 1
fi
