//! The spike-list helpers of the blocked neuron steps: a block's event flags appended, by sign, to
//! the ON and OFF index lists.

/// Neurons charged per block of [`step_population`] and [`signed_blocks`] (a power of two:
/// [`append_events`]).
///
/// [`step_population`]: crate::snn::neuron::step_population
/// [`signed_blocks`]: crate::snn::population
pub(super) const BLOCK: usize = 256;

/// Appends `base + j` to `on` for each flag `flags[j] = +1` and to `off` for each `-1`, in ascending
/// order, through the block buffers `bufs` (`flags.len() <= BLOCK`; flags past `BLOCK` are
/// ignored). Per 64 flags, a bit mask of each sign (a vector compare and a byte mask where the
/// host has one), then one store per set bit. (A converted network's neurons fire about once in
/// three steps, so nearly every word holds events, and a branch per event on its sign mispredicts.)
#[inline(always)]
pub(super) fn append_events(
    flags: &[i8],
    base: usize,
    bufs: &mut [[u32; BLOCK]; 2],
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) {
    let (mut a, mut b) = (0usize, 0usize);
    for (k, word) in flags.chunks(64).take(BLOCK / 64).enumerate() {
        let (mut up, mut down) = match <&[i8; 64]>::try_from(word) {
            Ok(w) => sign_masks(w),
            Err(_) => {
                let mut w = [0i8; 64];
                w[..word.len()].copy_from_slice(word);
                sign_masks(&w)
            }
        };
        let o = base + 64 * k;
        // at most BLOCK events per list: the mask only lets the compiler drop the bounds check
        while up != 0 {
            bufs[0][a & (BLOCK - 1)] = (o + up.trailing_zeros() as usize) as u32;
            a += 1;
            up &= up - 1;
        }
        while down != 0 {
            bufs[1][b & (BLOCK - 1)] = (o + down.trailing_zeros() as usize) as u32;
            b += 1;
            down &= down - 1;
        }
    }
    on.extend_from_slice(&bufs[0][..a.min(BLOCK)]);
    off.extend_from_slice(&bufs[1][..b.min(BLOCK)]);
}

/// [`append_events`] for a block with bursts: `base + j` appended `|ks[j]|` times, to `on` for
/// `ks[j] > 0` and to `off` for `ks[j] < 0` (`flags[j]` its sign), in ascending order. Only the set
/// bits of each 64 flags' masks are visited. Each list grows once per block by its events, `sum
/// max(+-k, 0)`, plus [`SPLAT`] slots of slack, so that a burst of up to [`SPLAT`] is one
/// fixed-width store of its index (a vector store where the host has one) and the cursor then
/// moves by `|k|`; the slack is cut off at the end (a longer burst is a fill of its own length).
#[inline(always)]
pub(super) fn append_counts(
    ks: &[i32],
    flags: &[i8],
    base: usize,
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) {
    let (mut n_on, mut n_off) = (0usize, 0usize);
    for &k in ks {
        n_on += k.max(0) as usize;
        n_off += k.min(0).unsigned_abs() as usize;
    }
    let (a0, b0) = (on.len(), off.len());
    on.resize(a0 + n_on + SPLAT, 0);
    off.resize(b0 + n_off + SPLAT, 0);
    let (mut a, mut b) = (a0, b0);
    for (k, word) in flags.chunks(64).enumerate() {
        let (up, down) = match <&[i8; 64]>::try_from(word) {
            Ok(w) => sign_masks(w),
            Err(_) => {
                let mut w = [0i8; 64];
                w[..word.len()].copy_from_slice(word);
                sign_masks(&w)
            }
        };
        for (mut bits, list, at) in [(up, &mut *on, &mut a), (down, &mut *off, &mut b)] {
            while bits != 0 {
                let j = 64 * k + bits.trailing_zeros() as usize;
                let times = ks.get(j).map_or(0, |c| c.unsigned_abs() as usize);
                let idx = (base + j) as u32;
                if times <= SPLAT {
                    if let Some(dst) = list.get_mut(*at..*at + SPLAT) {
                        dst.copy_from_slice(&[idx; SPLAT]);
                    }
                } else if let Some(dst) = list.get_mut(*at..*at + times) {
                    dst.fill(idx);
                }
                *at += times;
                bits &= bits - 1;
            }
        }
    }
    on.truncate(a);
    off.truncate(b);
}

