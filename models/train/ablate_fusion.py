#!/usr/bin/env python3
"""The paper's ablation of the fusion's attention parts, as model files the engine runs unchanged:
each is the trained fused model (--model, no suffix) with one part switched off through its weights.

    python models/train/ablate_fusion.py --model W/motion8_t4 --work W --out W/ablate

  attention_off  the self-attention branch gives a = 0 (layer norm weight and bias 0): its mask term
                 is sigmoid(0) = 1/2 everywhere
  reverse_off    the reverse attention gives r = 0 (its 1x1 conv weight 0, bias 100: sigmoid = 1): its
                 term is 1/2 everywhere and r's pooled statistics are 0
  channel_off    the channel attention's data-dependent gains s replaced by their mean over 32
                 training pairs (the 1x1 conv's weights 0, bias mean(s) / 2: relu(b) + relu(b) = mean s)
Writes <out>/<part>.{json,safetensors} and prints mean(s) and the mask's spread on those pairs.
"""
import argparse
import json
import os
import shutil
import sys

import numpy as np
import torch
from safetensors.torch import load_file, save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import data  # noqa: E402
from fusion_ref import RgbDvsFusion  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--model', required=True)
    ap.add_argument('--work', required=True, help='with cache.npz and degraded.npz')
    ap.add_argument('--out', required=True)
    a = ap.parse_args()
    sd = load_file(a.model + '.safetensors')
    fusion = RgbDvsFusion(127)
    fusion.load_state_dict({k[len('fusion.'):]: v for k, v in sd.items() if k.startswith('fusion.')})
    pairs = data.MotionPairs(os.path.join(a.work, 'cache.npz'), os.path.join(a.work, 'degraded.npz'), 0.5, seed=99)
    z, zm, x, xm = (torch.from_numpy(v) for v in pairs.sample(32)[:4])
    with torch.no_grad():
        small = torch.nn.functional.interpolate(xm, size=(127, 127), mode='nearest')
        mask, _, _, s = fusion.mask(torch.cat([zm, small]))
    s_mean = s.mean(0).reshape(-1)
    print(f'channel gains s over 64 crops: mean {s_mean.tolist()}, std {s.std(0).reshape(-1).tolist()}; '
          f'mask mean {float(mask.mean()):.4f}, std {float(mask.std()):.4f}, range [{float(mask.min()):.3f}, {float(mask.max()):.3f}]')
    edits = {
        'attention_off': {'fusion.norm.weight': torch.zeros(127), 'fusion.norm.bias': torch.zeros(127)},
        'reverse_off': {'fusion.reverse.weight': torch.zeros(1, 1, 1, 1), 'fusion.reverse.bias': torch.full((1,), 100.0)},
        'channel_off': {'fusion.channel.weight': torch.zeros(2, 2, 1, 1), 'fusion.channel.bias': s_mean / 2},
    }
    os.makedirs(a.out, exist_ok=True)
    cfg = json.load(open(a.model + '.json'))
    for part, e in edits.items():
        t = dict(sd)
        t.update({k: v.float().contiguous() for k, v in e.items()})
        save_file(t, os.path.join(a.out, part + '.safetensors'))
        c = dict(cfg, name=cfg['name'] + '_' + part)
        c['provenance'] = dict(c.get('provenance', {}), ablation='models/train/ablate_fusion.py ' + ' '.join(sys.argv[1:]))
        json.dump(c, open(os.path.join(a.out, part + '.json'), 'w'), indent=1)
    print('wrote', ', '.join(os.path.join(a.out, p) for p in edits))


if __name__ == '__main__':
    main()
