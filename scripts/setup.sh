#!/usr/bin/env bash
# ude2 set-up: installs every Debian 12 package the project needs (idempotent; prints what it installs),
# then configures and builds into build/ (Release). Run as root, or as a user with sudo.
#   bash scripts/setup.sh              packages + build/
#   bash scripts/setup.sh --no-build   packages only
#   bash scripts/setup.sh --sanitize   packages + build-asan/ (AddressSanitizer + UBSan)
#   bash scripts/setup.sh --fuzz       packages + build-fuzz/ (the libFuzzer targets only; scripts/fuzz.sh runs them)
set -euo pipefail
cd "$(dirname "$0")/.."

build=1
build_dir=build
cmake_extra=()
for arg in "$@"; do
  case "$arg" in
    --no-build) build=0 ;;
    --sanitize) build_dir=build-asan; cmake_extra+=(-DUDE2_SANITIZE=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo) ;;
    --fuzz) build_dir=build-fuzz; cmake_extra+=(-DUDE2_FUZZ=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo) ;;
    *) echo "error: setup.sh: unknown option '$arg' (expected --no-build, --sanitize or --fuzz)" >&2; exit 2 ;;
  esac
done

packages=(
  # tool chain: clang compiles against the precompiled LibTorch header ~3x faster than g++ (below);
  # libclang-rt-14-dev holds its sanitizer runtimes
  build-essential clang-14 libclang-rt-14-dev cmake ninja-build pkg-config git ca-certificates
  # the formatter the tree is formatted with (scripts/format.sh, the CTest entry "format"): version 14 exactly
  clang-format-14
  # LibTorch 1.13 and a fast BLAS (the reference BLAS is ~10x slower)
  libtorch-dev libopenblas0-pthread
  # Gloo's headers, for c10d's Gloo process group (data parallel training; the library is in libtorch)
  libgloo-dev
  # config, logging, command lines, tests; YAML for the official UDE-2 configs (ude2-data import-official)
  nlohmann-json3-dev libspdlog-dev libfmt-dev libcli11-dev catch2 libyaml-cpp-dev
  # audio decode and resampling, beats/onsets, npz, figures
  libsndfile1-dev libsamplerate0-dev libaubio-dev libzip-dev libcairo2-dev
  # videos: H.264 + AAC in mp4 through FFmpeg's libraries (libavcodec59 links libx264)
  libavformat-dev libavcodec-dev libswscale-dev libavutil-dev
  # glTF 2.0 motion files (.glb, .gltf: io/gltf.h)
  libtinygltf-dev
  # ude2-serve: HTTP/1.1 and WebSocket (Boost.Beast and Asio, header-only in Boost 1.74)
  libboost-dev
  # the synthetic world's audio: General MIDI synthesis and speech synthesis
  fluidsynth libfluidsynth-dev fluid-soundfont-gm flite flite1-dev
  # benchmarks: assimp's BVH importer is the comparison point for BVH loading
  libassimp-dev
  # tests: scripts/export_encoders.py writes TorchScript encoders with Debian's PyTorch (the same LibTorch 1.13),
  # proving the file contract across the language boundary
  python3-torch
  # tests of the glTF files and of ude2-serve's page as users open them: the Khronos validator under Node, three.js
  # in headless chromium (tests/web; its npm packages below, three.js also served by ude2-serve); Blender converts
  # ude2's glTF to binary FBX (scripts/blender_fbx.py)
  chromium blender
)
# Node and npm: Debian's, unless a Node is already installed (a nodesource Node carries its own npm and conflicts
# with Debian's npm package).
if ! command -v node > /dev/null || ! command -v npm > /dev/null; then packages+=(nodejs npm); fi

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then missing+=("$p"); fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "[setup] all ${#packages[@]} Debian packages are installed"
else
  echo "[setup] installing ${#missing[@]} Debian packages: ${missing[*]}"
  if [ "$(id -u)" -eq 0 ]; then
    SUDO=()
  elif command -v sudo > /dev/null; then
    SUDO=(sudo)
  else
    echo "error: setup.sh: packages missing (${missing[*]}) and not root; run as root or install sudo" >&2
    exit 2
  fi
  export DEBIAN_FRONTEND=noninteractive
  "${SUDO[@]}" apt-get update -q
  "${SUDO[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
  echo "[setup] installed: ${missing[*]}"
