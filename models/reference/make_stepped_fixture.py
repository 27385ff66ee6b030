#!/usr/bin/env python3
"""Golden fixture of the time-stepped SNN: the PyTorch twin (stepped.py, written from the equations)
on the OTB_Man fixture frames, for crate/spiketrack/tests/stepped.rs.

    python models/reference/make_stepped_fixture.py [MODEL] [--timesteps 16] [--out DIR]

MODEL (default models/default) is loaded into its PyTorch twin (make_default_fixture.load: nets.build
with the shipped snn.threshold.* tensors as the IF thresholds, exactly). The tracker is pysot's
(pysot_ref.SiamRPNTracker; for a model with a fusion module with it in front,
motion_ref.FusedSiamRPNTracker, Algorithm 1 at the model's thresholds) over stepped.SteppedModel: observe frame 1, init on frame 2 with its ground truth,
track frames 3..10. Writes DIR/track.json (boxes, scores, chosen points per step; per site of the
template pass and of the first search pass, the spikes of each of the T steps, and the neurons whose
charged membrane lay within stepped.EDGE theta of a firing edge at each step, where float32 sums in
another order may flip a spike; the stem neurons at a float32 tie, whose trains float32 and float64
arithmetic disagree on) and
DIR/stages.safetensors (the first search step's cls and loc maps; the template and search inputs
(after the fusion, if any), so the Rust test can run the network on exactly these currents). SpikingJelly's IFNode (PyPI,
multi-step, soft reset) is checked against stepped.if_steps on the fixture's stem current when it is
installed.
"""
import argparse
import json
import os
import sys

import cv2
import numpy as np
import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(ROOT, 'models', 'train'))
import make_default_fixture  # noqa: E402
import nets  # noqa: E402
import stepped  # noqa: E402

FIX = os.path.join(ROOT, 'crate', 'spiketrack', 'tests', 'fixtures')


def exact_thresholds(model, base):
    """Sets each QCFS module's `snn_threshold` to the shipped tensor itself (not |theta| + 1e-3
    recomputed from it, which can differ by an ulp)."""
    from safetensors.torch import load_file
    sd = load_file(base + '.safetensors')
    mods = dict(model.named_modules())
    for q, site in nets.all_sites(model).items():
        th = sd.get('snn.threshold.' + site)
        if th is not None:
            mods[q].snn_threshold = th.float()


def check_spikingjelly(model, z, T):
    """SpikingJelly's multi-step IFNode (v_threshold 1, soft reset) on the stem's current divided by
    the thresholds, from half threshold: the same spikes as stepped.if_steps except where the division
    rounds across the threshold (counted and returned)."""
    try:
        from spikingjelly.activation_based import functional, neuron
    except ImportError:
        return None
    stem = model.backbone.features[0]
    with torch.no_grad():
        cur = stem[1](stem[0](z))
        th = stepped.threshold(stem[2])
        ours = stepped.if_steps(cur.unsqueeze(0).expand(T, *cur.shape), th, 0.5)
        node = neuron.IFNode(v_threshold=1.0, v_reset=None, step_mode='m')
        functional.reset_net(node)
        node.v = torch.full_like(cur, 0.5)
        theirs = node((cur / th).unsqueeze(0).expand(T, *cur.shape).contiguous())
    return {'neurons': int(cur.numel()), 'steps': T, 'spikes': int(ours.sum()),
            'differ': int((ours != theirs).sum())}


