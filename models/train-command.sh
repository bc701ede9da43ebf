#!/bin/sh
# The exact command of the shipped 63x-1.4 SeReNet training run (run 2, started 2026-12-13, zero-bias
# initialisation; see serenet-63x-1.4.md).
exec nice -n 19 ./build/daemon/slfm train --preset 63x-1.4 --simulate bubtub:8 --sim-size 277 --patch 16 \
    --views-per-step 13 --steps 20000 --seed 1 --lr 1e-4 --checkpoint-every 100 --threads 2 --quiet \
    -o models/serenet-63x-1.4.safetensors