/// The fixed width of one burst's store in [`append_counts`].
const SPLAT: usize = 8;

/// The event lists of a population stepped in parts (one per thread), appended in the parts'
/// order: the lists of one pass. Returns the number of events appended.
pub(super) fn append_parts(
    lists: Vec<(Vec<u32>, Vec<u32>)>,
    on: &mut Vec<u32>,
    off: &mut Vec<u32>,
) -> u64 {
    let before = on.len() + off.len();
    for (a, b) in lists {
        on.extend_from_slice(&a);
        off.extend_from_slice(&b);
    }
    (on.len() + off.len() - before) as u64
}

/// The masks of the flags `> 0` and `< 0` among 64 (bit `j` for flag `j`): per 16 flags two
/// compares and two `i8x16.bitmask` (LLVM leaves the plain loop scalar in wasm).
#[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
#[inline(always)]
fn sign_masks(w: &[i8; 64]) -> (u64, u64) {
    use core::arch::wasm32::{i8x16_bitmask, i8x16_gt, i8x16_lt, i8x16_splat, v128, v128_load};
    let (mut up, mut down) = (0u64, 0u64);
    let zero = i8x16_splat(0);
    for (q, chunk) in w.chunks_exact(16).enumerate() {
        // SAFETY: 16 bytes read from a 16-byte chunk (v128_load has no alignment requirement)
        let v = unsafe { v128_load(chunk.as_ptr().cast::<v128>()) };
        up |= (i8x16_bitmask(i8x16_gt(v, zero)) as u64) << (16 * q);
        down |= (i8x16_bitmask(i8x16_lt(v, zero)) as u64) << (16 * q);
    }
    (up, down)
}

/// The masks of the flags `> 0` and `< 0` among 64 (bit `j` for flag `j`).
#[cfg(not(all(target_arch = "wasm32", target_feature = "simd128")))]
#[inline(always)]
fn sign_masks(w: &[i8; 64]) -> (u64, u64) {
    let (mut up, mut down) = (0u64, 0u64);
    for (j, &f) in w.iter().enumerate() {
        up |= ((f > 0) as u64) << j;
        down |= ((f < 0) as u64) << j;
    }
    (up, down)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The event lists of a block of flags are the plain filter of its indices by sign.
        #[test]
        fn events_are_the_flags_filtered_by_sign(
            flags in proptest::collection::vec(-1i8..=1, 0..=BLOCK), base in 0usize..10_000,
        ) {
            let (mut on, mut off) = (vec![7], Vec::new());
            append_events(&flags, base, &mut [[0; BLOCK]; 2], &mut on, &mut off);
            let of = |s: i8| flags.iter().enumerate().filter(move |&(_, &f)| f == s).map(|(j, _)| (base + j) as u32);
            prop_assert_eq!(on, std::iter::once(7).chain(of(1)).collect::<Vec<_>>());
            prop_assert_eq!(off, of(-1).collect::<Vec<_>>());
        }

        /// The event lists of a block of bursts: each index `|k|` times, by sign, in ascending
        /// order, after what the lists held (bursts longer than the fixed-width store included).
        #[test]
        fn burst_events_are_each_index_repeated_by_its_count(
            ks in proptest::collection::vec(-20i32..=20, 0..=BLOCK), base in 0usize..10_000,
        ) {
            let flags: Vec<i8> = ks.iter().map(|&k| k.signum() as i8).collect();
            let (mut on, mut off) = (vec![7, 9], vec![3]);
            append_counts(&ks, &flags, base, &mut on, &mut off);
            let of = |pos: bool| {
                ks.iter()
                    .enumerate()
                    .filter(move |&(_, &k)| if pos { k > 0 } else { k < 0 })
                    .flat_map(move |(j, &k)| std::iter::repeat_n((base + j) as u32, k.unsigned_abs() as usize))
            };
            prop_assert_eq!(on, [7, 9].into_iter().chain(of(true)).collect::<Vec<_>>());
            prop_assert_eq!(off, std::iter::once(3).chain(of(false)).collect::<Vec<_>>());
        }
    }
}
