#!/usr/bin/env bash
# One-command set-up for replan-bench (idempotent; safe to run again).
#   1. the Vulkan software driver SAPIEN needs on a machine without an NVIDIA GPU
#      (Mesa >= 24.3 lavapipe; on Debian 12 it comes from the release's backports suite),
#   2. a virtual environment in .venv with torch==2.13.0 (CPU) installed *before* anything
#      that depends on torch, so pip never pulls a multi-GB CUDA build,
#   3. the project itself with its pinned dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null || PYTHON=python3

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

mesa_version() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed 's/^[0-9]*://' || true; }

install_lavapipe() {
  if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
    echo "[setup] NVIDIA GPU found: using its Vulkan driver, skipping Mesa lavapipe"; return
  fi
  local have; have=$(mesa_version)
  if [ -n "$have" ] && dpkg --compare-versions "$have" ge 24.3; then
    echo "[setup] Mesa lavapipe $have already installed"; return
  fi
  . /etc/os-release
  local codename=${VERSION_CODENAME:?cannot read the release codename from /etc/os-release}
  local list=/etc/apt/sources.list.d/replan-bench-backports.sources
  if ! grep -rqs -- "${codename}-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    # Reuse the mirror this machine already uses for the main suite (never a hard-coded host).
    local uri
    uri=$(grep -hE '^\s*URIs:' /etc/apt/sources.list.d/*.sources 2>/dev/null | grep -v security | head -n1 | awk '{print $2}')
    if [ -z "$uri" ]; then
      uri=$(grep -hE '^\s*deb\s' /etc/apt/sources.list 2>/dev/null | grep -v security | head -n1 | awk '{print $2}')
    fi
    [ -n "$uri" ] || { echo "[setup] cannot find the apt mirror URI in /etc/apt/sources*" >&2; exit 1; }
    echo "[setup] adding ${codename}-backports from $uri"
    printf 'Types: deb\nURIs: %s\nSuites: %s-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
      "$uri" "$codename" | as_root tee "$list" >/dev/null
  fi
  as_root apt-get update -qq
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq -t "${codename}-backports" \
    mesa-vulkan-drivers libvulkan1 >/dev/null
  echo "[setup] installed Mesa lavapipe $(mesa_version)"
}

install_python() {
  [ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
  # torch first and pinned: the CPU wheel; an unpinned torch pulls a CUDA build.
  .venv/bin/python -m pip install -q torch==2.13.0
  .venv/bin/python -m pip install -q -e ".[dev]"
  echo "[setup] python environment ready in .venv"
}

case "${1:-all}" in
  system) install_lavapipe ;;
  python) install_python ;;
  all) install_lavapipe; install_python ;;
  *) echo "usage: .ci/setup.sh [all|system|python]" >&2; exit 2 ;;
esac
