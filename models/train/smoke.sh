#!/usr/bin/env bash
# CI smoke of the model pipeline: every training stage and the export on a few frames and steps, the
# exports (train.py's and compose_ban.py's) loaded and run by the Rust tracker, and the shipped model's parity fixture regenerated and
# compared with the committed one. PY: a python with models/requirements.txt (.ci/run makes target/venv-train).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-$([ -x target/venv-train/bin/python ] && echo target/venv-train/bin/python || echo python3)}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$PY" models/train/train.py all --smoke --work "$work" -o "$work/model" | tail -4
cargo build --release -q -p spiketrack-cli
seq=${SPIKETRACK_DATA:-../shared/data}/sequences/OTB_Man
# the exports track on the time-stepped clock at T = 2 (the line count is what is checked here)
target/release/spiketrack track "$seq" --model "$work/model.safetensors" --timesteps 2 --output "$work/boxes.txt" | tail -1
test "$(wc -l < "$work/boxes.txt")" -eq "$(wc -l < "$seq/groundtruth_rect.txt")"
# the PyTorch NanoTrack head against NanoTrack's ONNX export, then the shipped architecture: the distilled student under NanoTrack v2's head, QCFS calibrated and fine-tuned
"$PY" models/reference/nanotrack_ban.py "${SPIKETRACK_WEIGHTS:-../shared/weights}/nanotrack"
"$PY" models/train/compose_ban.py --work "$work" --levels 16 --steps 2 --batch 2 -o "$work/ban" | tail -1
target/release/spiketrack track "$seq" --model "$work/ban.safetensors" --timesteps 2 --output "$work/ban_boxes.txt" | tail -1
test "$(wc -l < "$work/ban_boxes.txt")" -eq "$(wc -l < "$seq/groundtruth_rect.txt")"
# ON/OFF pairs added to the composed model and fine-tuned (on_off.py), then taken to 8 levels; the
# anchor-RPN experiment (distil_rpn.py)
"$PY" models/train/on_off.py --work "$work" --base "$work/ban" --steps 2 --batch 2 --calibrate 1 -o "$work/on_off" | tail -1
"$PY" models/train/on_off.py --work "$work" --base "$work/on_off" --levels 8 --steps 2 --batch 2 -o "$work/on_off8" | tail -1
"$PY" models/train/distil_rpn.py --work "$work" --steps 2 --qcfs-steps 1 --batch 2 --calibrate 1 -o "$work/kd_rpn" | tail -1
# hybrid conversion: the time-stepped SNN trained through its steps (memory neurons, no fusion)
"$PY" models/train/hybrid.py --work "$work/hybrid" --base models/default --timesteps 2 --steps 2 --batch 2 --search 191 \
  --frames 6 --eval-batches 1 --memory --no-fusion -o "$work/hybrid_model" | tail -1
# the head alone trained through the steps (--part head) towards the base's own QCFS ANN (--target
# ann): the backbone, the template side and the calibration stay the base's, tensor for tensor
"$PY" models/train/hybrid.py --work "$work/hybrid" --base models/default --timesteps 2 --steps 2 --batch 2 --search 191 \
  --frames 6 --eval-batches 1 --memory --no-fusion --part head --target ann --reg-weight 25 --name head \
  -o "$work/hybrid_head" | tail -1
"$PY" - models/default.safetensors "$work/hybrid_head.safetensors" <<'PYEOF'
import sys
from safetensors.numpy import load_file
a, b = (load_file(p) for p in sys.argv[1:])
assert set(a) == set(b), set(a) ^ set(b)
fixed = [k for k in a if k.startswith('backbone.') or 'kernel' in k or k.startswith('snn.bias.')
         or (k.startswith('snn.threshold.') and not k.startswith('snn.threshold.ban_head.'))]
assert all((a[k] == b[k]).all() for k in fixed), [k for k in fixed if not (a[k] == b[k]).all()]
moved = [k for k in a if k.startswith('ban_head.') and not (a[k] == b[k]).all()]
assert moved, 'the head did not learn'
print(f'smoke: hybrid --part head kept {len(fixed)} tensors and moved {len(moved)} of the head')
PYEOF
# bias calibration of the time-stepped schedule (calibrate.py), on the hybrid smoke's validation cache
"$PY" models/train/calibrate.py --work "$work/hybrid" --base models/default --timesteps 2 --pairs 2 --val-batches 1 \
  --frames 20 -o "$work/calibrated" | tail -1
# the gain calibration (--kind gain): per-channel gains from the grid, then biases; the export runs in the engine below
"$PY" models/train/calibrate.py --work "$work/hybrid" --base models/default --timesteps 2 --pairs 2 --val-batches 1 \
  --frames 20 --kind gain --gains 0.5,1,2 --rounds 1 -o "$work/gain" | tail -1
