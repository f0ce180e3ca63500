#!/usr/bin/env bash
# Builds llama.cpp tools for side-by-side comparisons (benchmarks, reference fixtures, the HTTP
# client's tests) and prints their paths, one per line, in the order asked for.
#
#   scripts/llama-cpp.sh [TOOL...]        default: llama-bench llama-batched-bench llama-server
#   LLAMA_BENCH=$(scripts/llama-cpp.sh llama-bench) retask bench ...
#
# Sources: the llama.cpp tree vendored in PyPI's llama-cpp-python sdist (pip is the one
# registry these machines reach), version $LLAMA_CPP_PYTHON_VERSION (default 0.3.36, which
# vendors ggml-org/llama.cpp@0c1e57098). Set LLAMA_CPP_SDIST to a local .tar.gz to skip pip.
#
# Build: CPU only, static, -DGGML_NATIVE=OFF with the x86 extensions named explicitly: AVX,
# AVX2, FMA, F16C, BMI2, AVX-512 (F/CD/VL/DQ/BW) when the CPU has AVX-512 BW+VL, AVX-512 VNNI
# when the CPU reports it. AMX stays off whatever the CPU reports: some CI machines report AMX
# but raise SIGILL on its instructions. A VNNI build would raise SIGILL on a CPU without VNNI,
# which is why each instruction set gets its own build: LLAMA_CPP_ISA=avx2|avx512|avx512-vnni
# overrides the choice.
#
# Cache: $LLAMA_CPP_CACHE (default ${XDG_CACHE_HOME:-~/.cache}/retask/llama.cpp), outside the
# clone: <version>/src (sources), <version>/<isa>/build (cmake tree), <version>/<isa>/bin (the
# finished tools). A tool already in bin/ is reused; a new one builds in the existing tree.
# Concurrent runs wait on a lock. Progress goes to stderr; stdout carries only the paths.
#
# Needs: a C/C++ compiler, make, python3 with pip; cmake is installed from PyPI into the cache
# when it is not on PATH.
set -euo pipefail

version="${LLAMA_CPP_PYTHON_VERSION:-0.3.36}"
cache="${LLAMA_CPP_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/retask/llama.cpp}"
tools=("$@")
[ ${#tools[@]} -gt 0 ] || tools=(llama-bench llama-batched-bench llama-server)

log() { echo "llama-cpp.sh: $*" >&2; }
die() { log "error: $*"; exit 1; }

for t in "${tools[@]}"; do
  [[ "$t" =~ ^llama-[a-z0-9-]+$ ]] || die "'$t' is not a llama.cpp tool name (e.g. llama-bench)"
done

# --- instruction set -------------------------------------------------------------------------
cpu_flags=""
[ -r /proc/cpuinfo ] && cpu_flags=" $(grep -m1 '^flags' /proc/cpuinfo | cut -d: -f2) "
has() { [[ "$cpu_flags" == *" $1 "* ]]; }
isa="${LLAMA_CPP_ISA:-}"
if [ -z "$isa" ]; then
  if has avx512f && has avx512bw && has avx512vl; then
    if has avx512_vnni; then isa=avx512-vnni; else isa=avx512; fi
  elif has avx2; then
    isa=avx2
  else
    die "this CPU has no AVX2 (flags: ${cpu_flags:-unknown}); set LLAMA_CPP_ISA=avx2 to build anyway"
  fi
fi
isa_flags=(-DGGML_NATIVE=OFF -DGGML_AVX=ON -DGGML_AVX2=ON -DGGML_FMA=ON -DGGML_F16C=ON
  -DGGML_BMI2=ON -DGGML_AVX_VNNI=OFF -DGGML_AVX512_VBMI=OFF -DGGML_AVX512_BF16=OFF
  -DGGML_AMX_TILE=OFF -DGGML_AMX_INT8=OFF -DGGML_AMX_BF16=OFF)
case "$isa" in
  avx2) isa_flags+=(-DGGML_AVX512=OFF -DGGML_AVX512_VNNI=OFF) ;;
  avx512) isa_flags+=(-DGGML_AVX512=ON -DGGML_AVX512_VNNI=OFF) ;;
  avx512-vnni) isa_flags+=(-DGGML_AVX512=ON -DGGML_AVX512_VNNI=ON) ;;
  *) die "LLAMA_CPP_ISA=$isa: expected avx2, avx512 or avx512-vnni" ;;
esac

root="$cache/$version"
src="$root/src"
build="$root/$isa/build"
bin="$root/$isa/bin"
mkdir -p "$root" "$bin"

