#!/usr/bin/env bash
# Configures and builds Release into build/ (ccache when present). Usage: scripts/build.sh [targets]
set -euo pipefail
cd "$(dirname "$0")/.."
JOBS=${JOBS:-$(nproc)}
# ccache: paths relative to the checkout (a fresh clone elsewhere hits the same entries), and the
# sloppiness that lets it cache precompiled headers and the files built with them. torch's headers
# make every cold compile cost ~25 s, so this matters.
export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$PWD}"
export CCACHE_SLOPPINESS="${CCACHE_SLOPPINESS:-pch_defines,time_macros,include_file_mtime,include_file_ctime}"
export CCACHE_MAXSIZE="${CCACHE_MAXSIZE:-20G}"
if [ ! -f build/build.ninja ]; then
  cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release
fi
cmake --build build -j "$JOBS" ${1:+--target "$@"}
