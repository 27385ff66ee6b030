//! Native SIMD at the host's width: [`host_wide!`] compiles a kernel twice on x86-64, as it is
//! (SSE2) and for AVX2, and picks the AVX2 build at run time when the host has it. Both builds run
//! each output element's operations in the same order (a multiply, then an add; FMA is not
//! enabled, and LLVM does not contract without it), so they give the same bits as each other and as
//! the simd128 build.

/// Defines `$vis fn $name(args) -> R` calling the `#[inline(always)]` body `$body(args)`, compiled
/// for AVX2 when the host has it (x86-64 only).
macro_rules! host_wide {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) = $body:ident) => {
        host_wide!($(#[$m])* $vis fn $name($($a: $t),*) -> () = $body);
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) -> $r:ty = $body:ident) => {
        $(#[$m])*
        $vis fn $name($($a: $t),*) -> $r {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn wide($($a: $t),*) -> $r {
                    $body($($a),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the host has AVX2.
                    return unsafe { wide($($a),*) };
                }
            }
            $body($($a),*)
        }
    };
}

pub(crate) use host_wide;
