#!/usr/bin/env bash
# The policy on a CUDA GPU: builds nti-policy with Candle's `cuda` feature from
# PyPI's CUDA wheels (scripts/cuda_env.sh), checks that the GPU trains and acts like
# the CPU (crates/nti-policy/tests/cuda.rs), and times the paper preset there:
# inference per control step (batch 1, act + ensemble) and one training step, in ms.
#
#   scripts/gpu_check.sh [--device cuda:N] [--steps N] [--paper-batch N]
#                        [--build-only] [--prebuilt DIR] [--no-test] [--small]
#
# --build-only   build (release), put the two binaries, gzipped, in target/gpu-check/
#                (about 28 MB), then stop: for a GPU machine that has no network or no
#                Rust (build here, carry target/gpu-check/ there, run with --prebuilt
#                target/gpu-check).
# --prebuilt DIR run the binaries in DIR (policy_bench, cuda_test, or the same .gz)
#                without building;
#                the CUDA 13 libraries (cudart, cuBLAS, cuRAND, nvrtc) must then be on
#                the machine: this script looks in $NTI_CUDA_LIBS, the venv, and the
#                site-packages of the machine's python3 (PyTorch's cu13 wheels).
# --no-test      skip the GPU-against-CPU test.
# --small        time the small preset too.
#
# Needs: the NVIDIA driver (libcuda.so.1; R580 / CUDA 13.0 or newer for the 13.0 PTX
# built by default), and for building cargo, python3 and a C compiler (the wheels come
# from PyPI once). The last line printed is the JSON of policy_bench.
set -euo pipefail
cd "$(dirname "$0")/.."

device=cuda:0
steps=5
batch=2
build=1
run=1
test=1
only=(--only paper)
prebuilt=
while [ $# -gt 0 ]; do
  case "$1" in
  --device) device=$2; shift 2 ;;
  --steps) steps=$2; shift 2 ;;
  --paper-batch) batch=$2; shift 2 ;;
  --build-only) run=0; shift ;;
  --prebuilt) prebuilt=$2; build=0; shift 2 ;;
  --no-test) test=0; shift ;;
  --small) only=(); shift ;;
  -h | --help) sed -n '2,23p' "$0"; exit 0 ;;
  *) echo "gpu_check: unknown argument $1 (see --help)" >&2; exit 2 ;;
  esac
done

out=target/gpu-check
if [ "$build" = 1 ]; then
  # shellcheck source=scripts/cuda_env.sh
  . scripts/cuda_env.sh
  target="${CARGO_TARGET_DIR:-target}"
  echo "== build (release, --features cuda)"
  cargo build --release -p nti-policy --features cuda --example policy_bench
  # The test binary's path, from cargo's JSON messages.
  test_bin=$(cargo test --release -p nti-policy --features cuda --test cuda --no-run \
    --message-format=json 2>/dev/null |
    sed -n 's/.*"executable":"\([^"]*\)".*/\1/p' | tail -n 1)
  if [ -z "$test_bin" ]; then
    echo "gpu_check: the cuda test did not build" >&2
    exit 1
  fi
  # Without debug info and gzipped (about 14 MB each, from 57 MB: most of a binary is
  # Candle's kernels, PTX and the quantised kernels' machine code), to travel.
  rm -rf "$out"
  mkdir -p "$out"
  for pair in "$target/release/examples/policy_bench:policy_bench" "$test_bin:cuda_test"; do
    strip --strip-debug -o "$out/${pair##*:}" "${pair%:*}"
    gzip -9 "$out/${pair##*:}"
  done
  echo "binaries in $out/ ($(du -sh "$out" | cut -f1)); built with $(nvcc --version | sed -n 4p), CUDA_COMPUTE_CAP=$CUDA_COMPUTE_CAP"
  prebuilt=$out
fi
if [ "$run" = 1 ]; then
  # The binaries, unpacked where they will run.
  bin=$(mktemp -d)
  for b in policy_bench cuda_test; do
    if [ -e "$prebuilt/$b.gz" ]; then
      gzip -dc "$prebuilt/$b.gz" >"$bin/$b"
    else
      cp "$prebuilt/$b" "$bin/$b"
    fi
    chmod +x "$bin/$b"
  done
  prebuilt=$bin
fi
if [ "$build" = 0 ]; then
  # The CUDA 13 libraries the binaries were linked against, wherever they are here.
  libs="${NTI_CUDA_LIBS:-}"
  for py in "${NTI_CUDA_VENV:-/work/venv-cuda}/bin/python" python3; do
    [ -n "$libs" ] && break
    site=$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])' 2>/dev/null) || continue
    if [ -e "$site/nvidia/cu13/lib/libcublas.so.13" ]; then
      libs="$site/nvidia/cu13/lib"
    elif [ -e "$site/nvidia/cublas/lib/libcublas.so.13" ]; then
      libs=$(printf '%s:' "$site"/nvidia/*/lib)
    fi
  done
  [ -n "$libs" ] && export LD_LIBRARY_PATH="$libs${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
fi
[ "$run" = 1 ] || exit 0

echo "== GPU"
nvidia-smi --query-gpu=name,driver_version,compute_cap,memory.total --format=csv,noheader ||
  echo "(nvidia-smi did not answer)"
missing=$(ldd "$prebuilt/policy_bench" | grep 'not found' || true)
if [ -n "$missing" ]; then
  echo "gpu_check: libraries not found (set NTI_CUDA_LIBS to the CUDA 13 libraries' folder):" >&2
  echo "$missing" >&2
  exit 1
fi

if [ "$test" = 1 ]; then
  echo "== the GPU against the CPU (tests/cuda.rs)"
  NTI_CUDA_DEVICE=$device "$prebuilt/cuda_test" --nocapture --test-threads 1
fi

echo "== policy_bench on $device (steps $steps, paper batch $batch)"
"$prebuilt/policy_bench" --device "$device" --steps "$steps" --paper-batch "$batch" "${only[@]}"
"$prebuilt/policy_bench" --device "$device" --steps "$steps" --paper-batch "$batch" "${only[@]}" --json