def stem_ties(model, x, T, v_init, neuron):
    """Neurons of the stem whose spike train under float32 arithmetic differs from the same neuron in
    float64 (the exact value): the stem's current (a dense conv of the input) lies within float32
    rounding of a firing edge there, so two float32 implementations that sum in different orders can
    disagree. Returns (how many, the first step where one differs, or None)."""
    stem = model.backbone.features[0]
    q = stem[2]
    with torch.no_grad():
        c32 = stem[1](stem[0](x))
        conv64, bn64 = stem[0].double(), stem[1].double()
        c64 = bn64(conv64(x.double()))
        stem[0].float(), stem[1].float()
        th = stepped.threshold(q)
        gain, bias, pot = stepped.calibration(q)  # a calibrated stem's corrections, as the clock applies them
        if gain is not None:
            c32, c64 = c32 * gain, c64 * gain.double()
        if bias is not None:
            c32, c64 = c32 + bias, c64 + bias.double()
        if neuron == 'burst':
            L = q.levels or T  # the stem's QCFS levels (a spike is theta T / L)
            th = th * (T / L)

            def run(c, t, p):
                return stepped.memory_burst_steps(c, t, v_init, q.signed, potential=p, levels=L)
        elif neuron == 'memory':
            def run(c, t, p):
                return stepped.memory_steps(c, t, v_init, q.signed, potential=p)
        else:
            def run(c, t, p):
                return stepped.if_steps(c, t, v_init, potential=p)
        a = run(c32.unsqueeze(0).expand(T, *c32.shape), th, pot)
        b = run(c64.unsqueeze(0).expand(T, *c64.shape), th.double(), None if pot is None else pot.double())
    d = (a != b.to(a.dtype))
    steps = d.reshape(T, -1).any(1).nonzero()
    return int(d.any(0).sum()), (int(steps[0]) if len(steps) else None)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('model', nargs='?', default=os.path.join(ROOT, 'models', 'default'))
    ap.add_argument('--timesteps', type=int, default=None, help="T (default: the model's)")
    ap.add_argument('--neuron', choices=('if', 'memory', 'burst'), default=None,
                    help="the neuron model (default: the model's)")
    ap.add_argument('--out', default=os.path.join(FIX, 'stepped_default'))
    a = ap.parse_args()
    torch.set_num_threads(2)
    model, cfg = make_default_fixture.load(a.model)
    exact_thresholds(model, a.model)
    T = a.timesteps or cfg['snn']['timesteps']
    if a.neuron:
        cfg['snn']['neuron'] = a.neuron
    neuron = cfg['snn'].get('neuron', 'if')
    sm = stepped.SteppedModel(model, T, cfg['snn'].get('v_init', 0.5),
                              memory=neuron in ('memory', 'burst'), burst=0 if neuron == 'burst' else 1,
                              readout_from=cfg['snn'].get('readout_from', 0)).eval()
    sm.edges = True
    frames = [cv2.imread(os.path.join(FIX, 'frames', 'OTB_Man', '%04d.png' % (i + 1))) for i in range(10)]
    inner_template, inner_track = sm.template, sm.track

    def template(z):  # keep the fused inputs the network saw
        sm.z_in = z
        return inner_template(z)

    def track(x):
        sm.x_in = x
        return inner_track(x)
    sm.template, sm.track = template, track
    t = make_default_fixture.tracker(sm, cfg)
    t.observe(frames[0])
    t.init(frames[1], make_default_fixture.GT[1])
    steps, first = [], None
    for i in range(2, 10):
        r = t.track(frames[i])
        if first is None:
            first = {
                'template': {k: v.tolist() for k, v in sm.stats[0].steps.items()},
                'search': {k: v.tolist() for k, v in sm.stats[1].steps.items()},
            }
            edges = {'template': sm.stats[0].edges, 'search': sm.stats[1].edges}
            st = {'cls': t.last['cls'][0].float().contiguous(), 'loc': t.last['loc'][0].float().contiguous(),
                  'template_input': sm.z_in[0].float().contiguous(),
                  'search_input': sm.x_in[0].float().contiguous()}
        steps.append({'frame': i + 1, 'bbox': r['bbox'], 'score': r['best_score'], 'best_idx': r['best_idx']})
    sj = check_spikingjelly(model, torch.from_numpy(np.ascontiguousarray(t.z_patch.transpose(2, 0, 1))[None]
                                                    .astype(np.float32)), T)
    ties = {pass_: dict(zip(('neurons', 'first_step'), stem_ties(model, st[pass_ + '_input'][None], T,
                                                                  cfg['snn'].get('v_init', 0.5), neuron)))
            for pass_ in ('template', 'search')}
    os.makedirs(a.out, exist_ok=True)
    save_file(st, os.path.join(a.out, 'stages.safetensors'))
    json.dump({'sequence': 'OTB_Man', 'observe_frame': 1, 'init_frame': 2, 'init_bbox': make_default_fixture.GT[1],
               'timesteps': T, 'neuron': cfg['snn'].get('neuron', 'if'), 'levels': cfg['snn'].get('qcfs_levels'),
               'readout_from': cfg['snn'].get('readout_from', 0), 'model': cfg['name'], 'steps': steps, 'spikes': first, 'spikingjelly_stem_check': sj,
               'stem_ties': ties, 'edge_tolerance': stepped.EDGE,
               'edges': {p: {k: v for k, v in e.items() if any(v)} for p, e in edges.items()},
               'script': 'models/reference/make_stepped_fixture.py ' + ' '.join(sys.argv[1:]),
               'torch': torch.__version__, 'opencv': cv2.__version__},
              open(os.path.join(a.out, 'track.json'), 'w'), indent=1)
    print('stepped fixture: T', T, 'last step', steps[-1], 'SpikingJelly stem check', sj, 'stem ties', ties)


if __name__ == '__main__':
    main()
