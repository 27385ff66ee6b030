"""The time-stepped spiking network in plain PyTorch: spiketrack's SNN schedule written from its
equations, independently of the Rust engine (`crate/spiketrack/src/snn/clock.rs` states the same rules).

Every firing site of a converted network (a QCFS module of mobilenet_v3.py / nanotrack_ban.py: its
threshold theta = |theta| + 1e-3, one per channel, as nets.export writes snn.threshold.<site>) is a
population of integrate-and-fire neurons on a global clock t = 0 .. T-1:

    V[-1] = v_init * theta;  V[t] = V[t-1] + I[t];  s[t] = V[t] >= theta;  V[t] -= s[t] * theta

and a spike carries theta (threshold balancing). The current I[t] of a layer is computed from the
spikes its inputs emitted at the same step t. Analog values exist only at the input (the crop drives
the stem as the same current every step: direct encoding) and at the readout. The rest, per step:

* a conv (+ folded BN) on spikes: I[t] = b + W * o[t] (the engine's event-driven accumulation);
* a residual add: the synaptic sum of the block's current and its input's spikes, I[t] = y[t] + o_in[t];
* an ON/OFF pair on a linear value y[t] (QCFS(signed=True)): two IF populations, one driven by y[t],
  one by -y[t], each reset by subtraction; the output is theta (s_on[t] - s_off[t]);
* the template pass: the template crop runs the same T steps; the head's template features are the
  conv_kernel pair's decoded counts K = theta (n_on - n_off) / T, fixed synaptic weights afterwards;
* the pixel-wise correlation: p[t] = K^T o_search[t] (a 1x1 conv whose filters are the template cells);
* the channel attention (CAModule): the gate of step t is computed from the running mean of the
  spatial means of p over steps 0..t, g[t] = sigmoid(fc2(relu(fc1(mean_{tau<=t} mean_yx p[tau])))),
  and a[t] = g[t] * p[t] (a per-channel synaptic gain; its products are MACs), or with burst neurons
  a[t] = g[t] P[t] - g[t-1] P[t-1] with P[t] = sum_{tau<=t} p[tau] (the pass ends at the ANN's value);
* a layer with no firing site after it that feeds another layer (p, a) hands its per-step current on;
* the readout: the prediction convs' currents averaged over the T steps (a non-firing integrator):
  cls = mean_t c[t], reg = exp(mean_t r[t]);
* a calibrated site (snn.gain.<site>, snn.bias.<site>, snn.potential.<site>: gain, bias and potential
  calibration, Li et al. 2021, models/train/calibrate.py): g_c I[t] + b_c at every step, V[-1] =
  v_init theta_c + p_c (an OFF population: driven by -(g_c I[t] + b_c), from v_init theta_c - p_c).

Everything here runs layer after layer over all T steps at once (each layer sees its whole input
train before the next starts). For a feed-forward network with these causal rules that gives the same
spikes as the step-by-step global clock (every step's current depends only on the same step's input
spikes and the layer's own past), while PyTorch batches the T steps of a layer in one conv.

`spike_fn` is the Heaviside step at >= with a surrogate gradient (a triangle of half-width theta)
for training through the T steps (hybrid conversion, Rathi et al. 2020).
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from mobilenet_v3 import QCFS


class SpikeFn(torch.autograd.Function):
    """H(v - theta) (fires at >=) with the triangle surrogate max(0, 1 - |v - theta| / theta) / theta."""

    @staticmethod
    def forward(ctx, v, th):
        ctx.save_for_backward(v, th)
        return (v >= th).to(v.dtype)

    @staticmethod
    def backward(ctx, g):
        v, th = ctx.saved_tensors
        s = torch.clamp(1 - (v - th).abs() / th, min=0) / th
        gv = g * s
        # d s / d theta = -d s / d v at fixed v; reduce to theta's shape
        gth = -gv
        while gth.dim() > th.dim():
            gth = gth.sum(0)
        for d in range(th.dim()):
            if th.shape[d] == 1 and gth.shape[d] != 1:
                gth = gth.sum(d, keepdim=True)
        return gv, gth


def threshold(q):
    """The site's thresholds, shaped [1, C, 1, 1] (or [1, 1, 1, 1] for one per layer): the shipped
    snn.threshold tensor when the loader set one (`q.snn_threshold`), else |theta| + 1e-3."""
    th = getattr(q, 'snn_threshold', None)
    if th is None:
        th = q.theta.abs() + 1e-3
    return th.reshape(1, -1, 1, 1)


def calibration(q):
    """The site's calibration for the time-stepped schedule (Li et al. 2021, models/train/calibrate.py),
    each shaped [1, C, 1, 1] or None when the model ships none: `gain`, scaling the site's input
    current, `bias`, a current added to it at every step (after the gain), and `potential`, added to
    its membranes' initial value (snn.gain.<site>, snn.bias.<site>, snn.potential.<site>). A signed
    site's OFF population gets the bias and the potential negated (it is driven by -(g I + b))."""
    g, b, p = (getattr(q, 'snn_' + k, None) for k in ('gain', 'bias', 'potential'))
    return tuple(None if v is None else v.reshape(1, -1, 1, 1) for v in (g, b, p))


