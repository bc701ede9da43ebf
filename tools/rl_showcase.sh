#!/bin/sh
# What Richardson-Lucy with DAO/preDAO shows on simulated 63x-1.4 data (issue 3, section 6):
#  1. beads, bubbles and tubes: MS-SSIM against the ground truth after 1, 3 and 10 iterations; bead FWHM
#     beside the diffraction limits 0.61 lambda/NA and n lambda/NA^2;
#  2. tubes through a pupil aberration of 0.5 and 1 wave RMS: RL, RL+DAO, preDAO+RL and preDAO+RL+DAO,
#     the estimated shifts against the true ones (PSF centroids, aberrated minus ideal, defocus removed)
#     and MS-SSIM.
# To keep it affordable the optics are the 63x-1.4 preset over z = -3..3 um (31 planes; the PSFs are
# generated once into OUT/cache*).
#
# usage: tools/rl_showcase.sh BUILD_DIR OUT_DIR [SIZE (views' side, default 33)] [ITERS (default 10)]
set -eu
B=$1
O=$2
SIZE=${3:-33}
ITERS=${4:-10}
SLFM="$B/daemon/slfm"
Q="$B/tests/rl_quality"
mkdir -p "$O"
printf '{"preset":"63x-1.4","z_min_um":-3,"z_max_um":3,"z_step_um":0.2}\n' > "$O/optics.json"
RESULTS="$O/results.jsonl"
: > "$RESULTS"

sim() { # name sample seed cache [extra...]
    name=$1 sample=$2 seed=$3 cache=$4
    shift 4
    [ -f "$O/$name/views.tif" ] || "$SLFM" sim --preset 63x-1.4 --config "$O/optics.json" --sample "$sample" \
        --seed "$seed" --size "$SIZE" --photons 1000 --psf-cache "$cache" -o "$O/$name" "$@" >/dev/null
}
quality() { # label name psf [extra...]
    label=$1 name=$2 psf=$3
    shift 3
    echo "== $label" >&2
    "$Q" --psf "$psf" --views "$O/$name/views.tif" --gt "$O/$name/gt.tif" --iters "$ITERS" --at "1,3,$ITERS" \
        --label "$label" "$@" | tee -a "$RESULTS" >&2
}

sim beads beads 1 "$O/cache" --density 30
IDEAL=$(ls "$O"/cache/psf-*.tif)
sim bubbles bubbles 1 "$O/cache"
sim tubes tubes 1 "$O/cache"
quality beads beads "$IDEAL" --beads
quality bubbles bubbles "$IDEAL"
quality tubes tubes "$IDEAL"
for W in 0.5 1; do
    sim "tubes_ab$W" tubes 2 "$O/cache_ab$W" --aberration-rms "$W"
    TRUE=$(ls "$O"/cache_ab$W/psf-*.tif)
    quality "tubes ${W}w: RL" "tubes_ab$W" "$IDEAL" --psf-true "$TRUE"
    quality "tubes ${W}w: RL+DAO" "tubes_ab$W" "$IDEAL" --psf-true "$TRUE" --dao
    quality "tubes ${W}w: preDAO+RL" "tubes_ab$W" "$IDEAL" --psf-true "$TRUE" --predao
    quality "tubes ${W}w: preDAO+RL+DAO" "tubes_ab$W" "$IDEAL" --psf-true "$TRUE" --predao --dao
done

/usr/bin/python3 - "$RESULTS" "$ITERS" <<'EOF'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
its = int(sys.argv[2])
per = {}
for r in rows:
    if "iteration" in r:
        per.setdefault(r["label"], {})[r["iteration"]] = r
summ = {r["label"]: r for r in rows if "iteration" not in r}
print("| run | MS-SSIM it 1 | it 3 | it %d | s (it %d) | shift corr. DAO | preDAO | FWHM lat / ax (um) |" % (its, its))
print("|---|---|---|---|---|---|---|---|")
for label, s in summ.items():
    p = per.get(label, {})
    ms = [p.get(i, {}).get("ms_ssim") for i in (1, 3, its)]
    f = lambda v, fmt="%.4f": fmt % v if isinstance(v, (int, float)) else "-"
    fw = "-"
    if "fwhm_lateral_um" in s:
        fw = "%.3f / %.3f (limits %.3f / %.3f, %d beads)" % (s["fwhm_lateral_um"], s["fwhm_axial_um"],
              s["limit_lateral_um"], s["limit_axial_um"], s["beads"])
    print("| %s | %s | %s | %s | %s | %s | %s | %s |" % (label, f(ms[0]), f(ms[1]), f(ms[2]), f(s["seconds"], "%.1f"),
          f(s.get("dao_correlation"), "%.3f"), f(s.get("predao_correlation"), "%.3f"), fw))
EOF
