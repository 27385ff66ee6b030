#!/usr/bin/env python3
"""What the student lost against its teacher: NanoTrack v2's backbone with its SE gates and HardSwish
taken out one at a time, each under NanoTrack v2's own (unchanged) head, tracked by OpenCV's
TrackerNano on the validation split (fewsteps' item 1: "measure what the student lost").

    python models/train/student_ablation.py --work W [--out OUT]

Variants (each backbone exported to ONNX with dynamic H, W, in NanoTrack's layout: BGR 0-255 in, 48
channels at stride 16 out; the head is `nanotrackv2/nanotrack_head_sim.onnx` for all of them):
  nanotrack_v2     the shipped ONNX pair (the peer of evaluate.py)
  teacher          the PyTorch teacher (`pretrained/nanotrackv2.pth`) exported here: checks the export
  se_mean          the teacher with each SE gate replaced by its mean gate over training crops (a
                   constant per channel), HardSwish kept, no training
  relu             the teacher with HardSwish -> ReLU, SE kept, no training
  student_init     the student before distillation (ReLU, SE means folded into the BN before it)
  student          W/distil.pt: the distilled ReLU student without SE (`train.py distil`, as the
                   pipeline's first stage; the backbone of every shipped model)

No QCFS and no head fine-tuning anywhere: these are float backbones under the teacher's head, so the
rows isolate the backbone. The shipped QCFS ANN adds the head's fine-tuning (compose_ban.py, on_off.py)
and its quantisation. Scores with `spiketrack eval` and compares paired over the sequences
(paired.py). Writes OUT/results.json and OUT/table.md. Validation only: nothing here ships.
"""
import argparse
import json
import os
import sys

import numpy as np
import torch
import torch.nn as nn

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import data  # noqa: E402
import evaluate  # noqa: E402
import mobilenet_v3  # noqa: E402
import paired  # noqa: E402


class ConstGate(nn.Module):
    """An SE gate frozen at its mean over data: x * g, one g per channel."""

    def __init__(self, g):
        super().__init__()
        self.register_buffer('g', g.view(1, -1, 1, 1))

    def forward(self, x):
        return x * self.g


def swap(model, kind, make):
    """Replaces every submodule of type `kind` by `make(name, module)`."""
    for name, m in list(model.named_modules()):
        for cname, c in list(m.named_children()):
            if isinstance(c, kind):
                setattr(m, cname, make(f'{name}.{cname}' if name else cname, c))
    return model


@torch.no_grad()
def se_means(teacher, crops):
    gates, hooks = {}, []
    for n, m in teacher.named_modules():
        if isinstance(m, mobilenet_v3.SELayer):
            hooks.append(m.register_forward_hook(
                lambda mod, inp, out, n=n: gates.__setitem__(n, mod.gate(inp[0]).mean(0).flatten())))
    teacher(crops)
    for h in hooks:
        h.remove()
    return gates


def export(model, path):
    model.eval()
    x = torch.zeros(1, 3, 255, 255)
    torch.onnx.export(model, (x,), path, input_names=['input'], output_names=['output'], opset_version=13,
                      dynamo=False, dynamic_axes={'input': {2: 'h', 3: 'w'}, 'output': {2: 'h', 3: 'w'}})
    import onnxruntime as ort
    z = np.random.default_rng(0).uniform(0, 255, (1, 3, 127, 127)).astype(np.float32)
    with torch.no_grad():
        want = model(torch.from_numpy(z)).numpy()
    got = ort.InferenceSession(path).run(None, {'input': z})[0]
    err = float(np.abs(got - want).max() / max(np.abs(want).max(), 1e-9))
    assert err < 1e-4, f'{path}: onnxruntime differs from PyTorch by {err:.2e}'
    return err


def load_student(path):
    s = mobilenet_v3.MobileNetV3Small(teacher=False)
    ck = torch.load(path, map_location='cpu', weights_only=False)
    s.load_state_dict(ck['modules']['student'])
    assert ck['step'] >= ck['steps'], f'{path}: distillation unfinished ({ck["step"]}/{ck["steps"]})'
    return s.eval()