class Stats:
    """Spikes per site and step over a pass (both populations of a pair; summed over the batch):
    `steps[site]` a list of T counts; `rates` the mean spikes per neuron and step of every site fired
    (the firing-rate regulariser's terms, differentiable)."""

    def __init__(self, edges=False):
        self.steps = {}
        self.rates = []
        # with edges=True, per site and step: neurons whose charged membrane lies within EDGE theta of
        # a firing edge (theta, or 0 for a take-back), where float32 sums in another order may flip a spike
        self.edges = {} if edges else None

    def add_edges(self, name, per_step):
        old = self.edges.get(name)
        self.edges[name] = per_step if old is None else [a + b for a, b in zip(old, per_step)]

    def add(self, name, spikes):
        self.rates.append(spikes.mean())
        per = spikes.detach().reshape(spikes.shape[0], -1).sum(1)
        old = self.steps.get(name)
        self.steps[name] = per if old is None else old + per


EDGE = 2e-6  # relative to theta: about 16 float32 ulps of a membrane near its threshold


def near_edge(v, th, down):
    """How many membranes `v` lie within EDGE theta of theta (or of 0 too, `down`: neurons that can fire -1)."""
    n = ((v - th).abs() <= EDGE * th).sum()
    if down:
        n = n + (v.abs() <= EDGE * th).sum()
    return int(n)


def rest(th, v_init, potential=None):
    """The membranes' initial value v_init * theta (+ the site's calibrated potential)."""
    return v_init * th if potential is None else v_init * th + potential


def if_steps(current, th, v_init, grad=False, potential=None, edges=None):
    """IF neurons over `current` [T, B, C, H, W] -> their spikes s [T, B, C, H, W] (0/1); `edges`, a list,
    gets each step's near_edge count."""
    v = rest(th, v_init, potential) + torch.zeros_like(current[0])
    out = []
    for t in range(current.shape[0]):
        v = v + current[t]
        if edges is not None:
            edges.append(near_edge(v.detach(), th, False))
        s = SpikeFn.apply(v, th) if grad else (v >= th).to(v.dtype)
        v = v - s * th
        out.append(s)
    return torch.stack(out)


def burst_steps(current, th, v_init, k, potential=None):
    """Burst spikes (Li and Zeng, IJCAI 2022), an experiment: IF neurons that may fire up to `k` spikes
    in a step, s = clamp(floor(V / theta), 0, k), V -= s theta (no surrogate gradient)."""
    v = rest(th, v_init, potential) + torch.zeros_like(current[0])
    out = []
    for t in range(current.shape[0]):
        v = v + current[t]
        s = torch.clamp(torch.floor(v / th), 0, k)
        v = v - s * th
        out.append(s)
    return torch.stack(out)


def memory_steps(current, th, v_init, signed, grad=False, potential=None, edges=None, take_back=0.0,
                 burst=1, levels=None):
    """Signed IF neurons with memory (Wang et al., IJCAI 2022) over `current` [T, B, ...] -> spikes in
    {-1, 0, 1}: fire +1 at V >= theta (V -= theta); fire -1 at V < 0 (V += theta) when the neuron has a
    spike to take back (net count > 0), or always for a signed value (`signed`: one neuron in place of
    an ON/OFF pair). From V = v_init theta the net count n tracks floor(v_init + sum I / theta)
    (clamped at 0 unless signed), one event per step. `take_back` = h > 0 (a study of
    conversion_study.py, not in the engine) takes back only at V < -h theta: a hysteresis band.
    `burst` 0: the burst neuron (`memory_burst_steps`, with `levels`); -1: the same, taking back at
    once."""
    if burst <= 0:
        return memory_burst_steps(current, th, v_init, signed, potential, burst == 0, edges, levels)
    v = rest(th, v_init, potential) + torch.zeros_like(current[0])
    n = torch.zeros_like(v)
    out = []
    for t in range(current.shape[0]):
        v = v + current[t]
        if edges is not None:
            edges.append(near_edge(v.detach(), th, True))
        up = SpikeFn.apply(v, th) if grad else (v >= th).to(v.dtype)
        down = (v < -take_back * th).to(v.dtype)  # retractions carry no surrogate gradient
        if not signed:
            down = down * (n > 0).to(v.dtype)
        s = up - down * (1 - up)
        v = v - s * th
        n = n + s
        out.append(s)
    return torch.stack(out)


