#!/bin/sh
# The exact command of the shipped 63x-1.4 SeReNet training run (run 5, 2026-12-13, session 5): a new run
# from run 4's model (run 2's 2212 steps at patch 16, then 2400 at patch 32; its command is in
# serenet-63x-1.4.md) with a new cosine learning-rate cycle, new data (12 bubtub volumes, seed 3). Run from
# the repository root with run 4's model at models/serenet-63x-1.4-run4.safetensors
# (git show 2b7eb22:models/serenet-63x-1.4.safetensors > models/serenet-63x-1.4-run4.safetensors).
# It ran at nice 5 for its first 19 minutes, then nice 0 (the worker thread at nice 19 until then: see the card).
exec ./build/daemon/slfm train --preset 63x-1.4 --psf ~/.cache/slfm/psf-ce0e9f21853e6d31.tif \
    --simulate bubtub:12 --sim-size 277 --patch 32 --views-per-step 13 --steps 3600 --seed 3 \
    --init-model models/serenet-63x-1.4-run4.safetensors --schedule cosine --lr 7e-5 --lr-final 5e-6 \
    --checkpoint-every 50 --threads 2 --quiet -o models/serenet-63x-1.4.safetensors
