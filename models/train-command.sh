#!/bin/sh
# The exact command of the shipped 63x-1.4 SeReNet training run (run 4, 2026-12-13, session 4): a new run
# from run 2's model (step 2212, patch 16; its command is in serenet-63x-1.4.md) at patch 32 with a cosine
# learning rate. Run from the repository root with run 2's model at models/serenet-63x-1.4-run2.safetensors
# (git show 9a4ad93:models/serenet-63x-1.4.safetensors > models/serenet-63x-1.4-run2.safetensors).
exec nice -n 19 ./build/daemon/slfm train --preset 63x-1.4 --psf ~/.cache/slfm/psf-ce0e9f21853e6d31.tif \
    --simulate bubtub:8 --sim-size 277 --patch 32 --views-per-step 13 --steps 2400 --seed 2 \
    --init-model models/serenet-63x-1.4-run2.safetensors --schedule cosine --lr 1e-4 --lr-final 1e-5 \
    --checkpoint-every 50 --threads 2 --quiet -o models/serenet-63x-1.4.safetensors