"$PY" - "$work/gain.safetensors" <<'PYEOF'
import sys
from safetensors.numpy import load_file
t = load_file(sys.argv[1])
g = [t[k] for k in t if k.startswith('snn.gain.')]
assert len(g) == 52 and all(((v > 0) & (v < 2.01)).all() for v in g), len(g)
assert any((v != 1).any() for v in g), 'no gain moved'
print(f'smoke: calibrate.py --kind gain wrote {len(g)} gain tensors')
PYEOF
# the noise study (noise_study.py): the ANN tracks OTB_Man noiseless and with head-output noise of the
# size of the time-stepped SNN's error (measured on the smoke's held-out pairs)
"$PY" models/train/noise_study.py --model models/default --work "$work/hybrid" --out "$work/noise" \
  --sequences OTB_Man --scales 0,1 --seeds 0 --exe target/release/spiketrack | sed -n 1,6p
awk -F'|' '$2 ~ /^ 0 $/ { ok = ($4 + 0 > 0.7) } END { exit !ok }' "$work/noise/noise_study.md"
grep -q '^| 1 | 0 | ' "$work/noise/noise_study.md"
# where the error arises (--attribute): three rows of positive error stds
"$PY" models/train/noise_study.py --model models/default --work "$work/hybrid" --attribute | tee "$work/attribution.md"
awk -F'|' '$2 ~ /whole network|backbone only|head only/ && $3 + 0 > 0 && $4 + 0 > 0 { n++ } END { exit n != 3 }' \
  "$work/attribution.md"
# the ACs penalty inside the on_off stage (on_off.py --rate-reg): a strong one must leave fewer
# expected search-pass ACs on the held-out pairs than a negligible one after the same 2 steps
for lam in 1e-9 5; do
  "$PY" models/train/on_off.py --work "$work" --base "$work/ban" --steps 2 --batch 2 --calibrate 1 --rate-reg $lam \
    -o "$work/on_off_rate$lam" | tail -1
done
"$PY" - "$work/on_off_rate1e-9.json" "$work/on_off_rate5.json" <<'PYEOF'
import json, sys
weak, strong = (json.load(open(p))['provenance']['on_off_expected_acs_ratio'] for p in sys.argv[1:])
assert strong < weak, f'the penalty did not lower the expected ACs: {strong} against {weak}'
print(f'smoke: on_off.py --rate-reg 5 left {strong} of the base ACs, 1e-9 {weak}')
PYEOF
# firing-rate regularisation at the QCFS level (sparsify.py): a strong penalty must lower the
# expected search-pass ACs on the held-out pairs within 2 steps
"$PY" models/train/sparsify.py --work "$work/hybrid" --base models/default --steps 2 --batch 2 --eval-batches 1 \
  --rate-reg 5 --theta-lr 0.05 --frames 20 -o "$work/sparse" | tail -2
"$PY" - "$work/sparse.json" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))['provenance']['sparsify_held_out']['expected_acs_ratio']
assert r < 1, f'the rate penalty did not lower the expected ACs: {r}'
print(f'smoke: sparsify.py lowered the expected ACs to {r} of the base')
PYEOF
for m in on_off on_off8 kd_rpn hybrid_model hybrid_head calibrated gain sparse; do
  target/release/spiketrack track "$seq" --model "$work/$m.safetensors" --timesteps 2 --output "$work/${m}_boxes.txt" | tail -1
  test "$(wc -l < "$work/${m}_boxes.txt")" -eq "$(wc -l < "$seq/groundtruth_rect.txt")"
done
"$PY" models/train/make_default_fixture.py models/default --out "$work/fixture" | tail -1
# the ReLU variant is continuous, so it must regenerate to rounding; the QCFS one may differ by level
# flips on another CPU (see crate/spiketrack/tests/default_model.rs) and is not compared here
"$PY" - "$work/fixture/relu/track.json" crate/spiketrack/tests/fixtures/default_model/relu/track.json <<'PYEOF'
import json, sys
a, b = (json.load(open(p))['steps'] for p in sys.argv[1:])
assert len(a) == len(b)
for x, y in zip(a, b):
    assert x['best_idx'] == y['best_idx'] and max(abs(u - v) for u, v in zip(x['bbox'], y['bbox'])) < 1e-3, (x, y)
print('smoke: the shipped model\'s (ReLU) fixture regenerates (%d steps)' % len(a))
PYEOF
# the time-stepped reference regenerates its fixture: boxes within 3 px at every step; the best point
# may differ at a near tie (a float32 tie flips on another CPU or torch build, tests/stepped.rs: on one
# 2-core VM frame 6 picks point 120 at score 0.9962 against 136 at 0.9991, boxes 1.4 px apart), at most
# on 2 of the steps
"$PY" models/reference/make_stepped_fixture.py models/default --out "$work/stepped" | tail -1
"$PY" - "$work/stepped/track.json" crate/spiketrack/tests/fixtures/stepped_default/track.json <<'PYEOF'
import json, sys
a, b = (json.load(open(p))['steps'] for p in sys.argv[1:])
assert len(a) == len(b)
flips = [x['frame'] for x, y in zip(a, b) if x['best_idx'] != y['best_idx']]
for x, y in zip(a, b):
    assert max(abs(u - v) for u, v in zip(x['bbox'], y['bbox'])) < 3, (x, y)
