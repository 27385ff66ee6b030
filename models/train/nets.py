"""The default model in PyTorch: its spiketrack JSON, the student SiamRPN built from it (pysot_ref's
ModelBuilder with the mobilenet_v3_small backbone), QCFS everywhere the engine fires, and the export
to the engine's format (safetensors named like the state_dict, QCFS thresholds as snn.threshold.<site>)."""
import copy
import json
import os
import sys

import torch
import torch.nn as nn
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), 'reference'))
import mobilenet_v3  # noqa: E402
import pysot_ref  # noqa: E402
from mobilenet_v3 import QCFS  # noqa: E402

RATIOS = [0.33, 0.5, 1.0, 2.0, 3.0]


def config(name, fusion=True, levels=None, tracker=None, provenance=None):
    """The model JSON (spiketrack::model::ModelConfig) of the default architecture."""
    t = {'penalty_k': 0.15, 'window_influence': 0.45, 'lr': 0.35, 'context_amount': 0.5,
         'exemplar_size': 127, 'instance_size': 255, 'base_size': 0,
         'anchor': {'stride': 16, 'ratios': RATIOS, 'scales': [4.0]}}
    t.update(tracker or {})
    arch = {'backbone': {'type': 'mobilenet_v3_small'},
            'neck': {'in_channels': [48], 'out_channels': [64], 'center_size': 8, 'crop': False},
            'head': {'type': 'depthwise_rpn', 'anchor_num': 5, 'in_channels': 64, 'out_channels': 96}}
    if fusion:
        arch['fusion'] = {'size': 127}
    c = {'name': name, 'architecture': arch, 'tracker': t,
         'snn': {'timesteps': levels or 32, 'normalisation': {'method': 'max'}, 'v_init': 0.5}}
    if levels:
        c['snn']['qcfs_levels'] = levels
    c['provenance'] = provenance or {}
    return c


def score_size(cfg):
    t = cfg['tracker']
    return (t['instance_size'] - t['exemplar_size']) // t['anchor']['stride'] + 1 + t['base_size']


def anchors(cfg):
    t = cfg['tracker']
    return pysot_ref.generate_anchor(t['anchor']['stride'], t['anchor']['ratios'], t['anchor']['scales'], score_size(cfg))


def relu_to_qcfs(module):
    """Replaces every nn.ReLU / nn.ReLU6 below `module` by a QCFS (ReLU until levels are set; a ReLU6
    site's threshold then caps it, as the engine's IF neurons do)."""
    for name, child in module.named_children():
        if isinstance(child, (nn.ReLU, nn.ReLU6)):
            setattr(module, name, QCFS(cap=6.0 if isinstance(child, nn.ReLU6) else None))
        else:
            relu_to_qcfs(child)


def build(cfg):
    """The student SiamRPN of `cfg` (fusion initialised to the identity: channel attention weights 0)."""
    m = pysot_ref.ModelBuilder(cfg['architecture'])
    for part in ('neck', 'rpn_head', 'ban_head'):
        if hasattr(m, part):
            relu_to_qcfs(getattr(m, part))
    if hasattr(m, 'fusion'):
        nn.init.zeros_(m.fusion.channel.weight)
        nn.init.zeros_(m.fusion.channel.bias)
    return m


def sites(model):
    """{QCFS module name: engine firing site}: the site is the conv the activation follows."""
    out = {}
    for name, mod in model.named_modules():
        if isinstance(mod, nn.Sequential):
            last = None
            for cname, child in mod.named_children():
                if isinstance(child, nn.Conv2d):
                    last = f'{name}.{cname}'
                elif isinstance(child, QCFS):
                    out[f'{name}.{cname}'] = last
    return out


def on_off_sites(model):
    """{ON/OFF pair module name: engine firing site} (mobilenet_v3.QCFS(signed=True)): a block's output
    fires at its projection's name, the head's at the conv they follow (conv_kernel.0, conv_search.0,
    the tower's depthwise convs)."""
    mods = dict(model.named_modules())
    out = {}
    for n, m in mods.items():
        if not (isinstance(m, QCFS) and m.signed):
            continue
        parent, leaf = n.rsplit('.', 1)
        if leaf == 'out':
            convs = [k for k, c in mods[parent + '.conv'].named_children() if isinstance(c, nn.Conv2d)]
            out[n] = f'{parent}.conv.{convs[-1]}'
        elif leaf in ('q_kernel', 'q_search'):
            out[n] = f'{parent}.conv_{leaf[2:]}.0'
        else:
            head, lst = parent.rsplit('.', 1)
            tower = {'cls_dw_q': 'cls_pw_tower', 'bbox_dw_q': 'bbox_pw_tower'}[lst]
            dws = [k for k, c in mods[f'{head}.{tower}'].named_children() if isinstance(c, nn.Conv2d) and c.groups > 1]
            out[n] = f'{head}.{tower}.{dws[int(leaf)]}'
    return out


def all_sites(model):
    """sites() and on_off_sites() together."""
    return {**sites(model), **on_off_sites(model)}


def set_levels(model, levels):
    for m in model.modules():
        if isinstance(m, QCFS):
            m.levels = levels


def forward(model, z, zm, x, xm):
    """Training forward: fusion (when present) on both crops, backbone + neck, RPN head."""
    if hasattr(model, 'fusion'):
        z, _ = model.fusion(z, zm)
        x, _ = model.fusion(x, xm)
    zf, xf = model.features(z)[0], model.features(x)[0]
    return model.rpn_head(zf, xf)


def export(model, cfg, out, extra=None):
    """Writes out.safetensors (the state_dict, plus `extra` tensors) and out.json; QCFS thresholds are
    written when cfg has qcfs_levels, one per output channel of each site (a layer's single theta
    repeated, or the per-channel thetas of QCFS.per_channel), and a site's time-stepped calibration
    (`snn_gain`, `snn_bias`, `snn_potential` of its QCFS module, models/train/calibrate.py) as
    snn.gain.<site>, snn.bias.<site>, snn.potential.<site>."""
    sd = {k: v.detach().float().contiguous().clone() for k, v in model.state_dict().items()
          if not k.endswith('num_batches_tracked') and not k.endswith('.theta')}
    if cfg['snn'].get('qcfs_levels'):
        mods = dict(model.named_modules())
        convs = {n: m for n, m in mods.items() if isinstance(m, nn.Conv2d)}
        for q, site in all_sites(model).items():
            t, c = mods[q].theta.detach(), convs[site].out_channels
            if t.dim() == 0:
                sd['snn.threshold.' + site] = torch.full((c,), float(t.abs()) + 1e-3)  # as QCFS.forward
            else:
                sd['snn.threshold.' + site] = (t.abs().float() + 1e-3).expand(c).contiguous()
    mods = dict(model.named_modules())
    for q, site in all_sites(model).items():  # the time-stepped calibration, when a site has one
        for kind in ('gain', 'bias', 'potential'):
            v = getattr(mods[q], 'snn_' + kind, None)
            if v is not None:
                sd[f'snn.{kind}.{site}'] = v.detach().float().reshape(-1).contiguous().clone()
    sd.update(extra or {})
    for k, v in sd.items():
        assert torch.isfinite(v).all(), k
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    save_file(sd, out + '.safetensors')
    with open(out + '.json', 'w') as f:
        json.dump(cfg, f, indent=1)
        f.write('\n')
    return sd


def copy_backbone(model, student):
    model.backbone.load_state_dict(copy.deepcopy(student.state_dict()))
