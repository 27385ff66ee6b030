//! Throughput of the convolution kernels on the default model's layer shapes (a micro-benchmark,
//! not a test): median time per call and GMAC/s; then, per step of the time-stepped clock, the
//! event-driven accumulation of a step's spikes (`snn::synapse::accumulate`) against the dense
//! per-step GEMM of the same step (`accumulate_dense`) at several firing rates; then the neuron
//! steps (burst, memory and signed neurons with their event lists) per neuron, on populations that
//! fit the cache and on one of the stem's size. Native:
//! `cargo bench -p spiketrack --bench kernels`; WASI (simd128): `bash tests/bench/stages.sh`.
use ndarray::{Array1, Array3, Array4};
use spiketrack::nn::Conv2d;
use spiketrack::snn::neuron::{step_burst, step_memory, step_signed, BurstStep};
use spiketrack::snn::synapse::{accumulate, accumulate_dense, Layout, StepSpikes};
use std::time::Instant;

/// One step of a population: `(current, step, on, off)`.
type NeuronStep<'a> = dyn FnMut(&[f32], usize, &mut Vec<u32>, &mut Vec<u32>) + 'a;

/// Median seconds of `f` over `reps` calls after 3 warm-up calls.
fn median_time(reps: usize, t0: Instant, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut ts = Vec::with_capacity(reps);
    for _ in 0..reps {
        let a = t0.elapsed().as_secs_f64();
        f();
        ts.push(t0.elapsed().as_secs_f64() - a);
    }
    ts.sort_by(f64::total_cmp);
    ts[ts.len() / 2]
}

/// One step's spikes of a `c x h x h` population firing at `rate` (half of them OFF), `[H, W, C]`.
fn spikes(c: usize, h: usize, rate: f64) -> StepSpikes {
    let mut r = 0x2545f4914f6cdd1du64;
    let (mut on, mut off) = (Vec::new(), Vec::new());
    for i in 0..(c * h * h) as u32 {
        r ^= r << 13;
        r ^= r >> 7;
        r ^= r << 17;
        let u = (r % 1_000_000) as f64 / 1e6;
        if u < rate / 2.0 {
            on.push(i);
        } else if u < rate {
            off.push(i);
        }
    }
    StepSpikes {
        c,
        h,
        w: h,
        layout: Layout::Hwc,
        on,
        off,
        scale: vec![0.7; c],
        counts: None,
    }
}

