#!/bin/sh
# What Richardson-Lucy with DAO/preDAO shows on simulated 63x-1.4 data (issue 3, section 6):
#  1. beads, bubbles and tubes: MS-SSIM against the ground truth after 1, 3 and 10 iterations; bead FWHM
#     beside the diffraction limits 0.61 lambda/NA and n lambda/NA^2;
#  2. tubes through a pupil aberration of 0.5 and 1 wave RMS, in a 6 um thick volume and in a 2 um thin
#     one: RL, RL+DAO, preDAO+RL and preDAO+RL+DAO, the estimated shifts against the true ones (PSF
#     centroids, aberrated minus ideal, defocus and centre view removed) and MS-SSIM, also after a rigid
#     registration onto the truth (an aberration's mean tilt and defocus move the whole image; no
#     correction can know the true position, see tests/rl_quality.c).
# To keep it affordable the optics are the 63x-1.4 preset over z = -3..3 um (31 planes) and -1..1 um
# (11 planes); the PSFs are generated once into OUT/cache*.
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
printf '{"preset":"63x-1.4","z_min_um":-1,"z_max_um":1,"z_step_um":0.2}\n' > "$O/optics_thin.json"
RESULTS="$O/results.jsonl"
: > "$RESULTS"

sim() { # name sample seed cache optics [extra...]
    name=$1 sample=$2 seed=$3 cache=$4 optics=$5
    shift 5
    [ -f "$O/$name/views.tif" ] || "$SLFM" sim --preset 63x-1.4 --config "$O/$optics" --sample "$sample" \
        --seed "$seed" --size "$SIZE" --photons 1000 --psf-cache "$cache" -o "$O/$name" "$@" >/dev/null
}
quality() { # label name psf [extra...]
    label=$1 name=$2 psf=$3
    shift 3
    echo "== $label" >&2
    "$Q" --psf "$psf" --views "$O/$name/views.tif" --gt "$O/$name/gt.tif" --iters "$ITERS" --at "1,3,$ITERS" \
        --label "$label" "$@" | tee -a "$RESULTS" >&2
}

# 100-nm beads (the paper's), sparse enough to be isolated for the FWHM fits
sim beads beads 1 "$O/cache" optics.json --density 8 --bead-radius 0.05
IDEAL=$(ls "$O"/cache/psf-*.tif)
sim bubbles bubbles 1 "$O/cache" optics.json
sim tubes tubes 1 "$O/cache" optics.json
quality beads beads "$IDEAL" --beads
quality bubbles bubbles "$IDEAL"
quality tubes tubes "$IDEAL"
sim tubes_thin tubes 3 "$O/cache_thin" optics_thin.json
IDEAL_THIN=$(ls "$O"/cache_thin/psf-*.tif)
for W in 0.5 1; do
    for T in "" _thin; do
        if [ -z "$T" ]; then opt=optics.json ideal=$IDEAL tag="6um"; else opt=optics_thin.json ideal=$IDEAL_THIN tag="2um"; fi
        sim "tubes${T}_ab$W" tubes 2 "$O/cache${T}_ab$W" "$opt" --aberration-rms "$W"
        TRUE=$(ls "$O"/cache${T}_ab$W/psf-*.tif)
        quality "tubes $tag ${W}w: RL" "tubes${T}_ab$W" "$ideal" --psf-true "$TRUE"
        quality "tubes $tag ${W}w: RL+DAO" "tubes${T}_ab$W" "$ideal" --psf-true "$TRUE" --dao
        quality "tubes $tag ${W}w: preDAO+RL" "tubes${T}_ab$W" "$ideal" --psf-true "$TRUE" --predao
        quality "tubes $tag ${W}w: preDAO+RL+DAO" "tubes${T}_ab$W" "$ideal" --psf-true "$TRUE" --predao --dao
    done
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
print("| run | MS-SSIM it 1 | it 3 | it %d | registered it 1 / 3 / %d | s (it %d) | shift corr. DAO | preDAO | FWHM lat / ax (um) |"
      % (its, its, its))
print("|---|---|---|---|---|---|---|---|---|")
for label, s in summ.items():
    p = per.get(label, {})
    ms = [p.get(i, {}).get("ms_ssim") for i in (1, 3, its)]
    rg = [p.get(i, {}).get("ms_ssim_registered") for i in (1, 3, its)]
    f = lambda v, fmt="%.4f": fmt % v if isinstance(v, (int, float)) else "-"
    fw = "-"
    if "fwhm_lateral_um" in s:
        fw = "%.3f / %.3f (limits %.3f / %.3f, %d beads)" % (s["fwhm_lateral_um"], s["fwhm_axial_um"],
              s["limit_lateral_um"], s["limit_axial_um"], s["beads"])
        if not s["beads"]:
            fw += " rejections: " + json.dumps(s.get("bead_rejections"))
    print("| %s | %s | %s | %s | %s | %s | %s | %s | %s |" % (label, f(ms[0]), f(ms[1]), f(ms[2]),
          " / ".join(f(v) for v in rg), f(s["seconds"], "%.1f"),
          f(s.get("dao_correlation"), "%.3f"), f(s.get("predao_correlation"), "%.3f"), fw))
EOF
