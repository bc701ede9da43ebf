#!/bin/sh
# The exact command of the shipped 63x-1.4 SeReNet training run (run 9, 2026-12-14, session 10): a new run
# from run 8's model (run 2's 2212 steps at patch 16, run 4's 2400 at patch 32, run 5's 3600 at patch 32,
# run 6's 2400, run 7's 2500 and run 8's 2200 at patch 48; their commands are in serenet-63x-1.4.md) with
# the low-peak cosine cycle of runs 7-8 (3e-5 -> 2e-6) over 900 steps, new data (12 bubtub volumes, seed 7)
# whose objects also lie up to 4 um beyond the depth range's ends, and patch 48. Run from the repository
# root with run 8's model at models/serenet-63x-1.4-run8.safetensors
# (git show ba3e36d:models/serenet-63x-1.4.safetensors > models/serenet-63x-1.4-run8.safetensors) and the
# 49-view PSF of `slfm psf --preset 63x-1.4 -o psf.tif`.
# Run 9 used estimated FFT plans (the training default, docs/training.md): a rerun with the same thread
# count reproduces it bit for bit.
exec ./build/daemon/slfm train --preset 63x-1.4 --psf psf.tif \
    --simulate bubtub:12 --sim-size 277 --sim-depth-overhang 4 --patch 48 --views-per-step 13 --steps 900 \
    --seed 7 --init-model models/serenet-63x-1.4-run8.safetensors --schedule cosine --lr 3e-5 --lr-final 2e-6 \
    --checkpoint-every 50 --threads 2 --quiet -o models/serenet-63x-1.4.safetensors
