#!/usr/bin/env python3
"""One entry point for the tracker's training pipeline: every stage from the pre-crop cache to a
model file and its validation table, each stage resumable and skipped when its output exists (a
stage's log is <work>/<stage>.log).

    python3 models/pipeline.py default                                    # rebuilds models/default.*
    python3 models/pipeline.py fewsteps --levels 16,8,4 --work ~/.cache/spiketrack/fewsteps
    python3 models/pipeline.py fewsteps --levels 4 --smoke --work /tmp/p    # a few frames and steps (CI)
    python3 models/pipeline.py motion --work ~/.cache/spiketrack/motion    # the motion branch (fuse_ban.py)

Stages (models/README.md says what each does):
  cache     train.py cache: pysot pre-crops of the training split of models/split.json, both data folders
  distil    train.py distil: the ReLU student <- NanoTrack v2's backbone features (+ the label-free videos)
  compose   compose_ban.py: the student under NanoTrack v2's head, QCFS at the first level, fine-tuned
  on_off    on_off.py: ON/OFF pairs at the linear values, the whole network fine-tuned towards NanoTrack v2
            (with --rate-reg, against a penalty on the search pass's expected synaptic ACs as well)
  lower     on_off.py --levels L: taken on to each next level of --levels, fine-tuned at each (Fast-SNN's
            progressive lowering)
  burst     the time-stepped schedule with burst neurons written into the JSON, at T = L or --timesteps
            (the tensors unchanged; a pass ends at the ANN's outputs, so no calibration) -> burst<L>
            (burst<L>_t<T>)
  evaluate  evaluate.py on the validation split: the ANN, the time-stepped SNN at that T and the
            layerwise SNN at T = L -> eval_burst<L>/ (eval_burst<L>_t<T>/)
With --neuron memory the level stages are the earlier ones instead: snn (IF neurons with memory,
-> snn<L>), calibrate (calibrate.py --kind bias, Li et al. 2021 -> final<L>), evaluate (-> eval<L>/).
They run for each level of --tables (default: the last level). The test split (models/split.json
`test`) is scored only with --test, once per model that ships.

The `default` recipe is fewsteps at --levels 16,8 with burst neurons on T = 2 steps, the last
box-regression tower site at 64 levels (DEFAULT_SITE_LEVELS), the backbone's ReLU sites kept at 16 by
the lowering (DEFAULT_LOWER_SITE_LEVELS), compose and on_off fine-tuned towards the float student
(DEFAULT_TARGET) and the lowering not fine-tuned (DEFAULT_LOWER_STEPS), and then writes that file as
models/default.{json,safetensors} (`--check`: only compares its tensors with the committed ones).

Work lives in --work (default ~/.cache/spiketrack/<recipe>: outside the checkout, so that a new
checkout on the same machine resumes it). Data: $SPIKETRACK_DATA or ../shared/data.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
TRAIN = os.path.join(HERE, 'train')


def run(work, stage, args, done):
    """Runs models/train/<args[0]> with args[1:] unless it finished before (<work>/<stage>.done, written
    after it exited 0 having written `done`: a training stage's checkpoint exists before it has
    finished); its output goes to <work>/<stage>.log."""
    marker = os.path.join(work, stage + '.done')
    if os.path.exists(marker) and os.path.exists(done):
        print(f'{stage}: done ({os.path.relpath(done, work)})', flush=True)
        return
    print(f'{stage}: running (log: {os.path.join(work, stage + ".log")})', flush=True)
    cmd = [sys.executable, os.path.join(TRAIN, args[0])] + [str(v) for v in args[1:]]
    with open(os.path.join(work, stage + '.log'), 'a') as log:
        log.write('$ ' + ' '.join(cmd) + '\n')
        log.flush()
        p = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT)
    if p.returncode != 0:
        sys.exit(f'{stage} failed (exit {p.returncode}); see {os.path.join(work, stage + ".log")}')
    if not os.path.exists(done):
        sys.exit(f'{stage} finished without writing {done}')
    open(marker, 'w').write(' '.join(cmd) + '\n')


def snn_stage(src, dst, levels, cmd, neuron, steps=None):
    """The model of `src` with the time-stepped schedule, `neuron`s (burst or memory), its QCFS levels L
    and T = `steps` (default L; burst neurons of L levels on T < L steps fire bursts of up to L / T
    spikes a step on average) in its JSON (the tensors unchanged)."""
    cfg = json.load(open(src + '.json'))
    cfg['snn'].update({'timesteps': steps or levels, 'qcfs_levels': levels, 'schedule': 'time_stepped',
                       'neuron': neuron, 'readout_from': 0})
    cfg.setdefault('provenance', {})['pipeline'] = cmd
    shutil.copyfile(src + '.safetensors', dst + '.safetensors.tmp')
    os.replace(dst + '.safetensors.tmp', dst + '.safetensors')
    json.dump(cfg, open(dst + '.json', 'w'), indent=1)


def fewsteps(a):
    levels = [int(v) for v in a.levels.split(',')]
    w = os.path.abspath(os.path.expanduser(a.work))
    os.makedirs(w, exist_ok=True)
    smoke = ['--smoke'] if a.smoke else []
    aug = ['--grey', a.grey, '--dark', a.dark]
    steps = (lambda n: 4) if a.smoke else (lambda n: n)
    batch = 4 if a.smoke else 16
    threads = ['--threads', a.threads]
    run(w, 'cache', ['train.py', 'cache', '--work', w] + smoke + threads, os.path.join(w, 'cache.npz'))
    run(w, 'distil', ['train.py', 'distil', '--work', w, '--steps', steps(a.distil_steps)] + aug + smoke + threads,
        os.path.join(w, 'distil.pt'))
    first = os.path.join(w, f'compose{levels[0]}')
    own = [v for spec in a.site_levels for v in ('--site-levels', spec)]
    # the fine-tuning stages' shared options: the augmentations and the target
    tune = aug + (['--target', a.target] if a.target != 'teacher' else [])
    run(w, 'compose', ['compose_ban.py', '--work', w, '--no-fusion', '--levels', levels[0], '--steps',
                       steps(a.compose_steps), '--batch', batch, '-o', first] + own + tune + threads, first + '.json')
    prev = os.path.join(w, f'on_off{levels[0]}_model')
    sparse = ['--rate-reg', a.rate_reg] if a.rate_reg else []
    run(w, 'on_off', ['on_off.py', '--work', w, '--base', first, '--steps', steps(a.on_off_steps), '--batch', batch,
                      '-o', prev] + own + tune + sparse + threads, prev + '.json')
    keep = [v for spec in a.lower_site_levels for v in ('--site-levels', spec)]
    for lv in levels[1:]:
        out = os.path.join(w, f'on_off{lv}_model')
        run(w, f'lower{lv}', ['on_off.py', '--work', w, '--base', prev, '--levels', lv, '--steps',
                              steps(a.lower_steps), '--batch', batch, '-o', out] + keep + tune + threads, out + '.json')
        prev = out
    tables = [int(v) for v in a.tables.split(',')] if a.tables else [levels[-1]]
    finals = []
    for lv in tables:
        if lv not in levels:
            sys.exit(f'--tables {lv}: not one of --levels {a.levels}')
        finals.append(level_stages(a, w, lv, smoke, threads))
    return finals


def level_stages(a, w, lv, smoke, threads):
    """The shipped form of the network at level `lv` (the on_off / lower stage's output): the
    time-stepped schedule at T = L with burst neurons (or memory neurons and their bias calibration),
    its validation table (and with --test the test split's). Returns the model's path (no suffix)."""
    src = os.path.join(w, f'on_off{lv}_model')
    cmd = 'models/pipeline.py ' + ' '.join(sys.argv[1:])
    # the shipped T: --timesteps for burst neurons (L levels on T steps), else T = L
    steps = (a.timesteps or lv) if a.neuron == 'burst' else lv
    if a.neuron == 'burst':
        sfx = f'{lv}' if steps == lv else f'{lv}_t{steps}'
        final = os.path.join(w, f'burst{sfx}')
        if not os.path.exists(final + '.json'):
            snn_stage(src, final, lv, cmd, 'burst', steps)
        out, tag = os.path.join(w, f'eval_burst{sfx}'), f'_burst{sfx}'
    else:
        snn = os.path.join(w, f'snn{lv}')
        if not os.path.exists(snn + '.json'):
            snn_stage(src, snn, lv, cmd, 'memory')
        final = os.path.join(w, f'final{lv}')
        cal = ['calibrate.py', '--base', snn, '--work', os.path.join(w, 'calib'), '--kind', 'bias', '--pairs',
               4 if a.smoke else 16, '--iters', 1 if a.smoke else 2, '--rounds', 1 if a.smoke else 2,
               '-o', final] + threads
        if a.smoke:
            cal += ['--frames', 4, '--val-batches', 1]
        run(w, f'calibrate{lv}', cal, final + '.json')
        out, tag = os.path.join(w, f'eval{lv}'), str(lv)
    ev = ['evaluate.py', '--model', final + '.safetensors', '--timesteps', steps, '--out', out]
    if a.smoke:
        ev += ['--no-peers', '--sequences', 'OTB_Man']
    if a.exe:
        ev += ['--exe', a.exe]
    run(w, f'evaluate{tag}', ev, os.path.join(out, 'table.md'))
    if a.test:
        test = os.path.join(w, f'test{tag}')
        tv = ev[:ev.index('--out') + 1] + [test, '--split', 'test'] + ev[ev.index('--out') + 2:]
        run(w, f'test{tag}', tv, os.path.join(test, 'table.md'))
    print(f'L = {lv}, T = {steps}: model {final}.json / .safetensors; validation table {os.path.join(out, "table.md")}')
    return final


def motion(a):
    """The paper's motion branch where motion matters (fuse_ban.py): the fewsteps stages of the default
    (16 -> 8, burst neurons, T = 4: MOTION_STEPS, the T its file shipped at; skipped where done), then
      degraded    fuse_ban.py --build-cache: the hard training sequences' frames darkened / blurred and
                  their Algorithm 1 maps -> degraded.npz
      motion      fuse_ban.py: the fusion trained with blocks 0-3 and the head on hard-weighted,
                  half-degraded pairs -> motion<L>_model, then burst<L> at T -> motion<L>_t<T>
      motion_rgb  the same training without the fusion (the RGB-only twin) -> motion_rgb<L>_model, _t<T>
      evaluate    clean and degraded validation (evaluate.py --degrade dark,blur) of both at T, the
                  ANN with the fusion switched off as well -> eval_motion_{clean,degraded}/, eval_motion_rgb_*/
    Returns the fused model's path."""
    a.levels, a.tables, a.neuron = DEFAULT_LEVELS, DEFAULT_LEVELS.split(',')[-1], 'burst'
    a.timesteps = MOTION_STEPS
    fewsteps(a)
    w = os.path.abspath(os.path.expanduser(a.work))
    lv, T = int(a.tables), a.timesteps
    threads = ['--threads', a.threads] + (['--weights', a.weights] if a.weights else [])
    run(w, 'degraded', ['fuse_ban.py', '--work', w, '--build-cache'], os.path.join(w, 'degraded.npz'))
    steps, batch = (4, 4) if a.smoke else (a.motion_steps, 16)
    cmd = 'models/pipeline.py ' + ' '.join(sys.argv[1:])
    finals = {}
    for tag, extra in (('motion', []), ('motion_rgb', ['--no-fusion'])):
        out = os.path.join(w, f'{tag}{lv}_model')
        run(w, tag, ['fuse_ban.py', '--work', w, '--base', os.path.join(w, f'on_off{lv}_model'), '--steps', steps,
                     '--batch', batch, '-o', out] + extra + threads, out + '.json')
        final = os.path.join(w, f'{tag}{lv}_t{T}')
        if not os.path.exists(final + '.json'):
            snn_stage(out, final, lv, cmd, 'burst', T)
        finals[tag] = final
    for tag, final in finals.items():
        for kind in ('clean', 'degraded'):
            motion_eval(a, w, tag, final, kind, T)
    print(f'motion: {finals["motion"]}.json (RGB-only twin {finals["motion_rgb"]}.json); tables in {w}/eval_motion*/')
    return finals['motion']


def motion_eval(a, w, tag, final, kind, T):
    """The evaluate_<tag>_<kind> stage of `motion`: clean or degraded validation of `final` at T (the
    ANN, T, and for a fused model the ANN with the fusion switched off) -> eval_<tag>_<kind>/."""
    d = os.path.join(w, f'eval_{tag}_{kind}')
    fused = 'fusion' in json.load(open(final + '.json'))['architecture']
    ev = ['evaluate.py', '--model', final + '.safetensors', '--timesteps', T, '--no-peers', '--out', d,
          '--only', 'ann,snn' + (',rgb_only' if fused else '')] + (['--degrade', 'dark,blur'] if kind == 'degraded' else [])
    ev += (['--sequences', 'OTB_Man'] if a.smoke else []) + (['--exe', a.exe] if a.exe else [])
    ev += ['--weights', a.weights] if a.weights else []
    run(w, f'evaluate_{tag}_{kind}', ev, os.path.join(d, 'table.md'))


#: The shipped default's name, its QCFS levels (first to last) and its T (models/default.*,
#: models/MODEL_CARD.md).
DEFAULT_NAME, DEFAULT_LEVELS, DEFAULT_STEPS = 'spiketrack_nanoban_t2_mixed', '16,8', 2
#: The last box-regression tower site (its ReLU6, which feeds the exp'd box distances) at 64 levels: at
#: 16 it alone cost 0.05-0.07 validation AUC of the calibrated float student (MODEL_CARD.md, 2026-12-24
#: evening log); its spikes feed only the 4-channel prediction conv, so its events are cheap
DEFAULT_SITE_LEVELS = ('ban_head.bbox_pw_tower.23=64',)
#: The backbone's ReLU sites (the stem and each block's expansion and depthwise outputs) stay at 16
#: levels when the rest (the blocks' ON/OFF outputs, the head) goes to 8: at 8 they alone cost 0.03
#: validation AUC of the L = 16 network, the rest nothing (MODEL_CARD.md, 2026-12-25 log); their
#: spikes reach only a 3x3 depthwise conv or a narrow projection, so the extra levels are cheap
DEFAULT_LOWER_SITE_LEVELS = ('backbone.features.0.*=16', 'backbone.features.*.conv.*=16')
#: The fine-tuning target of the default's stages: the float network being converted (the student
#: under NanoTrack v2's head), not NanoTrack v2 (MODEL_CARD.md, 2026-12-25 log: on_off16 0.720
#: against 0.705 validation AUC)
DEFAULT_TARGET = 'float'
#: The default's lowering to 8 levels is not fine-tuned: the thresholds keep their meaning (the clip
#: values) and the sites that go to 8 just get coarser. On validation 300 steps towards the float
#: student lowered the T = 2 SNN from 0.727 to 0.706 AUC and its ANN from 0.722 to 0.712
#: (MODEL_CARD.md, 2026-12-25 log)
DEFAULT_LOWER_STEPS = 0
#: The T of the motion recipe (models/fused/spiketrack_nanoban_motion_t4 shipped on T = 4).
MOTION_STEPS = 4


def default(a):
    """fewsteps at 16 -> 8 (the backbone's ReLU sites kept at 16, the box site at 64) with burst neurons on
    T = 2 steps, then that file as models/default.* (or,
    with --check, its tensors compared with the committed ones: equal, or the largest difference)."""
    a.levels, a.tables, a.neuron = DEFAULT_LEVELS, DEFAULT_LEVELS.split(',')[-1], 'burst'
    a.timesteps = DEFAULT_STEPS
    final = fewsteps(a)[-1]
    dst = os.path.join(HERE, 'default')
    if a.check:
        from safetensors.numpy import load_file
        got, want = load_file(final + '.safetensors'), load_file(dst + '.safetensors')
        assert sorted(got) == sorted(want), sorted(set(got) ^ set(want))
        worst = max(float(abs(got[k].astype('float64') - want[k]).max()) if got[k].size else 0.0 for k in got)
        print(f'default: {len(got)} tensors, largest difference to models/default.safetensors {worst:.3g}')
        return
    cfg = json.load(open(final + '.json'))
    cfg['name'] = DEFAULT_NAME
    p = cfg.setdefault('provenance', {})
    p['neuron'] = ('snn.neuron = burst (IF neurons with memory and burst spikes, deferred take-back: '
                   'snn::neuron::step_burst), chosen over memory neurons by the level table on the validation '
                   'split (models/MODEL_CARD.md); no calibration')
    p['timesteps'] = (f'T = {DEFAULT_STEPS} steps of the L = 8 network (bursts of up to L / T spikes a step on '
                      'average): the fewest of T = 2, 4, 8 whose time-stepped SNN is within 0.02 of its ANN on the '
                      'validation split (models/MODEL_CARD.md)')
    p['site_levels'] = ('the last box-regression tower site at 64 levels (pipeline.py DEFAULT_SITE_LEVELS): its '
                        'quantisation at 16 levels cost 0.05 validation AUC (models/train/quant_ablation.py); the '
                        "backbone's ReLU sites (the stem, each block's expansion and depthwise outputs) at 16 "
                        '(DEFAULT_LOWER_SITE_LEVELS): at 8 they cost 0.03 validation AUC, the other sites nothing')
    p['target'] = ('compose and on_off fine-tuned towards the float network they quantise (the student under '
                   "NanoTrack v2's head: compose_ban.target), not NanoTrack v2 (DEFAULT_TARGET); the lowering to 8 "
                   'levels not fine-tuned (DEFAULT_LOWER_STEPS: on validation the fine-tuning lost 0.02 AUC)')
    p['shipped'] = f'models/pipeline.py default (work {a.work}): {os.path.basename(final)} as models/default'
    shutil.copyfile(final + '.safetensors', dst + '.safetensors')
    json.dump(cfg, open(dst + '.json', 'w'), indent=2)
    print(f'default: wrote {dst}.json / .safetensors from {final}')


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('recipe', choices=['fewsteps', 'default', 'motion'])
    ap.add_argument('--work', default=None, help='default: ~/.cache/spiketrack/<recipe>')
    ap.add_argument('--levels', default='16,8,4', help='QCFS levels, first to last (the last is the shipped T)')
    ap.add_argument('--tables', default=None,
                    help='levels (of --levels) to ship and score: snn, calibrate, evaluate for each (default: the last)')
    ap.add_argument('--distil-steps', type=int, default=1500)
    ap.add_argument('--compose-steps', type=int, default=600)
    ap.add_argument('--on-off-steps', type=int, default=800)
    ap.add_argument('--lower-steps', type=int, default=None,
                    help='fine-tuning steps of each lower stage (default 300; the default recipe: DEFAULT_LOWER_STEPS)')
    ap.add_argument('--motion-steps', type=int, default=300, help='motion: the steps of fuse_ban.py')
    ap.add_argument('--weights', default=None, help='motion: the weights folder (default: the scripts\' ../shared/weights)')
    ap.add_argument('--site-levels', action='append', default=None, metavar='PATTERN=L',
                    help='QCFS levels of the sites whose module names match PATTERN (fnmatch; repeatable), from the '
                         'compose stage on; the lowering keeps them (default recipe: the last box-regression tower '
                         'site at 64, DEFAULT_SITE_LEVELS)')
    ap.add_argument('--grey', type=float, default=0.1, help='probability of a grey training pair')
    ap.add_argument('--dark', type=float, default=0.1, help='probability of a low-light training pair')
    ap.add_argument('--lower-site-levels', action='append', default=None, metavar='PATTERN=L',
                    help='QCFS levels of the sites whose module names match PATTERN in the lower stages, in place of '
                         'the stage\'s level (repeatable; default recipe: DEFAULT_LOWER_SITE_LEVELS)')
    ap.add_argument('--target', choices=['teacher', 'float'], default=None,
                    help='what compose, on_off and lower fine-tune towards: NanoTrack v2 (fewsteps, motion), or the '
                         'float student under its head (compose_ban.target; the default recipe: DEFAULT_TARGET)')
    ap.add_argument('--rate-reg', type=float, default=0.0,
                    help="the on_off stage's penalty on the search pass's expected synaptic ACs (on_off.py --rate-reg; "
                         '0: none, the default recipe)')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--exe', default=None, help='the spiketrack binary for evaluate.py (default: target/release)')
    ap.add_argument('--test', action='store_true', help='also score the test split (once per shipped model)')
    ap.add_argument('--smoke', action='store_true', help='a few frames and steps of each stage (CI)')
    ap.add_argument('--timesteps', type=int, default=None,
                    help='burst neurons: the T of the shipped schedule (default: T = L at each level of --tables)')
    ap.add_argument('--neuron', choices=['burst', 'memory'], default='burst',
                    help='the time-stepped neurons of the level stages (memory: with the bias calibration)')
    ap.add_argument('--check', action='store_true',
                    help='default: compare the rebuilt tensors with models/default.safetensors, write nothing')
    a = ap.parse_args()
    a.work = a.work or os.path.join('~', '.cache', 'spiketrack', a.recipe)
    if a.site_levels is None:
        a.site_levels = list(DEFAULT_SITE_LEVELS) if a.recipe == 'default' else []
    if a.lower_site_levels is None:
        a.lower_site_levels = list(DEFAULT_LOWER_SITE_LEVELS) if a.recipe == 'default' else []
    if a.target is None:
        a.target = DEFAULT_TARGET if a.recipe == 'default' else 'teacher'
    if a.lower_steps is None:
        a.lower_steps = DEFAULT_LOWER_STEPS if a.recipe == 'default' else 300
    if a.recipe == 'default':
        default(a)
    elif a.recipe == 'motion':
        motion(a)
    else:
        fewsteps(a)


if __name__ == '__main__':
    main()