assert len(flips) <= 2, flips
print('smoke: the time-stepped fixture regenerates (%d steps; best point flipped at a tie on frames %s)' % (len(a), flips))
PYEOF
# the validation table's script (evaluate.py) on one validation sequence: the shipped file as an ANN
# and time-stepped at T = 2, scored by `spiketrack eval`, with the per-sequence table
"$PY" models/train/evaluate.py --sequences OTB_Man --only ann,snn --timesteps 2 --no-peers --out "$work/eval" | tail -3
"$PY" - "$work/eval/results.json" <<'PYEOF'
import json, sys
r = json.load(open(sys.argv[1]))['results']
assert set(r) == {'ours_ann', 'ours_snn_t2'}, set(r)
for name, v in r.items():
    assert abs(v['auc'] - v['auc_per_sequence']['OTB_Man']) < 1e-9, (name, v)
assert r['ours_ann']['auc'] > 0.7, r['ours_ann']  # the ANN tracks OTB_Man (0.810 when written)
assert r['ours_snn_t2']['acs'] > 0 and r['ours_ann']['acs'] == 0, r
print(f"smoke: evaluate.py on OTB_Man: ANN {r['ours_ann']['auc']:.3f}, time-stepped T = 2 {r['ours_snn_t2']['auc']:.3f}")
PYEOF
# the data split: the test split is what its written rule gives (data.test_split), and no sequence is in
# two splits or in none
PYTHONPATH=models/train "$PY" - <<'PYEOF'
import json
import data
s = json.load(open('models/split.json'))
repos, names = data.test_split(s)
assert sorted(repos) == sorted(s['test_repositories']) and names == sorted(s['test']), (repos, names)
tr, va, te = (set(s[k]) for k in ('train', 'validation', 'test'))
assert not (tr & va or tr & te or va & te), (tr & va, tr & te, va & te)
assert tr | va | te == set(data.catalogue()), set(data.catalogue()) ^ (tr | va | te)
print(f'smoke: split.json: {len(tr)} train, {len(va)} validation, {len(te)} test sequences, disjoint, the test rule holds')
PYEOF
# the one entry point (models/pipeline.py): every stage from the cache to the burst-neuron models at
# T = 8 and T = 4 (QCFS 8 -> 4) and their validation rows, on a few frames and steps; the last box
# tower site at its own 32 levels from the compose stage on, kept by the lowering (as the default's 64);
# the backbone's ReLU sites kept at 8 by the lowering to 4 (as the default's at 16); fine-tuned
# towards the float student (the default's --target)
"$PY" models/pipeline.py fewsteps --levels 8,4 --tables 8,4 --smoke --work "$work/pipeline" --exe target/release/spiketrack \
  --site-levels 'ban_head.bbox_pw_tower.23=32' --lower-site-levels 'backbone.features.*.conv.*=8' --target float | tail -2
"$PY" - "$work/pipeline" <<'PYEOF'
import json, os, sys
w = sys.argv[1]
for t in (8, 4):
    cfg = json.load(open(os.path.join(w, f'burst{t}.json')))
    assert (cfg['snn']['timesteps'], cfg['snn']['qcfs_levels'], cfg['snn']['schedule'], cfg['snn']['neuron']) == \
        (t, t, 'time_stepped', 'burst'), cfg['snn']
    assert 'fusion' not in cfg['architecture'], cfg['architecture']
    kept = {f'backbone.features.{b}.conv.{c}': 8 for b in range(1, 9) for c in (0, 3) if (b, c) != (1, 3)}
    assert cfg['snn']['site_levels'] == {'ban_head.bbox_pw_tower.21': 32, **(kept if t == 4 else {})}, cfg['snn']
    assert '--target float' in open(os.path.join(w, 'compose.done')).read()
    r = json.load(open(os.path.join(w, f'eval_burst{t}', 'results.json')))
    assert r['split'] == 'validation' and r['validation'] == ['OTB_Man'], r
    assert {'ours_ann', f'ours_snn_t{t}'} <= set(r['results']), set(r['results'])