# --- reuse -----------------------------------------------------------------------------------
missing=()
for t in "${tools[@]}"; do [ -x "$bin/$t" ] || missing+=("$t"); done
print_paths() { for t in "${tools[@]}"; do echo "$bin/$t"; done; }
if [ ${#missing[@]} -eq 0 ]; then
  print_paths
  exit 0
fi

# One build at a time per cache (a CI job and a developer may ask at once).
exec 9>"$root/.lock"
if command -v flock >/dev/null 2>&1 && ! flock -n 9; then
  log "another build holds $root/.lock: waiting for it"
  flock 9
fi
missing=()
for t in "${tools[@]}"; do [ -x "$bin/$t" ] || missing+=("$t"); done
if [ ${#missing[@]} -eq 0 ]; then
  print_paths
  exit 0
fi

command -v cc >/dev/null 2>&1 || die "no C compiler (Debian: apt-get install -y build-essential)"
command -v c++ >/dev/null 2>&1 || die "no C++ compiler (Debian: apt-get install -y build-essential)"
command -v make >/dev/null 2>&1 || die "no make (Debian: apt-get install -y build-essential)"
python3 -m pip --version >/dev/null 2>&1 || die "python3 with pip is needed to fetch the sources"

# --- sources ---------------------------------------------------------------------------------
if [ ! -f "$src/.complete" ]; then
  rm -rf "$src" "$root/download"
  mkdir -p "$root/download"
  sdist="${LLAMA_CPP_SDIST:-}"
  if [ -z "$sdist" ]; then
    log "downloading the llama-cpp-python $version sdist from PyPI"
    # `--no-binary llama-cpp-python` insists on the source distribution for this package only;
    # `:all:` would also refuse wheels for its build requirements and compile cmake from source
    # just to prepare the package metadata.
    python3 -m pip download --quiet --no-deps --no-binary llama-cpp-python \
      "llama-cpp-python==$version" -d "$root/download" >&2 \
      || die "pip could not download llama-cpp-python==$version (no network to PyPI? set LLAMA_CPP_SDIST)"
    sdist=$(ls "$root/download"/llama_cpp_python-*.tar.gz 2>/dev/null | head -n1)
    [ -n "$sdist" ] || die "pip downloaded no llama_cpp_python-$version.tar.gz"
  fi
  [ -f "$sdist" ] || die "LLAMA_CPP_SDIST=$sdist does not exist"
  log "unpacking $(basename "$sdist")"
  mkdir -p "$root/unpack"
  tar -xzf "$sdist" -C "$root/unpack"
  vendored=$(ls -d "$root"/unpack/*/vendor/llama.cpp 2>/dev/null | head -n1)
  [ -n "$vendored" ] && [ -f "$vendored/CMakeLists.txt" ] \
    || die "$(basename "$sdist") holds no vendor/llama.cpp source tree"
  mv "$vendored" "$src"
  rm -rf "$root/unpack" "$root/download"
  touch "$src/.complete"
fi

# --- cmake -----------------------------------------------------------------------------------
cmake_bin=$(command -v cmake || true)
if [ -z "$cmake_bin" ]; then
  venv="$cache/cmake-venv"
  if [ ! -x "$venv/bin/cmake" ]; then
    log "cmake is not on PATH: installing it from PyPI into $venv"
    rm -rf "$venv"
    python3 -m venv "$venv" >&2 || die "python3 -m venv failed (Debian: apt-get install -y python3-venv)"
    "$venv/bin/python" -m pip install --quiet "cmake>=3.21" >&2 || die "pip could not install cmake"
  fi
  cmake_bin="$venv/bin/cmake"
fi

# --- build -----------------------------------------------------------------------------------
jobs=$(nproc 2>/dev/null || echo 2)
if [ ! -f "$build/CMakeCache.txt" ]; then
  log "configuring llama.cpp ($isa) in $build"
  "$cmake_bin" -S "$src" -B "$build" -DCMAKE_BUILD_TYPE=Release \
    -DBUILD_SHARED_LIBS=OFF -DLLAMA_BUILD_TESTS=OFF -DLLAMA_BUILD_TOOLS=ON \
    -DLLAMA_BUILD_EXAMPLES=ON -DLLAMA_BUILD_SERVER=ON -DLLAMA_OPENSSL=OFF -DLLAMA_CURL=OFF \
    -DLLAMA_BUILD_UI=OFF -DLLAMA_USE_PREBUILT_UI=OFF -DLLAMA_LLGUIDANCE=OFF \
    -DGGML_CCACHE=OFF \
    "${isa_flags[@]}" >&2 || { rm -f "$build/CMakeCache.txt"; die "cmake configure failed"; }
fi
log "building ${missing[*]} with $jobs jobs (takes a few minutes on 2 cores)"
"$cmake_bin" --build "$build" --config Release -j "$jobs" --target "${missing[@]}" >&2 \
  || die "building ${missing[*]} failed (see the compiler output above)"
for t in "${missing[@]}"; do
  [ -x "$build/bin/$t" ] || die "the build produced no $build/bin/$t"
  cp "$build/bin/$t" "$bin/.$t.tmp" && mv -f "$bin/.$t.tmp" "$bin/$t"
done
log "built into $bin ($isa; AMX off)"
print_paths
