//! Which vector unit runs the column kernels. The kernels are written once, generic over the
//! block size, and compiled here a second and third time with `#[target_feature]` for AVX2
//! and AVX-512F; [`VectorUnit::detected`] picks the widest the processor has (x86-64 with
//! `std`, where the detection lives; elsewhere always [`VectorUnit::Baseline`]). Every
//! output is still `acc = 0; acc += w·x` in the reference's order with separate multiplies
//! and adds (Rust never fuses them), so the bits are the same on every unit.

#[cfg(all(feature = "std", target_arch = "x86_64"))]
use super::{ColumnNet, StepInput, GROUP};

/// A vector unit the column kernels can be compiled for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VectorUnit {
    /// The target's baseline (SSE2 on x86-64, NEON on AArch64, scalar on Cortex-M).
    Baseline,
    /// 256-bit AVX2 (x86-64).
    Avx2,
    /// 512-bit AVX-512F (x86-64).
    Avx512,
}

impl VectorUnit {
    /// Every unit, narrowest first.
    pub const ALL: [VectorUnit; 3] = [VectorUnit::Baseline, VectorUnit::Avx2, VectorUnit::Avx512];

    /// The widest unit this processor has (the answer is cached by `std` after the first call).
    pub fn detected() -> Self {
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return VectorUnit::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return VectorUnit::Avx2;
            }
        }
        VectorUnit::Baseline
    }

    /// `self` when this processor has it, else [`VectorUnit::Baseline`].
    pub fn available(self) -> Self {
        match (self, Self::detected()) {
            (VectorUnit::Avx2, VectorUnit::Avx2 | VectorUnit::Avx512) => VectorUnit::Avx2,
            (VectorUnit::Avx512, VectorUnit::Avx512) => VectorUnit::Avx512,
            _ => VectorUnit::Baseline,
        }
    }
}

/// One agent on AVX-512F: 64 outputs per block (four `zmm` accumulators).
#[cfg(all(feature = "std", target_arch = "x86_64"))]
pub(super) fn step_avx512<const H: usize>(
    net: &ColumnNet<'_>,
    input: StepInput<'_>,
    h: &mut [f32],
) {
    #[target_feature(enable = "avx512f")]
    fn run<const H: usize>(net: &ColumnNet<'_>, input: StepInput<'_>, h: &mut [f32]) {
        net.step_group::<H, 1, 64>([input], [h]);
    }
    if VectorUnit::Avx512.available() != VectorUnit::Avx512 {
        return net.step_group::<H, 1, { super::BLOCK }>([input], [h]);
    }
    #[allow(unsafe_code)]
    // SAFETY: the processor has AVX-512F (checked just above), the only requirement of a
    // `target_feature` function.
    unsafe {
        run::<H>(net, input, h)
    }
}

/// One agent on AVX2: 64 outputs per block (eight `ymm` accumulators; 2.9 against the
/// baseline's 4.7 µs per 3m decision, session 16).
#[cfg(all(feature = "std", target_arch = "x86_64"))]
pub(super) fn step_avx2<const H: usize>(net: &ColumnNet<'_>, input: StepInput<'_>, h: &mut [f32]) {
    #[target_feature(enable = "avx2")]
    fn run<const H: usize>(net: &ColumnNet<'_>, input: StepInput<'_>, h: &mut [f32]) {
        net.step_group::<H, 1, 64>([input], [h]);
    }
    if VectorUnit::Avx2.available() != VectorUnit::Avx2 {
        return net.step_group::<H, 1, { super::BLOCK }>([input], [h]);
    }
    #[allow(unsafe_code)]
    // SAFETY: the processor has AVX2 (checked just above).
    unsafe {
        run::<H>(net, input, h)
    }
}

/// One agent's Q-values on AVX-512F (`fc2`, blocks of up to 64 outputs).
#[cfg(all(feature = "std", target_arch = "x86_64"))]
pub(super) fn q_values_avx512(net: &ColumnNet<'_>, h: &[f32], q: &mut [f32]) {
    #[target_feature(enable = "avx512f")]
    fn run(net: &ColumnNet<'_>, h: &[f32], q: &mut [f32]) {
        net.fc2.forward_group::<64, 1>([h], [q]);
    }
    if VectorUnit::Avx512.available() != VectorUnit::Avx512 {
        return net.fc2.forward(h, q);
    }
    #[allow(unsafe_code)]
    // SAFETY: the processor has AVX-512F (checked just above).
    unsafe {
        run(net, h, q)
    }
}

/// Four agents on AVX-512F: 32 outputs × 4 agents in 8 of the 32 `zmm` registers.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
pub(super) fn group4_avx512<const H: usize>(
    net: &ColumnNet<'_>,
    inputs: [StepInput<'_>; GROUP],
    hs: [&mut [f32]; GROUP],
) {
    #[target_feature(enable = "avx512f")]
    fn run<const H: usize>(
        net: &ColumnNet<'_>,
        inputs: [StepInput<'_>; GROUP],
        hs: [&mut [f32]; GROUP],
    ) {
        net.step_group::<H, GROUP, 32>(inputs, hs);
    }
    if VectorUnit::Avx512.available() != VectorUnit::Avx512 {
        return net.step_group::<H, GROUP, 8>(inputs, hs);
    }
    #[allow(unsafe_code)]
    // SAFETY: the processor has AVX-512F (checked just above).
    unsafe {
        run::<H>(net, inputs, hs)
    }
}

/// Four agents on AVX2: 16 outputs × 4 agents in 8 of the 16 `ymm` registers.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
pub(super) fn group4_avx2<const H: usize>(
    net: &ColumnNet<'_>,
    inputs: [StepInput<'_>; GROUP],
    hs: [&mut [f32]; GROUP],
) {
    #[target_feature(enable = "avx2")]
    fn run<const H: usize>(
        net: &ColumnNet<'_>,
        inputs: [StepInput<'_>; GROUP],
        hs: [&mut [f32]; GROUP],
    ) {
        net.step_group::<H, GROUP, 8>(inputs, hs);
    }
    if VectorUnit::Avx2.available() != VectorUnit::Avx2 {
        return net.step_group::<H, GROUP, 8>(inputs, hs);
    }
    #[allow(unsafe_code)]
    // SAFETY: the processor has AVX2 (checked just above).
    unsafe {
        run::<H>(net, inputs, hs)
    }
}
