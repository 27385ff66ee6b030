//! Dense matrix products: the register-tiled kernel behind the convolutions and the fusion's
//! attention (one definition, vectorised for SSE, AVX2 or AVX-512 natively and simd128 in wasm).

use crate::nn::wide::host_wide;

/// Output channels per register tile of [`gemm_acc`].
const MR: usize = 4;
/// Output positions per register tile of [`gemm_acc`] in the 4-lane builds (two vectors per
/// channel: SSE or simd128). (Measured with `benches/kernels.rs`: 6 x 8 and 4 x 12 tiles stop
/// vectorising and run 5-10x slower.)
const NR: usize = 8;
/// Output positions per register tile in the AVX2 and AVX-512 builds: 16, so that the tile holds
/// 8 independent 8-lane sums (or 4 of 16 lanes), enough to hide the add's latency; with 8 columns
/// the 4 sums of one `k` waited for each other's adds (on this project's AMD EPYC host the
/// ANN's frame was about 1.2x slower).
#[cfg(target_arch = "x86_64")]
const NR_WIDE: usize = 16;

/// `out[o, i] += sum_k w[o, k] * col[k, i]` (`out: [m, n]`, `w: [m, k]`, `col: [k, n]`, row-major).
///
/// Register-tiled: `MR x NR` accumulators stay in registers while `k` runs, fed by packed panels
/// (`NR` columns of `col` contiguous per `k`; `MR` weights contiguous per `k`), so each tile
/// reads `k (MR + NR)` floats for `k MR NR` multiply-adds instead of streaming the output rows once
/// per `k`. The fixed-size inner loops vectorise to 4-lane SSE natively and to wasm simd128.
/// Inlined into its callers: as a call of its own it ran 2x slower under V8 on large `n`.
///
/// The output rows are computed in parts, one per thread ([`crate::par`]): each element's sum is
/// the same `k`-ordered sum whichever rows share its tile, so the bits do not depend on the split.
#[inline]
pub(crate) fn gemm_acc(out: &mut [f32], w: &[f32], col: &[f32], m: usize, k: usize, n: usize) {
    if m == 0 || n == 0 || k == 0 || out.len() < m * n || w.len() < m * k || col.len() < k * n {
        return;
    }
    crate::par::for_parts(&mut out[..m * n], n, m * n * k, |o0, part| {
        let rows = part.len() / n;
        gemm_wide(part, &w[o0 * k..(o0 + rows) * k], col, rows, k, n)
    });
}

host_wide!(
    /// [`gemm_acc`] in the calling thread, at the host's width: [`NR_WIDE`]-column tiles in the
    /// AVX2 / AVX-512 builds, [`NR`] in the others; every build computes each element as the same
    /// `k`-ordered sum, so they give the same bits.
    fn gemm_wide(out: &mut [f32], w: &[f32], col: &[f32], m: usize, k: usize, n: usize) =
        gemm_rows::<NR_WIDE>, else gemm_rows::<NR>
);

/// [`gemm_acc`] in the calling thread with `C`-column register tiles.
#[inline(always)]
fn gemm_rows<const C: usize>(
    out: &mut [f32],
    w: &[f32],
    col: &[f32],
    m: usize,
    k: usize,
    n: usize,
) {
    let mb = m.div_ceil(MR);
    // weights packed as [mb][k][MR], zero rows past m
    let mut wp = vec![0f32; mb * k * MR];
    for o in 0..m {
        let (b, r) = (o / MR, o % MR);
        for (kk, &v) in w[o * k..(o + 1) * k].iter().enumerate() {
            wp[(b * k + kk) * MR + r] = v;
        }
    }
    let mut cp = vec![0f32; k * C];
    let mut i0 = 0;
    while i0 < n {
        let nr = C.min(n - i0);
        // the column panel [k][C], zero-padded past n
        for kk in 0..k {
            let src = &col[kk * n + i0..kk * n + i0 + nr];
            let dst = &mut cp[kk * C..kk * C + C];
            dst[..nr].copy_from_slice(src);
            dst[nr..].fill(0.0);
        }
        for b in 0..mb {
            let acc = tile::<C>(&wp[b * k * MR..(b + 1) * k * MR], &cp);
            for (r, a) in acc.iter().enumerate() {
                let o = b * MR + r;
                if o >= m {
                    break;
                }
                for (y, v) in out[o * n + i0..o * n + i0 + nr].iter_mut().zip(a) {
                    *y += v;
                }
            }
        }
        i0 += C;
    }
}

/// One `MR x C` register tile: `acc[r][j] = sum_k wb[k][r] cp[k][j]` over packed panels, each
/// accumulator updated as `acc + w * c` in `k` order (no FMA, the same value on every target).
///
/// Portable code that LLVM vectorises at the build's width natively. Under wasm simd128 the tile is written
/// with `f32x4` intrinsics instead: LLVM's vectoriser kept this loop scalar in the wasm-bindgen build
/// (12 SIMD instructions in its `gemm_acc` against 68 in the WASI build of the same source), which
/// made the browser's network 2-4x slower than the WASI one.
#[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
#[inline(always)]
fn tile<const C: usize>(wb: &[f32], cp: &[f32]) -> [[f32; C]; MR] {
    let mut acc = [[0f32; C]; MR];
    for (wk, ck) in wb.chunks_exact(MR).zip(cp.chunks_exact(C)) {
        for r in 0..MR {
            let wr = wk[r];
            for j in 0..C {
                acc[r][j] += wr * ck[j];
            }
        }
    }
    acc
}

