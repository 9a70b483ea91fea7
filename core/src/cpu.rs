//! Hot loops compiled for the CPU they run on.
//!
//! The release binary is built for baseline x86-64, so that it runs on every cell computer,
//! AVX2 or not (a `-C target-cpu=x86-64-v3` binary stops with an illegal instruction on the
//! ones without). A few loops over every pixel vectorise well enough that AVX2's twice-as-wide
//! vectors matter; [`avx2_dispatch!`] compiles such a loop a second time with AVX2 enabled and
//! picks that build at run time where the CPU has it (`is_x86_feature_detected!`, which the
//! standard library caches after its first call).
//!
//! Both builds do the same operations lane by lane in the same order: Rust does not contract a
//! multiply and an add into an FMA unless asked, and AVX2 alone does not add FMA. So a loop's
//! result is the same to the bit on either build, and each such loop's unit test holds the
//! baseline build (the `…_body` function) to the dispatched one.

/// Defines `fn $name(args) -> ret` (with the visibility given), which runs `$body(args)` compiled for AVX2 when the CPU has
/// it and as built otherwise, and `fn $body(args) -> ret` from the block: the loop itself,
/// `#[inline(always)]` so that each build inlines it, and called directly the baseline build
/// (which the tests hold the dispatched one to). The signature is written once. Generic
/// parameters take one trait bound each.
///
/// ```text
/// robocal_core::avx2_dispatch! {
///     /// Doubles every value.
///     fn double(v: &[f32]) -> Vec<f32> as double_body {
///         v.iter().map(|x| 2.0 * x).collect()
///     }
/// }
/// ```
#[macro_export]
macro_rules! avx2_dispatch {
    (
        $(#[$meta:meta])*
        $vis:vis fn $name:ident $(<$($g:ident: $bound:path),*>)? ($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty
            as $body:ident $block:block
    ) => {
        $(#[$meta])*
        $vis fn $name $(<$($g: $bound),*>)? ($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2 $(<$($g: $bound),*>)? ($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: `avx2` needs AVX2, which the CPU has (checked just above).
                    return unsafe { avx2($($arg),*) };
                }
            }
            $body($($arg),*)
        }

        #[doc = concat!("[`", stringify!($name), "`] itself, inlined into each instruction set's build; called directly, the baseline build.")]
        #[inline(always)]
        $vis fn $body $(<$($g: $bound),*>)? ($($arg: $ty),*) -> $ret $block
    };
}
