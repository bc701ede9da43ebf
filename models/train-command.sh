#!/bin/sh
# The exact command of the shipped 63x-1.4 SeReNet training run (run 8, 2026-12-14, session 9): a new run
# from run 7's model (run 2's 2212 steps at patch 16, run 4's 2400 at patch 32, run 5's 3600 at patch 32,
# run 6's 2400 and run 7's 2500 at patch 48; their commands are in serenet-63x-1.4.md) with run 7's low-peak
# cosine cycle (3e-5 -> 2e-6), new data (12 bubtub volumes, seed 6) whose objects also lie up to 4 um beyond
# the depth range's ends (--sim-depth-overhang), and patch 48. Run from the repository root with run 7's
# model at models/serenet-63x-1.4-run7.safetensors
# (git show 8bd154a:models/serenet-63x-1.4.safetensors > models/serenet-63x-1.4-run7.safetensors).
# Run 8 used estimated FFT plans (the training default, docs/training.md): a rerun with the same thread
# count reproduces it bit for bit.
exec ./build/daemon/slfm train --preset 63x-1.4 --psf ~/.cache/slfm/psf-ce0e9f21853e6d31.tif \
    --simulate bubtub:12 --sim-size 277 --sim-depth-overhang 4 --patch 48 --views-per-step 13 --steps 2200 \
    --seed 6 --init-model models/serenet-63x-1.4-run7.safetensors --schedule cosine --lr 3e-5 --lr-final 2e-6 \
    --checkpoint-every 50 --threads 2 --quiet -o models/serenet-63x-1.4.safetensors