/// [`tile`] with wasm simd128 intrinsics: two `f32x4` accumulators per output channel.
#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
#[inline(always)]
fn tile<const C: usize>(wb: &[f32], cp: &[f32]) -> [[f32; NR]; MR] {
    use core::arch::wasm32::{f32x4, f32x4_add, f32x4_extract_lane, f32x4_mul, f32x4_splat, v128};
    const _: () = assert!(
        NR == 8,
        "the simd128 tile holds NR = 8 columns as two f32x4"
    );
    const { assert!(C == NR, "the simd128 tile is NR columns wide") };
    let load = |s: &[f32]| f32x4(s[0], s[1], s[2], s[3]);
    let mut acc = [[f32x4_splat(0.0); 2]; MR];
    for (wk, ck) in wb.chunks_exact(MR).zip(cp.chunks_exact(NR)) {
        let (c0, c1) = (load(&ck[0..4]), load(&ck[4..8]));
        for (a, &w) in acc.iter_mut().zip(wk) {
            let w = f32x4_splat(w);
            a[0] = f32x4_add(a[0], f32x4_mul(w, c0));
            a[1] = f32x4_add(a[1], f32x4_mul(w, c1));
        }
    }
    let lanes = |v: v128| {
        [
            f32x4_extract_lane::<0>(v),
            f32x4_extract_lane::<1>(v),
            f32x4_extract_lane::<2>(v),
            f32x4_extract_lane::<3>(v),
        ]
    };
    acc.map(|[a0, a1]| {
        let (l0, l1) = (lanes(a0), lanes(a1));
        [l0[0], l0[1], l0[2], l0[3], l1[0], l1[1], l1[2], l1[3]]
    })
}

/// `a b` for row-major `a: [n, k]` and `b: [k, m]`, plus `bias[j]` on every row when given.
///
/// ```
/// use spiketrack::nn::gemm::matmul;
/// let a = [1.0, 2.0, 3.0, 4.0]; // [[1, 2], [3, 4]]
/// let b = [5.0, 6.0, 7.0, 8.0]; // [[5, 6], [7, 8]]
/// assert_eq!(matmul(&a, &b, 2, 2, 2, Some(&[0.5, 0.0])), vec![19.5, 22.0, 43.5, 50.0]);
/// ```
pub fn matmul(
    a: &[f32],
    b: &[f32],
    n: usize,
    k: usize,
    m: usize,
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let mut out = vec![0f32; n * m];
    if let Some(bias) = bias {
        for row in out.chunks_exact_mut(m.max(1)) {
            row.copy_from_slice(&bias[..m]);
        }
    }
    gemm_acc(&mut out, &a[..n * k], &b[..k * m], n, k, m);
    out
}

/// The transpose of a row-major `[n, m]` matrix (`[m, n]`).
pub fn transpose(a: &[f32], n: usize, m: usize) -> Vec<f32> {
    let mut t = vec![0f32; n * m];
    for (i, row) in a.chunks_exact(m.max(1)).take(n).enumerate() {
        for (j, &v) in row.iter().enumerate() {
            t[j * n + i] = v;
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The wide builds' 16-column tiles and the 8-column tiles of the 4-lane builds give the same
    /// bits (each element the same `k`-ordered sum), on shapes with partial tiles of both.
    #[test]
    fn tile_widths_give_the_same_bits() {
        let mut r = 0x9e3779b97f4a7c15u64;
        let mut next = || {
            r ^= r << 13;
            r ^= r >> 7;
            r ^= r << 17;
            (r % 20_000) as f32 / 1000.0 - 10.0
        };
        for (m, k, n) in [
            (1, 1, 1),
            (5, 27, 37),
            (16, 27, 1000),
            (7, 96, 33),
            (96, 576, 64),
        ] {
            let w: Vec<f32> = (0..m * k).map(|_| next()).collect();
            let col: Vec<f32> = (0..k * n).map(|_| next()).collect();
            let start: Vec<f32> = (0..m * n).map(|_| next()).collect();
            let (mut narrow, mut wide) = (start.clone(), start.clone());
            gemm_rows::<NR>(&mut narrow, &w, &col, m, k, n);
            gemm_wide(&mut wide, &w, &col, m, k, n);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&narrow), bits(&wide), "m {m} k {k} n {n}");
            #[cfg(target_arch = "x86_64")]
            {
                let mut wide16 = start.clone();
                gemm_rows::<NR_WIDE>(&mut wide16, &w, &col, m, k, n);
                assert_eq!(bits(&narrow), bits(&wide16), "m {m} k {k} n {n}");
            }
        }
    }

    proptest! {
        #[test]
        fn matmul_is_the_triple_loop(n in 1usize..20, k in 1usize..20, m in 1usize..20, seed in any::<u64>()) {
            let mut r = seed | 1;
            let mut next = || { r ^= r << 13; r ^= r >> 7; r ^= r << 17; (r % 2000) as f32 / 1000.0 - 1.0 };
            let a: Vec<f32> = (0..n * k).map(|_| next()).collect();
            let b: Vec<f32> = (0..k * m).map(|_| next()).collect();
            let bias: Vec<f32> = (0..m).map(|_| next()).collect();
            let got = matmul(&a, &b, n, k, m, Some(&bias));
            for i in 0..n { for j in 0..m {
                let want: f64 = bias[j] as f64 + (0..k).map(|t| a[i * k + t] as f64 * b[t * m + j] as f64).sum::<f64>();
                prop_assert!((got[i * m + j] as f64 - want).abs() < 1e-4, "{} vs {}", got[i * m + j], want);
            }}
            let t = transpose(&a, n, k);
            for i in 0..n { for j in 0..k { prop_assert_eq!(t[j * n + i], a[i * k + j]); } }
        }
    }
}
