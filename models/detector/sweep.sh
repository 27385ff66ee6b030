#!/usr/bin/env bash
# The runs of models/detector/sweep_train_extra.csv, in their order (tests/detect/sweep.py; one
# process at a time). Stage 1: neuron x linear_dw at T = 16 with the shipped 99.9th percentile;
# stage 2: the percentile on the best of stage 1; stage 3: v_init, readout_from and T on the best
# (memory neurons, on_off, the shipped 99.9th-percentile thresholds).
set -euo pipefail
cd "${ROOT:-$(dirname "$0")/../..}"  # ROOT: when run from a copy (bash reads a script as it runs)
BIN=${BIN:-target/release/spiketrack}
CSV=${CSV:-models/detector/sweep_train_extra.csv}
PY=${PY:-python3}
stage=${1:-1}
sw() { nice -n 10 "$PY" tests/detect/sweep.py --bin "$BIN" --csv "$CSV" --keep target/detsweep_cal "$@"; }
case $stage in
1) sw --run ann \
      --run "T=16 neuron=memory linear_dw=composed" --run "T=16 neuron=if linear_dw=composed" \
      --run "T=16 neuron=memory linear_dw=on_off" --run "T=16 neuron=if linear_dw=on_off" \
      --run "T=16 neuron=memory linear_dw=current" --run "T=16 neuron=if linear_dw=current" ;;
2) sw --run "T=16 neuron=memory linear_dw=on_off pct=99.9 recal=1" --run "T=16 neuron=memory linear_dw=on_off pct=99" --run "T=16 neuron=memory linear_dw=on_off pct=99.99" \
      --run "T=16 neuron=memory linear_dw=on_off pct=100" ;;
3) sw --run "T=16 neuron=memory linear_dw=on_off v_init=0" --run "T=16 neuron=memory linear_dw=on_off readout_from=4" \
      --run "T=8 neuron=memory linear_dw=on_off" --run "T=32 neuron=memory linear_dw=on_off" ;;
# diagnostic (not a setting): the detection threshold lowered to 0.5, SNN at the chosen setting and ANN
4) sw --run "ann score=0.5" --run "T=32 neuron=memory linear_dw=on_off score=0.5" ;;
esac