print('smoke: pipeline.py fewsteps wrote time-stepped T = 8 and T = 4 models (the box site at 32, the backbone\'s ReLU sites of T = 4 at 8) and their validation rows')
PYEOF
# the motion branch (pipeline.py motion: fuse_ban.py on the degraded cache, its RGB-only twin, both at T = 4,
# clean and degraded OTB_Man), reusing the pipeline smoke's cache and distillation
mkdir -p "$work/motion"
for f in cache.npz cache.done distil.pt distil.done; do ln -s "$work/pipeline/$f" "$work/motion/$f"; done
"$PY" models/pipeline.py motion --smoke --work "$work/motion" --exe target/release/spiketrack | tail -1
"$PY" - "$work/motion" <<'PYEOF'
import json, os, sys
from safetensors.numpy import load_file
w = sys.argv[1]
cfg = json.load(open(os.path.join(w, 'motion8_t4.json')))
assert cfg['architecture']['fusion'] == {'size': 127} and cfg['snn']['timesteps'] == 4, cfg
t = load_file(os.path.join(w, 'motion8_t4.safetensors'))
assert abs(t['fusion.channel.bias']).max() > 0.01, t['fusion.channel.bias']  # the live start, not nets.build's zeros
assert 'fusion' not in json.load(open(os.path.join(w, 'motion_rgb8_t4.json')))['architecture']
for kind in ('clean', 'degraded'):
    r = json.load(open(os.path.join(w, f'eval_motion_{kind}', 'results.json')))
    assert {'ours_ann', 'ours_snn_t4', 'ours_rgb_only_switch'} <= set(r['results']), set(r['results'])
    assert r['degrade'] == ('dark,blur' if kind == 'degraded' else None), r['degrade']
    # the fusion's MACs are counted in the frame's energy
    assert r['results']['ours_ann']['macs'] > r['results']['ours_rgb_only_switch']['macs'] + 5e6, r['results']
print('smoke: pipeline.py motion wrote the fused and RGB-only T = 4 models and their clean and degraded rows')
PYEOF
# the lowering's one table (level_table.py) over both levels: each energy in the FP32 convention is the
# engine's own report
"$PY" models/train/level_table.py --work "$work/pipeline" --levels 8,4 --prefix eval_burst > "$work/levels.md"
"$PY" - "$work/pipeline" "$work/levels.md" <<'PYEOF'
import json, os, sys
w, md = sys.argv[1], open(sys.argv[2]).read().splitlines()
for t in (8, 4):
    r = json.load(open(os.path.join(w, f'eval_burst{t}', 'results.json')))['results'][f'ours_snn_t{t}']
    row = next(l for l in md if l.startswith(f'| {t} | SNN, time-stepped |'))
    assert abs(float(row.split('|')[8]) - r['joules'] * 1e3) < 1e-3, (row, r['joules'])
    assert abs(float(row.split('|')[11]) - r['spikes'] / r['membrane_updates']) < 1e-3, (row, r)
print('smoke: level_table.py: T = 8 and T = 4 rows, FP32 energy and events per neuron and step = the engine\'s')
PYEOF
# the detector's QCFS fine-tuning (detector_qcfs.py): 2 iterations at L = 4, exported, run by the
# engine as a QCFS detector (its ANN, and burst neurons on T = 4 steps), the ANN's detections on the
# fixture input equal to the PyTorch student's (float64)
det=crate/spiketrack/tests/fixtures/fastestdet/sample_3_input.png
SPIKETRACK_DETECTOR_WORK="$work/det" "$PY" models/train/detector_qcfs.py train --levels 4 --iters 2 --max-seconds 300 | tail -1
SPIKETRACK_DETECTOR_WORK="$work/det" "$PY" models/train/detector_qcfs.py export --levels 4 | tail -1
SPIKETRACK_DETECTOR_WORK="$work/det" "$PY" models/train/detector_qcfs.py parity --levels 4 --image "$det" > "$work/det/twin.json"
target/release/spiketrack detect "$det" --model "$work/det/fastestdet_qcfs_L4.json" --mode ann --json > "$work/det/ann.json"
target/release/spiketrack detect "$det" --model "$work/det/fastestdet_qcfs_L4.json" --json > "$work/det/snn.json"
"$PY" - "$work/det" <<'PYEOF'
import json, os, sys
w = sys.argv[1]
twin = sorted(d['score'] for d in json.load(open(os.path.join(w, 'twin.json'))))
ann = sorted(d['score'] for d in json.loads(open(os.path.join(w, 'ann.json')).read())['detections'])
snn = json.loads(open(os.path.join(w, 'snn.json')).read())
assert len(twin) == len(ann) and all(abs(a - b) < 1e-3 for a, b in zip(twin, ann)), (twin, ann)
assert snn['mode'] == 'snn' and snn['timesteps'] == 4 and snn['spikes'] > 0, snn
print(f'smoke: detector_qcfs.py: the engine\'s QCFS ANN gives the twin\'s {len(ann)} detections; T = 4 SNN ran')
PYEOF
echo "model pipeline smoke: ok"