def memory_burst_steps(current, th, v_init, signed, potential=None, defer=True, edges=None, levels=None):
    """IF neurons with burst spikes and a deferred take-back (the engine's `burst` neuron) over
    `current` [T, B, ...] -> signed spike counts per step. The neuron's target after step t is m(t) =
    clamp(floor(v_init + sum_{s<=t} I[s] / theta), lo(t), c(t)) with c(t) = floor(L (t + 1) / T) (L =
    `levels`, default T; c(T-1) = L) and lo = 0, or -c(t) for a signed value), i.e. floor(V / theta) = m - n from V = v_init theta + sum I - n theta. It emits k events
    (V -= k theta, n += k): before the last step only those that take |n| away from 0 (k = m - n
    where m is beyond n, on n's side of 0 or from n = 0; a spike is never taken back early), and at
    the last step k = m(T-1) - n, so that after it n = clamp(floor(v_init + sum I / theta), lo, L):
    the QCFS count at L levels of the summed current (the caller's theta is then the site's threshold
    times T / L: Clock.fire). The time-stepped counts are then the ANN's wherever
    the sites between are linear in the counts. `defer` False takes back at once (k = m - n at every
    step: exact tracking, about twice the events). No surrogate gradient. `edges`, a list, gets each
    step's count of charged membranes within EDGE theta of a multiple of theta (where float32 sums in
    another order may change k)."""
    T = current.shape[0]
    L = levels or T
    v = rest(th, v_init, potential) + torch.zeros_like(current[0])
    n = torch.zeros_like(v)
    out = []
    for t in range(T):
        v = v + current[t]
        if edges is not None:
            r = v.detach() / th
            edges.append(int(((r - torch.round(r)).abs() <= EDGE).sum()))
        hi = float(L if t + 1 == T else L * (t + 1) // T)
        lo = -hi if signed else 0.0
        k = torch.minimum(torch.maximum(torch.floor(v / th), lo - n), hi - n)
        if defer and t + 1 < T:
            k = torch.where(n > 0, k.clamp(min=0), torch.where(n < 0, k.clamp(max=0), k))
        v = v - k * th
        n = n + k
        out.append(k)
    return torch.stack(out)


class Clock:
    """The T-step schedule of one pass: fires QCFS sites as IF populations (ON/OFF pairs for signed
    ones), records spike counts, and knows the names of the sites (nets.all_sites)."""

    def __init__(self, T, v_init=0.5, grad=False, stats=None, names=None, memory=False, burst=1, readout_from=0,
                 take_back=0.0):
        self.T, self.v_init, self.grad = T, v_init, grad
        self.take_back = take_back  # memory_steps' hysteresis (a study; 0 = the engine's rule)
        self.stats = stats
        self.names = names or {}
        self.memory = memory
        self.burst = burst
        # the first step the readouts average (the model's snn.readout_from; clamped to the last step)
        self.readout_from = min(readout_from, T - 1)

    def fire(self, q, current):
        """The site `q` (a QCFS module) driven by `current` [T, B, ...] -> the output value theta * s.
        A calibrated site (`calibration`) scales the current of every step by its gain and adds its
        bias, and adds its potential to the initial membranes (negated for the OFF population of a
        pair)."""
        th = threshold(q)
        name = self.names.get(q, '?')
        gain, bias, pot = calibration(q)
        if gain is not None:
            current = current * gain
        if bias is not None:
            current = current + bias
        neg = None if pot is None else -pot
        track = self.stats is not None and self.stats.edges is not None
        e_on, e_off = ([] if track else None), ([] if track else None)
        if self.burst > 1 and not self.memory:
            if q.signed:
                s = (burst_steps(current, th, self.v_init, self.burst, pot)
                     - burst_steps(-current, th, self.v_init, self.burst, neg))
            else:
                s = burst_steps(current, th, self.v_init, self.burst, pot)
            if self.stats is not None:
                self.stats.add(name, s.abs())
            return th * s
        if self.memory:
            # burst neurons of the site's QCFS levels L (the module's; T without): a spike is
            # theta T / L, at most L / T a step on average
            L = q.levels if self.burst <= 0 else None
            if L and L != self.T:
                th = th * (self.T / L)
            s = memory_steps(current, th, self.v_init, q.signed, self.grad, pot, e_on, self.take_back,
                             self.burst, L)
            out, counted = th * s, s.abs()
        elif q.signed:
            on = if_steps(current, th, self.v_init, self.grad, pot, e_on)
            off = if_steps(-current, th, self.v_init, self.grad, neg, e_off)
            out, counted = th * (on - off), on + off
            if track:
                e_on = [a + b for a, b in zip(e_on, e_off)]
        else:
            s = if_steps(current, th, self.v_init, self.grad, pot, e_on)
            out, counted = th * s, s
        if self.stats is not None:
            self.stats.add(name, counted)
            if track:
                self.stats.add_edges(name, e_on)
        return out


def per_step(m, x):
    """A stateless module (conv, BN) applied to each step of x [T, B, ...]."""
    T, B = x.shape[:2]
    y = m(x.reshape(T * B, *x.shape[2:]))
    return y.reshape(T, B, *y.shape[1:])


def seq_steps(seq, x, clk, pairs=None):
    """An nn.Sequential over x [T, B, ...]: convs and BNs per step, QCFS modules fired; `pairs` (a
    ModuleList of ON/OFF pairs, nanotrack_ban.run_tower) fire after each depthwise conv."""
    i = 0
    for m in seq:
        if isinstance(m, QCFS):
            x = clk.fire(m, x)
        elif isinstance(m, nn.Identity):
            continue
        else:
            x = per_step(m, x)
            if pairs is not None and isinstance(m, nn.Conv2d) and m.groups > 1:
                x = clk.fire(pairs[i], x)
                i += 1
    return x


def backbone_steps(bb, x, clk):
    """mobilenet_v3.MobileNetV3Small (the student) on the crop x [B, 3, H, W] for T steps: the stem's
    current is the same every step (direct encoding); the blocks take spikes."""
    stem = bb.features[0]
    cur = stem[1](stem[0](x))
    o = clk.fire(stem[2], cur.unsqueeze(0).expand(clk.T, *cur.shape))
    for blk in bb.features[1:]:
        y = seq_steps(blk.conv, o, clk)
        if blk.residual:
            y = y + o
        o = clk.fire(blk.out, y) if isinstance(blk.out, QCFS) else y
    return o


def template_kernel(corr, zs, clk):
    """The template side of a PixelwiseXCorr: the conv_kernel pair's decoded counts [B, C, hz, wz]
    (over the steps from clk.readout_from on)."""
    k = per_step(corr.conv_kernel, zs)
    if isinstance(corr.q_kernel, QCFS):
        k = clk.fire(corr.q_kernel, k)
    return k[clk.readout_from:].mean(0)


def correlation_steps(corr, K, xs, clk):
    """conv_search (pair), the pixel-wise correlation with the template kernel K, the channel
    attention with the running-mean gate: a[t] [T, B, hz wz, H, W] (with burst neurons in its ending
    form, the engine's Clock::gated_change)."""
    s = per_step(corr.conv_search, xs)
    if isinstance(corr.q_search, QCFS):
        s = clk.fire(corr.q_search, s)
    T, B, C, H, W = s.shape
    k = K.flatten(2)  # [B, C, n]
    p = torch.einsum('bcn,tbchw->tbnhw', k, s)
    ca = corr.CA_layer
    m = p.mean((3, 4))  # [T, B, n]
    run = m.cumsum(0) / torch.arange(1, T + 1, dtype=m.dtype).view(T, 1, 1)
    g = torch.sigmoid(ca.fc2(torch.relu(ca.fc1(run.reshape(T * B, -1, 1, 1))))).reshape(T, B, -1, 1, 1)
    if clk.memory and clk.burst == 0:
        # burst neurons: the change of the gated cumulative input, g[t] P[t] - g[t-1] P[t-1], so the
        # pass's outputs sum to g[T-1] P[T-1] (the ANN's gate of the whole input times it)
        G = g * p.cumsum(0)
        return G - torch.cat([torch.zeros_like(G[:1]), G[:-1]])
    return p * g


def ban_steps(head, K, xs, clk):
    """nanotrack_ban.BanHead for T steps on the search spikes xs, template kernels K = (K_cls, K_reg):
    the readout (cls logits, reg distances) [B, 2, H, W], [B, 4, H, W]."""
    out = []
    for corr, tower, pairs, pred in ((head.corr_pw_cls, head.cls_pw_tower, head.cls_dw_q, head.cls_pred),
                                     (head.corr_pw_reg, head.bbox_pw_tower, head.bbox_dw_q, head.bbox_pred)):
        k = K[0] if corr is head.corr_pw_cls else K[1]
        a = correlation_steps(corr, k, xs, clk)
        y = seq_steps(tower, a, clk, pairs)
        out.append(per_step(pred, y)[clk.readout_from:].mean(0))
    return out[0], torch.exp(out[1])


def kernels_steps(head, zs, clk):
    return template_kernel(head.corr_pw_cls, zs, clk), template_kernel(head.corr_pw_reg, zs, clk)


def names_of(model):
    """{QCFS module: engine site name} (nets.all_sites) for the stats."""
    import nets
    mods = dict(model.named_modules())
    return {mods[q]: s for q, s in nets.all_sites(model).items()}


def track_steps(model, z, x, T, v_init=0.5, grad=False, stats=None, zm=None, xm=None, memory=False,
                template_grad=True, burst=1, readout_from=0, take_back=0.0):
    """One tracking step of a BAN model (compose_ban.BanModel or nets.build's ModelBuilder), time-stepped:
    the template pass and the search pass (each T steps), the fusion in front when the model has one
    (analog, on the frame: it sets the input current). `stats`: a (template, search) pair of Stats,
    or one for both; `template_grad=False` runs the template pass without gradients (its kernels are
    fixed synapses of the search pass); `readout_from`: the first step the readouts average. Returns
    (cls, reg)."""
    if hasattr(model, 'fusion') and zm is not None:
        z, _ = model.fusion(z, zm)
        x, _ = model.fusion(x, xm)
    sz, sx = stats if isinstance(stats, tuple) else (stats, stats)
    names = names_of(model)
    ck = Clock(T, v_init, grad and template_grad, sz, names, memory, burst, readout_from, take_back)
    with torch.set_grad_enabled(torch.is_grad_enabled() and template_grad):
        zs = backbone_steps(model.backbone, z, ck)
        K = kernels_steps(model.ban_head, zs, ck)
    cx = Clock(T, v_init, grad, sx, names, memory, burst, readout_from, take_back)
    xs = backbone_steps(model.backbone, x, cx)
    return ban_steps(model.ban_head, K, xs, cx)


class SteppedModel(nn.Module):
    """A BAN model behind pysot_ref's tracker interface (`template(z)`, `track(x) -> {cls, loc}`,
    `fusion`), run time-stepped for T steps per pass; `stats` collects the spikes of the last template
    and search passes (Stats)."""

    def __init__(self, model, T, v_init=0.5, memory=False, readout_from=0, burst=1):
        super().__init__()
        self.inner, self.T, self.v_init, self.memory = model, T, v_init, memory
        self.burst = burst  # Clock's: 0 with memory, the engine's burst neurons
        self.readout_from = readout_from
        self.names = names_of(model)
        self.edges = False  # True: the stats also count near-edge membranes (Stats(edges=True))
        self.stats = (Stats(), Stats())
        if hasattr(model, 'fusion'):
            self.fusion = model.fusion

    def template(self, z):
        self.stats = (Stats(self.edges), self.stats[1])
        ck = Clock(self.T, self.v_init, False, self.stats[0], self.names, self.memory, self.burst,
                   self.readout_from)
        self.K = kernels_steps(self.inner.ban_head, backbone_steps(self.inner.backbone, z, ck), ck)

    def track(self, x):
        self.stats = (self.stats[0], Stats(self.edges))
        cx = Clock(self.T, self.v_init, False, self.stats[1], self.names, self.memory, self.burst,
                   self.readout_from)
        cls, loc = ban_steps(self.inner.ban_head, self.K, backbone_steps(self.inner.backbone, x, cx), cx)
        return {'cls': cls, 'loc': loc}
