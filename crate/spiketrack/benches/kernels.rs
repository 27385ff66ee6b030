//! Throughput of the convolution kernels on the default model's layer shapes (a micro-benchmark,
//! not a test): median time per call and GMAC/s. Native: `cargo bench -p spiketrack --bench kernels`;
//! WASI (simd128): `bash tests/bench/stages.sh`.
use ndarray::{Array1, Array3, Array4};
use spiketrack::nn::Conv2d;
use std::time::Instant;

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
}