def track(seqs, backbone, head, d):
    """OpenCV's TrackerNano with this backbone over every sequence (evaluate.py's peer protocol)."""
    import cv2

    def make():
        p = cv2.TrackerNano_Params()
        p.backbone, p.neckhead = backbone, head
        return cv2.TrackerNano_create(p)
    return evaluate.track_opencv(seqs, make, d)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--work', required=True, help='a train.py work directory with cache.npz and distil.pt')
    ap.add_argument('--out', default=os.path.join(ROOT, 'models', '.cache', 'student_ablation'))
    ap.add_argument('--data', default=data.data_dir())
    ap.add_argument('--weights', default=os.path.join(ROOT, '..', 'shared', 'weights'))
    ap.add_argument('--exe', default=os.path.join(ROOT, 'target', 'release', 'spiketrack'))
    a = ap.parse_args()
    torch.manual_seed(0)
    os.makedirs(a.out, exist_ok=True)
    nano = os.path.join(a.weights, 'nanotrack', 'nanotrackv2')
    head = os.path.join(nano, 'nanotrack_head_sim.onnx')
    names = json.load(open(os.path.join(ROOT, 'models', 'split.json')))['validation']
    seqs = evaluate.val_folder(a.out, names, a.data)

    t = mobilenet_v3.load_teacher(os.path.join(a.weights, 'nanotrack', 'pretrained', 'nanotrackv2.pth'))
    # the SE means over training search crops, as fold_se_means takes them at the distillation's start
    pairs = data.Pairs(os.path.join(a.work, 'cache.npz'), seed=0)
    _, _, x, _, _, _ = pairs.sample(32)
    gates = se_means(t, torch.from_numpy(x))
    import copy
    variants = {'teacher': t,
                'se_mean': swap(copy.deepcopy(t), mobilenet_v3.SELayer, lambda n, m: ConstGate(gates[n])),
                'relu': swap(copy.deepcopy(t), mobilenet_v3.HSwish, lambda n, m: nn.ReLU())}
    init = mobilenet_v3.student_from_teacher(t)
    mobilenet_v3.fold_se_means(t, init, torch.from_numpy(x))
    variants['student_init'] = init
    variants['student'] = load_student(os.path.join(a.work, 'distil.pt'))

    dirs, extra = {}, {}
    dirs['nanotrack_v2'] = os.path.join(a.out, 'nanotrack_v2')
    extra['nanotrack_v2'] = track(seqs, os.path.join(nano, 'nanotrack_backbone_sim.onnx'), head, dirs['nanotrack_v2'])
    for name, m in variants.items():
        path = os.path.join(a.out, name + '.onnx')
        err = export(m, path)
        dirs[name] = os.path.join(a.out, name)
        extra[name] = {**track(seqs, path, head, dirs[name]), 'onnx_rel_err': err}
        print(f'{name}: exported (onnxruntime vs PyTorch {err:.1e}), tracked', flush=True)
    scores = evaluate.score(a.exe, seqs, dirs, a.out)
    label = {'nanotrack_v2': 'NanoTrack v2 (shipped ONNX)', 'teacher': 'teacher, exported here',
             'se_mean': 'SE gates -> their means, HardSwish kept (no training)',
             'relu': 'HardSwish -> ReLU, SE kept (no training)',
             'student_init': 'both (the student before distillation)',
             'student': 'both, distilled (train.py distil: every shipped backbone)'}
    results, rows = {}, []
    for name in dirs:
        m = scores[name]['otb_mean']
        per = {q['sequence']: q['otb']['auc'] for q in scores[name]['sequences']}
        results[name] = {'auc': m['auc'], 'precision_20': m['precision_20'], 'auc_per_sequence': per, **extra[name]}
        rows.append(f"| {label[name]} | {m['auc']:.3f} | {m['precision_20']:.3f} |")
    # paired.rows compares runs named ours_*: every variant against the shipped teacher
    ours = {('ours_' + n if n != 'nanotrack_v2' else n): r for n, r in results.items()}
    labels = {('ours_' + n if n != 'nanotrack_v2' else n): label[n] for n in results}
    diffs = paired.rows(ours, labels, ['nanotrack_v2'])
    frames = sum(len(os.listdir(os.path.join(seqs, s, 'img'))) for s in names)
    table = '\n'.join([f'Validation split: {len(names)} sequences, {frames} frames; every backbone under NanoTrack '
                       "v2's own head (OpenCV TrackerNano, one thread).", '',
                       '| backbone | success AUC | precision@20 |', '|---|---|---|'] + rows + ['']
                      + ['Paired differences of success AUC over the same sequences (paired.py):', ''] + diffs)
    json.dump({'results': results, 'validation': names}, open(os.path.join(a.out, 'results.json'), 'w'), indent=1)
    open(os.path.join(a.out, 'table.md'), 'w').write(table + '\n')
    print(table)


if __name__ == '__main__':
    main()
