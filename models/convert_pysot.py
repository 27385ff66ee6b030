#!/usr/bin/env python3
"""Convert a pysot checkpoint (model.pth) into spiketrack's model format.

    python models/convert_pysot.py model.pth --preset siamrpn_r50_l234_dwxcorr -o models/r50
    python models/convert_pysot.py model.pth --config model.json -o out/name

Writes <out>.safetensors (tensor names = pysot state_dict keys, float32, `module.` prefixes and
BN `num_batches_tracked` counters dropped) and <out>.json (architecture, tracker hyper-parameters,
SNN settings, provenance). `--preset` takes spiketrack's preset JSON (written by
`spiketrack::model::ModelConfig::preset`, mirrored in models/presets/); `--config` a JSON in the same
schema for architectures that are not presets.
"""
import argparse
import hashlib
import json
import os
import sys

import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))


def load_state_dict(path):
    ckpt = torch.load(path, map_location='cpu', weights_only=False)
    sd = ckpt.get('state_dict', ckpt) if isinstance(ckpt, dict) else ckpt
    if not isinstance(sd, dict):
        sys.exit(f'{path}: not a state dict or a checkpoint with a state_dict')
    out = {}
    for k, v in sd.items():
        if not torch.is_tensor(v):
            continue
        k = k[len('module.'):] if k.startswith('module.') else k
        if k.endswith('num_batches_tracked'):
            continue
        out[k] = v.detach().to(torch.float32).contiguous()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('checkpoint')
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument('--preset', help='a name in models/presets/ (pysot experiment name)')
    g.add_argument('--config', help='a spiketrack model JSON describing the architecture')
    ap.add_argument('-o', '--out', required=True, help='output path without extension')
    a = ap.parse_args(argv)
    cfg_path = a.config or os.path.join(HERE, 'presets', a.preset + '.json')
    with open(cfg_path) as f:
        cfg = json.load(f)
    sd = load_state_dict(a.checkpoint)
    for k, v in sd.items():
        if not torch.isfinite(v).all():
            sys.exit(f'{a.checkpoint}: tensor {k} holds NaN or inf')
    save_file(sd, a.out + '.safetensors')
    with open(a.checkpoint, 'rb') as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    cfg.setdefault('provenance', {})
    if not isinstance(cfg['provenance'], dict):
        cfg['provenance'] = {'note': cfg['provenance']}
    cfg['provenance'].update({'converted_by': 'models/convert_pysot.py', 'source_checkpoint': os.path.basename(a.checkpoint),
                              'source_sha256': digest, 'tensors': len(sd)})
    with open(a.out + '.json', 'w') as f:
        json.dump(cfg, f, indent=1)
    print(f'wrote {a.out}.safetensors ({len(sd)} tensors) and {a.out}.json')


if __name__ == '__main__':
    main()