fi

blas=$(readlink -f /usr/lib/x86_64-linux-gnu/libblas.so.3 2>/dev/null || true)
echo "[setup] BLAS in use: ${blas:-unknown}"
case "$blas" in
  *openblas*) ;;
  *) echo "[setup] warning: libblas.so.3 is not OpenBLAS; LibTorch will be ~10x slower" \
          "(fix: update-alternatives --config libblas.so.3-x86_64-linux-gnu)" ;;
esac

# tests/web's npm packages (gltf-validator, three, puppeteer-core; pinned by its package-lock.json), from the npm
# registry, when missing or older than the lock file. Puppeteer drives Debian's chromium: it downloads no browser.
web="$PWD/tests/web"
if [ ! -f "$web/node_modules/.package-lock.json" ] || [ "$web/package-lock.json" -nt "$web/node_modules/.package-lock.json" ]; then
  echo "[setup] installing tests/web's npm packages (npm ci): gltf-validator, three, puppeteer-core"
  (cd "$web" && PUPPETEER_SKIP_DOWNLOAD=1 npm ci --no-audit --no-fund --loglevel=error)
else
  echo "[setup] tests/web's npm packages are installed"
fi

[ "$build" -eq 1 ] || exit 0
jobs=$(nproc 2> /dev/null || echo 2)
# Ninja, not Make: CMake's Makefiles list every source's precompiled-header flags in one flags.make that all
# objects depend on, so adding any .cpp file rebuilt the whole library; Ninja rebuilds only what changed.
# clang++, not g++: a translation unit spends most of its time on the precompiled LibTorch header, which g++
# loads whole (a 640 MB image, ~14 s of CPU per file even for an empty one) and clang reads lazily, with the
# header's templates instantiated once in the PCH (~4 s); the full build drops from ~16 to ~6 minutes on 2 cores.
# UDE2_CXX=g++ picks another compiler.
cxx=${UDE2_CXX:-clang++-14}
command -v "$cxx" > /dev/null || { echo "error: setup.sh: compiler '$cxx' not found (set UDE2_CXX)" >&2; exit 2; }
cxx_path=$(command -v "$cxx")
if [ -f "$build_dir/CMakeCache.txt" ] && ! grep -q '^CMAKE_GENERATOR:INTERNAL=Ninja$' "$build_dir/CMakeCache.txt"; then
  echo "[setup] $build_dir/ was configured with another generator: reconfiguring it for Ninja"
  rm -rf "$build_dir"
fi
if [ -f "$build_dir/CMakeCache.txt" ] && ! grep -q "^CMAKE_CXX_COMPILER:[A-Z]*=$cxx_path\$" "$build_dir/CMakeCache.txt"; then
  echo "[setup] $build_dir/ was configured with another compiler: reconfiguring it for $cxx"
  rm -rf "$build_dir"
fi
if [ ! -f "$build_dir/CMakeCache.txt" ]; then
  echo "[setup] configuring $build_dir/ ($cxx)"
  cmake -S . -B "$build_dir" -G Ninja -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_COMPILER="$cxx_path" "${cmake_extra[@]}" > /dev/null
fi
echo "[setup] building $build_dir/ with $jobs jobs"
start=$(date +%s)
cmake --build "$build_dir" -j "$jobs" 2>&1 | grep -vE '^\[[0-9]+/[0-9]+\] (Building|Linking)' || true
if [ "${PIPESTATUS[0]}" -ne 0 ]; then echo "error: setup.sh: build failed" >&2; exit 1; fi
echo "[setup] build done in $(( $(date +%s) - start )) s: $build_dir/bin/"