fn main() {
    // (name, cin, cout, k, stride, groups, h)
    let shapes = [
        ("stem 3->16 k3 s2 @255", 3, 16, 3, 2, 1, 255),
        ("pw 16->72 @64", 16, 72, 1, 1, 1, 64),
        ("dw 72 k3 s2 @64", 72, 72, 3, 2, 72, 64),
        ("pw 72->24 @32", 72, 24, 1, 1, 1, 32),
        ("pw 24->88 @32", 24, 88, 1, 1, 1, 32),
        ("dw 88 k3 @32", 88, 88, 3, 1, 88, 32),
        ("pw 40->240 @16", 40, 240, 1, 1, 1, 16),
        ("dw 240 k5 @16", 240, 240, 5, 1, 240, 16),
        ("pw 240->40 @16", 240, 40, 1, 1, 1, 16),
        ("pw 64->96 @16", 64, 96, 1, 1, 1, 16),
        ("pw 96->96 @16", 96, 96, 1, 1, 1, 16),
        ("dw 96 k3 @16", 96, 96, 3, 1, 96, 16),
    ];
    let t0 = Instant::now();
    for (name, ci, co, k, s, g, h) in shapes {
        let w = Array4::from_shape_fn((co, ci / g, k, k), |(a, b, c, d)| {
            ((a * 7 + b * 3 + c + d) % 11) as f32 * 0.01
        });
        let conv = Conv2d::new(w, Some(Array1::zeros(co)), s, (k - 1) / 2, 1, g).unwrap();
        let x = Array3::from_shape_fn((ci, h, h), |(a, b, c)| ((a + b * 5 + c) % 13) as f32 * 0.1);
        let macs = conv.macs(h, h);
        let reps = (200_000_000 / macs.max(1)).clamp(5, 2000) as usize;
        for _ in 0..3 {
            std::hint::black_box(conv.forward(&x).unwrap());
        }
        let mut ts = Vec::new();
        for _ in 0..reps {
            let a = t0.elapsed().as_secs_f64();
            std::hint::black_box(conv.forward(&x).unwrap());
            ts.push(t0.elapsed().as_secs_f64() - a);
        }
        ts.sort_by(f64::total_cmp);
        let med = ts[ts.len() / 2];
        println!(
            "{name:24} {:8.3} ms {:6.2} GMAC/s  ({} MACs)",
            med * 1e3,
            macs as f64 / med / 1e9,
            macs
        );
    }
    println!("\nper step on the clock: event-driven accumulation vs the dense per-step GEMM");
    for (name, ci, co, k, s, g, h) in shapes {
        if g != 1 {
            continue; // depthwise convs run densely plane by plane on the clock (snn::synapse)
        }
        let w = Array4::from_shape_fn((co, ci / g, k, k), |(a, b, c, d)| {
            ((a * 7 + b * 3 + c + d) % 11) as f32 * 0.01
        });
        let conv = Conv2d::new(w, Some(Array1::zeros(co)), s, (k - 1) / 2, 1, g).unwrap();
        for rate in [0.02, 0.05, 0.1, 0.2] {
            let sp = spikes(ci, h, rate);
            let reps = 200;
            let mut acs = 0;
            let te = median_time(reps, t0, || {
                let (cur, a) = accumulate(&conv, &sp).unwrap();
                acs = a;
                std::hint::black_box(cur);
            });
            let td = median_time(reps.min(50), t0, || {
                std::hint::black_box(accumulate_dense(&conv, &sp).unwrap());
            });
            println!(
                "{name:24} rate {rate:4.2}: events {:8.3} ms ({:6.2} G AC/s) | dense {:8.3} ms | dense / events {:5.1}x",
                te * 1e3,
                acs as f64 / te / 1e9,
                td * 1e3,
                td / te
            );
        }
    }
    println!("\nneuron steps on the clock (T = 8 steps, the currents of a site firing about 0.35 a step)");
    for n in [16 * 1024, 262_144] {
        let mut r = 0x9e3779b97f4a7c15u64;
        let mut next = move || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            (r % 10_000) as f32 / 10_000.0
        };
        let steps = 8;
        let cur: Vec<Vec<f32>> = (0..steps)
            .map(|_| (0..n).map(|_| (next() - 0.3) * 1.2).collect())
            .collect();
        let thr = vec![1.0f32; n];
        let per = |f: &mut NeuronStep| {
            let (mut on, mut off) = (Vec::new(), Vec::new());
            let t = median_time(21, t0, || {
                for (t, c) in cur.iter().enumerate() {
                    on.clear();
                    off.clear();
                    f(c, t, &mut on, &mut off);
                }
            });
            t / (steps * n) as f64 * 1e9
        };
        let (mut v, mut k) = (vec![0.5f32; n], vec![0i32; n]);
        let burst = per(&mut |c, t, on, off| {
            if t == 0 {
                v.fill(0.5);
                k.fill(0);
            }
            step_burst(
                &mut v,
                &mut k,
                c,
                &thr,
                BurstStep::at(t, steps, true),
                on,
                off,
            );
        });
        // the default's sites: L = 2 T levels (bursts of up to 2 a step on average), thresholds
        // theta T / L
        let half = vec![0.5f32; n];
        let burst_2t = per(&mut |c, t, on, off| {
            if t == 0 {
                v.fill(0.25);
                k.fill(0);
            }
            let step = BurstStep {
                t,
                steps,
                levels: 2 * steps,
                signed: true,
            };
            step_burst(&mut v, &mut k, c, &half, step, on, off);
        });
        let memory = per(&mut |c, t, on, off| {
            if t == 0 {
                v.fill(0.5);
                k.fill(0);
            }
            step_memory(&mut v, &mut k, c, &thr, on, off);
        });
        let signed = per(&mut |c, t, on, off| {
            if t == 0 {
                v.fill(0.5);
            }
            step_signed(&mut v, c, &thr, on, off);
        });
        println!(
            "{n:8} neurons: burst (signed) {burst:5.2} ns | burst at L = 2T {burst_2t:5.2} ns | memory {memory:5.2} ns | signed {signed:5.2} ns a neuron and step"
        );
    }
}
