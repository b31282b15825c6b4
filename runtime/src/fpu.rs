//! The f32 dot products on the Cortex-M4F's FPU (`thumbv7em-none-eabihf`): `VLDM` loads four
//! weights (or four values of `x`) in one instruction and `VMLA.F32` multiplies, rounds, adds
//! and rounds, the two IEEE operations `acc + w · x` of the reference kernels
//! ([`crate::kernels`]) in one instruction. Each row's sum still runs in index order from
//! `0.0`, so the results are those of the reference, bit for bit (the firmware's check under
//! QEMU compares every Q-value's bits with the host's). Elsewhere the kernels run their own
//! loops ([`crate::kernels::dot3`] and [`crate::kernels::dot4`]) and this module is empty.
//!
//! Per four columns: three rows take 4 + 12 + 2 (loop) instructions for 12 multiply-adds,
//! four rows 5 + 16 + 2 for 16 (the Rust loops compile to ≈ 2.7 instructions per
//! multiply-add: one load per weight, one per `x` value, pointer and loop arithmetic).

/// `Σ_j w_j x_j` of three rows over the common prefix of the rows and `x`, each in index order:
/// one `asm!` loop, four columns per iteration, then one column per iteration.
#[cfg(aps_fpu)]
pub fn dot3(a: &[f32], b: &[f32], c: &[f32], x: &[f32]) -> [f32; 3] {
    let n = x.len().min(a.len()).min(b.len()).min(c.len());
    let mut acc = [0.0f32; 3];
    // SAFETY: reads `n` f32s from each of `a`, `b`, `c` and `x` (`n` is the shortest length),
    // with `VLDM` on the 4-byte alignment of `f32` slices; writes the three sums to `acc`
    // (exclusively borrowed, aligned) with one `VSTM`. It changes only the declared registers
    // (pointers and counts consumed as `=> _`, the S registers `out`) and the flags; no stack.
    #[allow(unsafe_code)]
    unsafe {
        core::arch::asm!(
            // +0.0 in the three sums.
            "vmov s16, {zero}",
            "vmov s17, {zero}",
            "vmov s18, {zero}",
            "cmp {quads}, #0",
            "beq 2f",
            "1:",
            "vldmia {px}!, {{s12-s15}}",
            "vldmia {pa}!, {{s0-s3}}",
            "vldmia {pb}!, {{s4-s7}}",
            "vldmia {pc}!, {{s8-s11}}",
            "vmla.f32 s16, s0, s12",
            "vmla.f32 s16, s1, s13",
            "vmla.f32 s16, s2, s14",
            "vmla.f32 s16, s3, s15",
            "vmla.f32 s17, s4, s12",
            "vmla.f32 s17, s5, s13",
            "vmla.f32 s17, s6, s14",
            "vmla.f32 s17, s7, s15",
            "vmla.f32 s18, s8, s12",
            "vmla.f32 s18, s9, s13",
            "vmla.f32 s18, s10, s14",
            "vmla.f32 s18, s11, s15",
            "subs {quads}, {quads}, #1",
            "bne 1b",
            "2:",
            "cmp {rest}, #0",
            "beq 4f",
            "3:",
            "vldmia {px}!, {{s12}}",
            "vldmia {pa}!, {{s0}}",
            "vldmia {pb}!, {{s4}}",
            "vldmia {pc}!, {{s8}}",
            "vmla.f32 s16, s0, s12",
            "vmla.f32 s17, s4, s12",
            "vmla.f32 s18, s8, s12",
            "subs {rest}, {rest}, #1",
            "bne 3b",
            "4:",
            "vstmia {out}, {{s16-s18}}",
            quads = inout(reg) n / 4 => _,
            rest = inout(reg) n % 4 => _,
            px = inout(reg) x.as_ptr() => _,
            pa = inout(reg) a.as_ptr() => _,
            pb = inout(reg) b.as_ptr() => _,
            pc = inout(reg) c.as_ptr() => _,
            zero = in(reg) 0u32,
            out = in(reg) acc.as_mut_ptr(),
            out("s0") _, out("s1") _, out("s2") _, out("s3") _,
            out("s4") _, out("s5") _, out("s6") _, out("s7") _,
            out("s8") _, out("s9") _, out("s10") _, out("s11") _,
            out("s12") _, out("s13") _, out("s14") _, out("s15") _,
            out("s16") _, out("s17") _, out("s18") _,
            options(nostack),
        );
    }
    acc
}

