#!/bin/sh
# The exact command of the shipped 63x-1.4 SeReNet training run (run 6, 2026-12-13, session 7): a new run
# from run 5's model (run 2's 2212 steps at patch 16, run 4's 2400 at patch 32, run 5's 3600 at patch 32;
# their commands are in serenet-63x-1.4.md) with a third cosine learning-rate cycle, new data (12 bubtub
# volumes, seed 4) and patch 48. Run from the repository root with run 5's model at
# models/serenet-63x-1.4-run5.safetensors
# (git show 625a139:models/serenet-63x-1.4.safetensors > models/serenet-63x-1.4-run5.safetensors).
# Run 6 ran with measured FFT plans (SLFM_FFT_REPRODUCIBLE=0 reproduces that setting; the default is now
# estimated plans, docs/training.md), so a rerun matches it only to that level.
exec ./build/daemon/slfm train --preset 63x-1.4 --psf ~/.cache/slfm/psf-ce0e9f21853e6d31.tif \
    --simulate bubtub:12 --sim-size 277 --patch 48 --views-per-step 13 --steps 2400 --seed 4 \
    --init-model models/serenet-63x-1.4-run5.safetensors --schedule cosine --lr 5e-5 --lr-final 3e-6 \
    --checkpoint-every 50 --threads 2 --quiet -o models/serenet-63x-1.4.safetensors
