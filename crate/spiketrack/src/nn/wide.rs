//! Native SIMD at the host's width: [`host_wide!`] compiles a kernel three times on x86-64, as it
//! is (SSE2), for AVX2 and for AVX-512 (F, BW, VL: 16 lanes, mask registers), and picks the widest
//! the host has at run time. Every build runs each output element's operations in the same order
//! (a multiply, then an add; FMA is not enabled, and LLVM does not contract without it), so they
//! give the same bits as each other and as the simd128 build.

/// Defines `$vis fn $name(args) -> R` calling the `#[inline(always)]` body `$body(args)`, compiled
/// for AVX-512 or AVX2 when the host has it (x86-64 only); with `= $wide, else $narrow` the wide
/// builds call `$wide` and the others `$narrow` (two instances of one generic body).
macro_rules! host_wide {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) = $body:ident) => {
        host_wide!($(#[$m])* $vis fn $name($($a: $t),*) -> () = $body);
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) -> $r:ty = $body:ident) => {
        host_wide!($(#[$m])* $vis fn $name($($a: $t),*) -> $r = $body, else $body);
    };
    // `$wide` in the AVX2 / AVX-512 builds, `$narrow` elsewhere (e.g. a wider register tile)
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) = $wide:expr, else $narrow:expr) => {
        host_wide!($(#[$m])* $vis fn $name($($a: $t),*) -> () = $wide, else $narrow);
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) -> $r:ty = $wide:expr, else $narrow:expr) => {
        $(#[$m])*
        $vis fn $name($($a: $t),*) -> $r {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
                fn wide512($($a: $t),*) -> $r {
                    $wide($($a),*)
                }
                #[target_feature(enable = "avx2")]
                fn wide($($a: $t),*) -> $r {
                    $wide($($a),*)
                }
                if $crate::nn::wide::has_avx512() {
                    // SAFETY: the host has AVX-512 (F, BW, VL).
                    return unsafe { wide512($($a),*) };
                }
                if $crate::nn::wide::has_avx2() {
                    // SAFETY: the host has AVX2.
                    return unsafe { wide($($a),*) };
                }
            }
            $narrow($($a),*)
        }
    };
}

pub(crate) use host_wide;

/// Whether [`host_wide!`]'s AVX-512 build (F, BW, VL) runs on this host.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
        && std::arch::is_x86_feature_detected!("avx512bw")
        && std::arch::is_x86_feature_detected!("avx512vl")
}

/// Whether [`host_wide!`]'s AVX2 build runs on this host.
#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// The SIMD build [`host_wide!`] kernels run on this host: `avx512`, `avx2` or `sse2` natively on
/// x86-64, `simd128` in wasm with SIMD, else `scalar`.
pub fn host_simd() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if has_avx512() {
            return "avx512";
        }
        if has_avx2() {
            return "avx2";
        }
        "sse2"
    }
    #[cfg(all(target_arch = "wasm32", target_feature = "simd128"))]
    {
        "simd128"
    }
    #[cfg(not(any(
        target_arch = "x86_64",
        all(target_arch = "wasm32", target_feature = "simd128")
    )))]
    {
        "scalar"
    }
}