/// [`dot3`] for four rows.
#[cfg(aps_fpu)]
pub fn dot4(a: &[f32], b: &[f32], c: &[f32], d: &[f32], x: &[f32]) -> [f32; 4] {
    let n = x.len().min(a.len()).min(b.len()).min(c.len()).min(d.len());
    let mut acc = [0.0f32; 4];
    // SAFETY: as in `dot3`, with a fourth row `d` and four sums.
    #[allow(unsafe_code)]
    unsafe {
        core::arch::asm!(
            "vmov s20, {zero}",
            "vmov s21, {zero}",
            "vmov s22, {zero}",
            "vmov s23, {zero}",
            "cmp {quads}, #0",
            "beq 2f",
            "1:",
            "vldmia {px}!, {{s16-s19}}",
            "vldmia {pa}!, {{s0-s3}}",
            "vldmia {pb}!, {{s4-s7}}",
            "vldmia {pc}!, {{s8-s11}}",
            "vldmia {pd}!, {{s12-s15}}",
            "vmla.f32 s20, s0, s16",
            "vmla.f32 s20, s1, s17",
            "vmla.f32 s20, s2, s18",
            "vmla.f32 s20, s3, s19",
            "vmla.f32 s21, s4, s16",
            "vmla.f32 s21, s5, s17",
            "vmla.f32 s21, s6, s18",
            "vmla.f32 s21, s7, s19",
            "vmla.f32 s22, s8, s16",
            "vmla.f32 s22, s9, s17",
            "vmla.f32 s22, s10, s18",
            "vmla.f32 s22, s11, s19",
            "vmla.f32 s23, s12, s16",
            "vmla.f32 s23, s13, s17",
            "vmla.f32 s23, s14, s18",
            "vmla.f32 s23, s15, s19",
            "subs {quads}, {quads}, #1",
            "bne 1b",
            "2:",
            "cmp {rest}, #0",
            "beq 4f",
            "3:",
            "vldmia {px}!, {{s16}}",
            "vldmia {pa}!, {{s0}}",
            "vldmia {pb}!, {{s4}}",
            "vldmia {pc}!, {{s8}}",
            "vldmia {pd}!, {{s12}}",
            "vmla.f32 s20, s0, s16",
            "vmla.f32 s21, s4, s16",
            "vmla.f32 s22, s8, s16",
            "vmla.f32 s23, s12, s16",
            "subs {rest}, {rest}, #1",
            "bne 3b",
            "4:",
            "vstmia {out}, {{s20-s23}}",
            quads = inout(reg) n / 4 => _,
            rest = inout(reg) n % 4 => _,
            px = inout(reg) x.as_ptr() => _,
            pa = inout(reg) a.as_ptr() => _,
            pb = inout(reg) b.as_ptr() => _,
            pc = inout(reg) c.as_ptr() => _,
            pd = inout(reg) d.as_ptr() => _,
            zero = in(reg) 0u32,
            out = in(reg) acc.as_mut_ptr(),
            out("s0") _, out("s1") _, out("s2") _, out("s3") _,
            out("s4") _, out("s5") _, out("s6") _, out("s7") _,
            out("s8") _, out("s9") _, out("s10") _, out("s11") _,
            out("s12") _, out("s13") _, out("s14") _, out("s15") _,
            out("s16") _, out("s17") _, out("s18") _, out("s19") _,
            out("s20") _, out("s21") _, out("s22") _, out("s23") _,
            options(nostack),
        );
    }
    acc
}
