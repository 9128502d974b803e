#!/usr/bin/env bash
# Installs what VIPER-RL builds against, skipping what is already present. Idempotent.
#  1. Debian 12 packages (root or sudo): compilers, gRPC, Abseil, OpenCV, GoogleTest, ...
#  2. A Python virtual environment from requirements.txt: PyTorch's own libtorch (the `torch`
#     wheel, CUDA 13 + NCCL inside) for the C++ build, and the reference libraries (transformers,
#     PEFT, Captum, tokenizers, sentencepiece, mistral-common) for the tests.
#  3. ALFWorld's own text engine in a venv of its own (env/alfworld/requirements.txt).
#  4. kubernetes-validate for the manifest test, in a venv of its own (tests/deploy/requirements.txt).
# The venv lives in a cache shared by every clone on the machine, keyed by the pins and the Python
# version: ${VIPER_VENV_CACHE:-~/.cache/viper-rl}/venv-<key>. A fresh clone with unchanged pins
# only links ./.venv to it. `--venv-only` skips the Debian packages.
set -euo pipefail
cd "$(dirname "$0")/.."

install_debian_packages() {
  local packages=(
    build-essential cmake ninja-build pkg-config ccache git
    python3 python3-venv python-is-python3   # fast-downward-textworld's setup.py runs `python`
    libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
    libabsl-dev libssl-dev libopencv-dev
    libgtest-dev libgmock-dev
    nlohmann-json3-dev libyaml-cpp-dev libpcre2-dev libsentencepiece-dev
    libcivetweb-dev xz-utils
    iproute2 nftables prometheus curl   # the multi-host test: hosts in network namespaces, a real Prometheus
  )
  local missing=() p
  for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if [ ${#missing[@]} -eq 0 ]; then
    echo "install_deps: all ${#packages[@]} Debian packages present"
    return
  fi
  echo "install_deps: installing ${missing[*]}"
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || {
      echo "install_deps: need root or sudo to install: ${missing[*]}" >&2
      exit 1
    }
    sudo=sudo
  fi
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq
  $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
}

# ensure_venv NAME REQUIREMENTS LINK NOTE IMPORTS: the venv for these pins and this Python, shared
# as ${cache}/NAME-<key> (key: sha of the pins + Python version), created when missing and linked
# as ./LINK. One installer at a time per cache (clones on one machine may run CI side by side); a
# venv counts only once its marker is written, so an interrupted install is redone, not used.
ensure_venv() {
  local name="$1" requirements="$2" link="$3" note="$4" imports="$5"
  local python="${PYTHON:-python3}" key venv
  command -v "$python" >/dev/null || { echo "install_deps: no $python on PATH" >&2; exit 1; }
  key=$( { cat "$requirements"; "$python" -c 'import sys; print(sys.version)'; } | sha256sum | cut -c1-16)
  venv="${VIPER_VENV_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/viper-rl}/$name-$key"
  mkdir -p "$(dirname "$venv")"
  exec 9>"$venv.lock"
  flock 9
  if [ ! -f "$venv/.viper-complete" ]; then
    echo "install_deps: creating $venv from $requirements ($note)"
    rm -rf "$venv"
    "$python" -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade pip
    "$venv/bin/python" -m pip install -q -r "$requirements"
    # `import alfworld` creates $ALFWORLD_DATA when missing: give it a scratch folder.
    ALFWORLD_DATA="$(mktemp -d)" "$venv/bin/python" -c "$imports"
    cp "$requirements" "$venv/.viper-complete"
  else
    echo "install_deps: venv for $requirements present: $venv"
  fi
  flock -u 9
  ln -sfn "$venv" "$link"
}

install_venv() {
  ensure_venv venv requirements.txt .venv "torch is ~4 GB with its CUDA libraries" \
    'import torch, transformers, peft, captum, tokenizers, sentencepiece'
}

# ALFWorld's own engine (alfworld, textworld, fast-downward-textworld from PyPI) in a venv of its
# own: its pins (numpy, spacy, ...) are not the reference venv's, and only the alfworld env backend
# runs it.
install_alfworld_venv() {
  ensure_venv venv-alfworld env/alfworld/requirements.txt .venv-alfworld \
    "ALFWorld's engine; jericho and fast-downward build from source, ~2 min" \
    'import textworld, fast_downward, alfworld.agents.environment.alfred_tw_env, grpc, grpc_tools'
}

# kubernetes-validate (the Kubernetes API's schemas) for tests/deploy/k8s_manifest_test.sh: ~150 MB.
install_deploy_venv() {
  ensure_venv venv-deploy tests/deploy/requirements.txt .venv-deploy \
    "the Kubernetes manifests' validator" 'import kubernetes_validate, yaml'
}

if [ "${1:-}" != "--venv-only" ]; then
  install_debian_packages
fi
install_venv
install_alfworld_venv
install_deploy_venv
