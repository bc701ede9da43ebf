#!/bin/bash
# Builds the libFuzzer targets with clang (-fsanitize=fuzzer,address,undefined) and runs each on its
# committed corpus for SLFM_FUZZ_SECONDS (default 15) seconds. Any crash, leak or sanitizer report
# fails the test; the reproducer is left in the work directory.
#   usage: run_fuzz.sh SOURCE_ROOT WORK_DIR [target ...]
# Exit 77 (skip) when clang or its fuzzer runtime is missing, or under SLFM_SANITIZED (the ASan CI pass:
# the fuzz build is sanitized already).
set -uo pipefail
src=$1
work=$2
shift 2
targets=${*:-"router json tiff_upload config"}
seconds=${SLFM_FUZZ_SECONDS:-15}
if [ -n "${SLFM_SANITIZED:-}" ]; then
    echo "SKIP: the fuzzers run in the main suite (they are sanitized builds themselves)"
    exit 77
fi
if ! command -v clang >/dev/null; then
    echo "SKIP: clang is not installed (tools/apt-packages.txt lists clang and libclang-rt-14-dev)"
    exit 77
fi
mkdir -p "$work"
cflags=(-std=c17 -D_GNU_SOURCE -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
        -I"$src" $(pkg-config --cflags jansson))
libs=($(pkg-config --libs jansson) -lm -lpthread)
common=("$src/daemon/api.c" "$src/recon/error.c")
declare -A sources=(
    [router]="$src/daemon/http_routes.c $src/daemon/http_security.c $src/recon/fileio.c"
    [json]="$src/daemon/http_json.c $src/daemon/api_mock.c $src/daemon/modes.c $src/daemon/event_bus.c $src/daemon/volume_store.c $src/daemon/http_metrics.c $src/daemon/http_buf.c $src/recon/fileio.c
            $src/daemon/histogram.c $src/recon/optics.c $src/recon/json_util.c $src/recon/rng.c"
    [tiff_upload]="$src/daemon/http_upload.c $src/daemon/http_json.c"
    [config]="$src/daemon/config.c $src/daemon/log.c $src/daemon/scan_sync.c $src/drivers/pixel_format.c
              $src/recon/lenslet_grid.c $src/recon/fileio.c $src/recon/json_util.c $src/recon/optics.c"
)
status=0
for t in $targets; do
    exe="$work/fuzz_$t"
    # shellcheck disable=SC2086
    if ! clang "${cflags[@]}" -o "$exe" "$src/tests/fuzz/fuzz_$t.c" ${sources[$t]} "${common[@]}" "${libs[@]}" \
            2>"$work/build_$t.log"; then
        if grep -q "libclang_rt.fuzzer\|cannot find -l.*fuzzer\|fsanitize=fuzzer" "$work/build_$t.log"; then
            echo "SKIP: clang's libFuzzer runtime is missing (libclang-rt-14-dev)"
            exit 77
        fi
        cat "$work/build_$t.log"
        exit 1
    fi
    # New inputs go to a scratch directory; the committed corpus is read only.
    mkdir -p "$work/new_$t"
    echo "fuzz_$t: ${seconds}s on $(ls "$src/tests/fuzz/corpus/$t" | wc -l) corpus files"
    (cd "$work" && ASAN_OPTIONS=detect_leaks=1:allocator_may_return_null=1 \
        "$exe" -max_total_time="$seconds" -max_len=65536 -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 \
        "$work/new_$t" "$src/tests/fuzz/corpus/$t" >"$work/run_$t.log" 2>&1)
    rc=$?
    grep -E "^(stat::number_of_executed_units|stat::peak_rss_mb|#[0-9]+ *DONE)" "$work/run_$t.log"
    if [ $rc -ne 0 ]; then
        echo "fuzz_$t FAILED (exit $rc):"
        tail -60 "$work/run_$t.log"
        status=1
    fi
done
exit $status
