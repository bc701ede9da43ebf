#!/bin/bash
# Builds the safetensors libFuzzer target with clang (-fsanitize=fuzzer,address,undefined) and runs it
# for a bounded time on a scratch copy of the committed seed corpus. Exit 0: no crash; 77: no clang
# with libFuzzer here (skip); other: a crash (the reproducer is left in the work directory).
#   tools/fuzz_safetensors.sh [seconds] [work-dir]
set -uo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
secs="${1:-10}"
work="${2:-$(mktemp -d /tmp/slfm-fuzz-XXXXXX)}"
mkdir -p "$work/corpus"
if [ -n "${SLFM_SANITIZED:-}" ]; then
    echo "fuzz: already sanitized by its own build; skipping in the ASan suite" >&2
    exit 77
fi
cc="${CLANG:-clang}"
if ! command -v "$cc" >/dev/null; then
    echo "fuzz: no clang; skipping" >&2
    exit 77
fi
src=(recon/safetensors.c recon/serenet_io.c recon/serenet.c recon/conv3d.c
     recon/depth_decompose.c recon/resample.c recon/array_util.c recon/error.c recon/fileio.c recon/json_util.c
     recon/rng.c tests/fuzz/fuzz_safetensors.c)
# The convolution kernels (linked, never reached from the parser) are built with ASan alone: their dozens
# of unrolled register-tile instantiations take clang minutes under -fno-sanitize-recover=undefined.
kernels=(recon/conv3d_kernels.c recon/conv3d_bf16.c)
flags=(-std=gnu17 -O1 -g -D_GNU_SOURCE -fno-math-errno -ffp-contract=fast -fopenmp -I.)
if ! (cd "$root" &&
      for k in "${kernels[@]}"; do
          "$cc" "${flags[@]}" -fsanitize=fuzzer-no-link,address -c "$k" -o "$work/$(basename "$k" .c).o" || exit 1
      done &&
      "$cc" "${flags[@]}" -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined "${src[@]}" \
          "$work/conv3d_kernels.o" "$work/conv3d_bf16.o" -ljansson -lm -o "$work/fuzz_safetensors") 2>"$work/build.log"; then
    if grep -qiE 'fuzzer|omp|cannot find|not found' "$work/build.log"; then
        echo "fuzz: clang cannot build a libFuzzer target here; skipping" >&2
        tail -3 "$work/build.log" >&2
        exit 77
    fi
    cat "$work/build.log" >&2
    exit 1
fi
export OMP_NUM_THREADS=1
cd "$work" && ./fuzz_safetensors -max_total_time="$secs" -max_len=460000 -timeout=10 -rss_limit_mb=2048 \
    -print_final_stats=1 corpus "$root/tests/fuzz/safetensors_seeds" 2>&1 | tail -15
rc=${PIPESTATUS[0]}
echo "fuzz: exit $rc (work dir $work)"
exit $rc
