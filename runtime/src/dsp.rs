//! The integer dot products on the Cortex-M4's DSP extension: `SMLAD` (two 16 × 16 products
//! added to a 32-bit sum in one instruction), `SMLALD` (the same into 64 bits) and `SXTB16`
//! (two bytes of a word sign-extended to the two halves), as CMSIS-NN uses them.
//!
//! - `i8` rows × `i16` values: four weights come in one 32-bit load; `SXTB16` of the word gives
//!   `(w0, w2)` in its halves, `SXTB16` of the word rotated by 8 gives `(w1, w3)`. The values
//!   are packed once per vector (by [`pack_i8_operand`]) in the matching order, `(x0, x2)` and
//!   `(x1, x3)`, so one `SMLAD` per pair does two multiply-accumulates. The vector is shared
//!   by every row of the layer, so the packing is paid once; its last group is zero-filled, so
//!   a layer's rows (padded to 4 bytes in storage) need no scalar tail.
//! - `i16` rows × `i16` values (the recurrent layer, 64-bit sums): the natural pairs `(w0, w1)`
//!   and `(x0, x1)` go straight into `SMLALD`.
//!
//! Every sum is exact in its width (wrapping `i32` for `i8` rows, which cannot overflow for
//! `cols ≤` [`crate::fixed::MAX_INT8_COLS`], and `i64` for `i16` rows), so the order of the
//! additions does not matter: the results are bit-identical to [`crate::fixed::dot3_i8`] and
//! [`crate::fixed::dot3_i16`], and the firmware's bit-exact check under QEMU covers the
//! instructions themselves. [`insn`] holds the four instructions: inline assembly on
//! `thumbv7em` (register-only), and portable twins with the ISA's semantics elsewhere, so the
//! packing and the tails are tested on the host (`tests/dsp.rs`). The loop over a whole `i8`
//! layer ([`layer_sums`]), where a decision spends most of its instructions, is one `asm!`
//! block on `thumbv7em` (three rows at a time, post-indexed and stride-indexed loads, four
//! groups per iteration, the requantisation in its epilogue; it reads the slices it is given
//! and writes its output and nothing else). With the four instructions and the f32 kernels of [`crate::fpu`] they are the only
//! `unsafe` in the crate.

use crate::fixed::I16Le;

/// The four DSP instructions the kernels use.
pub mod insn {
    /// `SXTB16 r, v`: bytes 0 and 2 of `v` sign-extended into the low and high halves.
    #[cfg(aps_dsp)]
    #[inline(always)]
    pub fn sxtb16(v: u32) -> u32 {
        let r: u32;
        // SAFETY: a register-to-register instruction of ARMv7E-M (the target has it); it reads
        // and writes no memory, no stack and no flags.
        #[allow(unsafe_code)]
        unsafe {
            core::arch::asm!("sxtb16 {r}, {v}", r = lateout(reg) r, v = in(reg) v,
                options(pure, nomem, nostack, preserves_flags));
        }
        r
    }

    /// `SXTB16 r, v, ROR #8`: bytes 1 and 3 of `v` sign-extended into the two halves.
    #[cfg(aps_dsp)]
    #[inline(always)]
    pub fn sxtb16_ror8(v: u32) -> u32 {
        let r: u32;
        // SAFETY: as in `sxtb16`.
        #[allow(unsafe_code)]
        unsafe {
            core::arch::asm!("sxtb16 {r}, {v}, ror #8", r = lateout(reg) r, v = in(reg) v,
                options(pure, nomem, nostack, preserves_flags));
        }
        r
    }

    /// `SMLAD r, a, b, acc`: `acc + a.lo·b.lo + a.hi·b.hi` (signed halves), modulo 2³².
    #[cfg(aps_dsp)]
    #[inline(always)]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let r: i32;
        // SAFETY: a register-only ARMv7E-M instruction; it may set the sticky Q flag, which
        // nothing here reads (so no `preserves_flags`).
        #[allow(unsafe_code)]
        unsafe {
            core::arch::asm!("smlad {r}, {a}, {b}, {acc}", r = lateout(reg) r, a = in(reg) a,
                b = in(reg) b, acc = in(reg) acc, options(pure, nomem, nostack));
        }
        r
    }

    /// `SMLALD lo, hi, a, b`: `acc + a.lo·b.lo + a.hi·b.hi` in 64 bits.
    #[cfg(aps_dsp)]
    #[inline(always)]
    pub fn smlald(a: u32, b: u32, acc: i64) -> i64 {
        let mut lo = acc as u32;
        let mut hi = (acc >> 32) as u32;
        // SAFETY: a register-only ARMv7E-M instruction that writes only its two accumulator
        // registers.
        #[allow(unsafe_code)]
        unsafe {
            core::arch::asm!("smlald {lo}, {hi}, {a}, {b}", lo = inout(reg) lo, hi = inout(reg) hi,
                a = in(reg) a, b = in(reg) b, options(pure, nomem, nostack, preserves_flags));
        }
        (i64::from(hi) << 32) | i64::from(lo)
    }

    #[cfg(not(aps_dsp))]
    pub use super::portable::{smlad, smlald, sxtb16, sxtb16_ror8};
}

/// The instructions' semantics in portable Rust (what other targets run, and the host tests'
/// model of the M4).
pub mod portable {
    #[inline]
    fn lo(v: u32) -> i32 {
        i32::from(v as u16 as i16)
    }

    #[inline]
    fn hi(v: u32) -> i32 {
        i32::from((v >> 16) as u16 as i16)
    }

    /// `SXTB16`: bytes 0 and 2 sign-extended into the low and high halves.
    #[inline]
    pub fn sxtb16(v: u32) -> u32 {
        let b0 = u32::from(v as u8 as i8 as i16 as u16);
        let b2 = u32::from((v >> 16) as u8 as i8 as i16 as u16);
        b0 | (b2 << 16)
    }

    /// `SXTB16 …, ROR #8`: bytes 1 and 3 sign-extended into the halves.
    #[inline]
    pub fn sxtb16_ror8(v: u32) -> u32 {
        sxtb16(v.rotate_right(8))
    }

    /// `SMLAD`: `acc + a.lo·b.lo + a.hi·b.hi`, modulo 2³².
    #[inline]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        acc.wrapping_add(lo(a) * lo(b)).wrapping_add(hi(a) * hi(b))
    }

    /// `SMLALD`: `acc + a.lo·b.lo + a.hi·b.hi` in 64 bits.
    #[inline]
    pub fn smlald(a: u32, b: u32, acc: i64) -> i64 {
        acc.wrapping_add(i64::from(lo(a) * lo(b)))
            .wrapping_add(i64::from(hi(a) * hi(b)))
    }
}

use insn::{smlad, smlald, sxtb16, sxtb16_ror8};

/// `u32` words [`pack_i8_operand`] writes for a vector of `n` values: two per group of four,
/// the last group zero-filled.
pub const fn packed_len(n: usize) -> usize {
    n.div_ceil(4) * 2
}

#[inline]
fn pair(lo: i16, hi: i16) -> u32 {
    u32::from(lo as u16) | (u32::from(hi as u16) << 16)
}

/// Packs `x` for the `i8` kernels: group `g` of four values becomes `out[2g] = (x0, x2)` and
/// `out[2g + 1] = (x1, x3)` (low half first), the last group filled with zeros when
/// `x.len() % 4 != 0`. Returns the packed prefix of `out`: [`packed_len`]`(x.len())` words, or
/// as many whole groups as fit (the kernels then take the rest from `x`).
pub fn pack_i8_operand<'o>(x: &[i16], out: &'o mut [u32]) -> &'o [u32] {
    let groups = x.len().div_ceil(4).min(out.len() / 2);
    let (whole, last) = x.as_chunks::<4>();
    let (pairs, _) = out.as_chunks_mut::<2>();
    // Whole groups: four values in, two words out, over two slices of one length (no bounds
    // checks in the loop).
    let n = whole.len().min(pairs.len());
    let (whole, pairs_whole) = (&whole[..n], &mut pairs[..n]);
    for (g, o) in whole.iter().zip(pairs_whole.iter_mut()) {
        *o = [pair(g[0], g[2]), pair(g[1], g[3])];
    }
    // The last, partial group, zero-filled.
    if let (false, Some(o)) = (last.is_empty(), pairs.get_mut(n)) {
        let v = |k: usize| last.get(k).copied().unwrap_or(0);
        *o = [pair(v(0), v(2)), pair(v(1), v(3))];
    }
    out.get(..groups * 2).unwrap_or(&[])
}

#[inline]
fn word(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Groups of four columns the packed kernels take from `packed` for rows of (at least)
/// `row_len` elements and `x`: all of `x`'s groups, its zero-filled last one included, when
/// `packed` holds them and every row has the bytes under that last group (a layer's stored
/// padding, or the next columns of a longer row: they meet zeros); otherwise the whole groups
/// of the common prefix that `packed` holds. The rest is summed from `x`.
#[inline]
fn packed_groups(row_len: usize, packed: &[u32], x: &[i16]) -> usize {
    let held = packed.len() / 2;
    let all = x.len().div_ceil(4);
    if all <= held && row_len >= all * 4 {
        all
    } else {
        (row_len.min(x.len()) / 4).min(held)
    }
}

/// `Σ_j w_j x_j` of an `i8` row over the common prefix of `w` and `x`, with `packed` =
/// [`pack_i8_operand`]`(x)`; equals [`crate::fixed::dot_i8`]`(w, x)`.
pub fn dot_i8(w: &[i8], packed: &[u32], x: &[i16]) -> i32 {
    let n = w.len().min(x.len());
    let groups = packed_groups(w.len(), packed, x);
    let bytes: &[u8] = bytemuck::cast_slice(w);
    let mut acc = 0i32;
    for (wb, p) in bytes
        .chunks_exact(4)
        .zip(packed.chunks_exact(2))
        .take(groups)
    {
        let v = word(wb);
        acc = smlad(sxtb16(v), p[0], acc);
        acc = smlad(sxtb16_ror8(v), p[1], acc);
    }
    let start = groups * 4;
    let tail = w.get(start..n).unwrap_or(&[]).iter();
    tail.zip(x.get(start..n).unwrap_or(&[]))
        .fold(acc, |a, (&wj, &xj)| {
            a.wrapping_add(i32::from(wj) * i32::from(xj))
        })
}

/// Three `i8` rows of [`dot_i8`] in one pass over `packed`; equals
/// [`crate::fixed::dot3_i8`]`(w, x)`. Rows longer than `x` (a layer's rows with their
/// padding, as [`crate::fixed::QLinear::rows_i8`] gives them) need no scalar tail.
pub fn dot3_i8(w: [&[i8]; 3], packed: &[u32], x: &[i16]) -> [i32; 3] {
    let [a, b, c] = w;
    let row_len = a.len().min(b.len()).min(c.len());
    let n = x.len().min(row_len);
    let groups = packed_groups(row_len, packed, x);
    let rows: [&[u8]; 3] = w.map(bytemuck::cast_slice);
    let mut acc = dot3_groups(rows, packed, groups);
    let start = groups * 4;
    for j in start..n {
        let xj = i32::from(x[j]);
        acc[0] = acc[0].wrapping_add(i32::from(a[j]) * xj);
        acc[1] = acc[1].wrapping_add(i32::from(b[j]) * xj);
        acc[2] = acc[2].wrapping_add(i32::from(c[j]) * xj);
    }
    acc
}

/// The sums of three rows' first `groups` words with `packed`'s first `groups` pairs (fewer
/// when a slice is shorter), on the four instructions of [`insn`].
fn dot3_groups(rows: [&[u8]; 3], packed: &[u32], groups: usize) -> [i32; 3] {
    let [ba, bb, bc] = rows;
    let mut acc = [0i32; 3];
    let words = ba
        .chunks_exact(4)
        .zip(bb.chunks_exact(4))
        .zip(bc.chunks_exact(4))
        .zip(packed.chunks_exact(2))
        .take(groups);
    for (((wa, wb), wc), p) in words {
        let (x02, x13) = (p[0], p[1]);
        let (va, vb, vc) = (word(wa), word(wb), word(wc));
        acc[0] = smlad(sxtb16_ror8(va), x13, smlad(sxtb16(va), x02, acc[0]));
        acc[1] = smlad(sxtb16_ror8(vb), x13, smlad(sxtb16(vb), x02, acc[1]));
        acc[2] = smlad(sxtb16_ror8(vc), x13, smlad(sxtb16(vc), x02, acc[2]));
    }
    acc
}

/// Rows of `stride` bytes from `weights[0]` that hold `groups` words each (`usize::MAX` when
/// `stride` is 0 and the one row holds them).
fn rows_holding(weights: &[u8], stride: usize, groups: usize) -> usize {
    let Some(room) = weights.len().checked_sub(groups.saturating_mul(4)) else {
        return 0;
    };
    match room.checked_div(stride) {
        Some(more) => more.saturating_add(1),
        None => usize::MAX,
    }
}

/// A layer's requantisation pairs `(m, shift)` (two little-endian `i32`) and `i32` biases,
/// every shift in `33..=62`, for [`layer_sums`] to finish the rows with:
/// `out[r] = sat(((hi(acc · m) + 2^(s−33)) >> (s−32)) + b)` =
/// [`crate::fixed::requantize`]`(acc, m, s)` saturating-plus the bias (other shifts give an
/// unspecified value, never a memory fault).
#[derive(Debug, Clone, Copy)]
pub struct HighWordFinish<'a> {
    /// One pair per row.
    pub pairs: &'a [[u8; 8]],
    /// One bias per row.
    pub bias: &'a [[u8; 4]],
}

/// The `i8` sums of a whole stored layer: `out[r] = Σ_{g < groups}` (word `g` of row `r`) ·
/// (pair `g` of `packed`), row `r` starting at byte `r · stride` of `weights`, for the rows
/// `out` has (those `weights` does not hold, with `groups` words each, are 0; `groups` is cut
/// to what `packed` holds). With `packed` = [`pack_i8_operand`]`(x)`, `groups` = all of `x`'s
/// groups and rows of at least `4 · groups` bytes, `out[r]` = [`crate::fixed::dot_i8`] of row
/// `r` and `x`, bit for bit. On the M4 one assembly loop walks the layer three rows at a time.
///
/// With `finish`, the rows of whole triples (as many as `finish` has pairs and biases for) are
/// also requantised and biased in the same loop; returns how many leading rows are finished
/// (0 without `finish`; the rest hold plain sums).
pub fn layer_sums(
    weights: &[u8],
    stride: usize,
    packed: &[u32],
    groups: usize,
    finish: Option<HighWordFinish<'_>>,
    out: &mut [i32],
) -> usize {
    let groups = groups.min(packed.len() / 2);
    let held = rows_holding(weights, stride, groups).min(out.len());
    let (computed, beyond) = out.split_at_mut(held);
    beyond.fill(0);
    let (triples, rest) = computed.split_at_mut(held / 3 * 3);
    // (The M4 reads each pair with one `LDRD`, which needs a 4-byte aligned address: weights
    // handed over at an odd address keep their sums, and the caller finishes them.)
    let finish = finish.filter(|f| {
        f.pairs.len() >= triples.len()
            && f.bias.len() >= triples.len()
            && (f.pairs.as_ptr() as usize).is_multiple_of(4)
    });
    three_row_sums(weights, stride, packed, groups, finish, triples);
    for (r, o) in rest.iter_mut().enumerate() {
        let row = weights.get((triples.len() + r) * stride..).unwrap_or(&[]);
        let mut one = [0i32; 3];
        // The same kernel with the three rows on one (stride 0).
        three_row_sums(row, 0, packed, groups, None, &mut one);
        *o = one[0];
    }
    if finish.is_some() {
        triples.len()
    } else {
        0
    }
}

/// [`layer_sums`] for `out.len() / 3` triples of rows that `weights` holds (the caller has
/// checked), finished with `finish` when given (the caller has checked it covers them): the
/// portable twin of the M4's loop.
#[cfg(not(aps_dsp))]
fn three_row_sums(
    weights: &[u8],
    stride: usize,
    packed: &[u32],
    groups: usize,
    finish: Option<HighWordFinish<'_>>,
    out: &mut [i32],
) {
    for (t, block) in out.chunks_exact_mut(3).enumerate() {
        let row = |k: usize| weights.get((3 * t + k) * stride..).unwrap_or(&[]);
        block.copy_from_slice(&dot3_groups([row(0), row(1), row(2)], packed, groups));
    }
    if let Some(f) = finish {
        finish_portable(f, out);
    }
}

/// Requantises and biases the sum in register `$acc` with the next pair (`r5`) and bias
/// (`r12`), both pointers post-incremented; `r11` holds 1.
#[cfg(aps_dsp)]
macro_rules! finish_row {
    ($acc:literal) => {
        concat!(
            "ldrd r8, r9, [r5], #8\n",
            "sub r9, r9, #33\n",
            "lsl r10, r11, r9\n",
            "smmla ",
            $acc,
            ", ",
            $acc,
            ", r8, r10\n",
            "add r9, r9, #1\n",
            "asr ",
            $acc,
            ", ",
            $acc,
            ", r9\n",
            "ldr r10, [r12], #4\n",
            "qadd ",
            $acc,
            ", ",
            $acc,
            ", r10\n",
        )
    };
}

/// One group of four columns (12 multiply-accumulates) of the M4's layer loop: rows `b` and
/// `c` are addressed from row `a`'s pointer (`r3`) by the stride (`r4`, and `r4 << 1`), which
/// frees the registers for one loop over the whole layer.
#[cfg(aps_dsp)]
macro_rules! one_group {
    () => {
        concat!(
            "ldrd r11, r12, [r5], #8\n",
            "ldr r9, [r3, r4]\n",
            "sxtb16 r10, r9\n",
            "smlad r1, r10, r11, r1\n",
            "sxtb16 r10, r9, ror #8\n",
            "smlad r1, r10, r12, r1\n",
            "ldr r9, [r3, r4, lsl #1]\n",
            "sxtb16 r10, r9\n",
            "smlad r2, r10, r11, r2\n",
            "sxtb16 r10, r9, ror #8\n",
            "smlad r2, r10, r12, r2\n",
            "ldr r9, [r3], #4\n",
            "sxtb16 r10, r9\n",
            "smlad r0, r10, r11, r0\n",
            "sxtb16 r10, r9, ror #8\n",
            "smlad r0, r10, r12, r0\n",
        )
    };
}

/// [`layer_sums`]' triples on the M4: one `asm!` loop over the layer. Per group of four
/// columns and three rows: one `LDRD` of the packed values, three post-indexed or
/// stride-indexed `LDR`, six `SXTB16`, six `SMLAD` (16 instructions for 12 MACs); four groups
/// per inner iteration (2 instructions of loop control; one and two groups before it for the
/// rest), ≈ 20 instructions per triple to reset the sums, store them with one `STM` and step
/// to the next three rows, and 8 per row to finish it when asked.
#[cfg(aps_dsp)]
fn three_row_sums(
    weights: &[u8],
    stride: usize,
    packed: &[u32],
    groups: usize,
    finish: Option<HighWordFinish<'_>>,
    out: &mut [i32],
) {
    let triples = out.len() / 3;
    if triples == 0 {
        return;
    }
    // What the loop reads: for triple t < triples, rows 3t, 3t + 1, 3t + 2 at
    // `(3t + k) · stride`, `groups` words each, and `groups` pairs of `packed`. `layer_sums`
    // passes rows that `weights` holds; check it again here, where the memory is read.
    if groups > packed.len() / 2 || rows_holding(weights, stride, groups) < 3 * triples {
        out.fill(0);
        return;
    }
    // Loop state the assembly reloads per triple: packed base, group count, the step from the
    // end of row a's groups to the next triple, triples left, where the next sums go, and the
    // next requantisation pair and bias (0: no finishing).
    let step = (3 * stride).wrapping_sub(4 * groups);
    let mut state: [usize; 7] = [packed.as_ptr() as usize, groups, step, triples, 0, 0, 0];
    state[4] = out.as_mut_ptr() as usize;
    if let Some(f) = finish {
        if f.pairs.len() < 3 * triples || f.bias.len() < 3 * triples {
            out.fill(0);
            return;
        }
        state[5] = f.pairs.as_ptr() as usize;
        state[6] = f.bias.as_ptr() as usize;
    }
    // SAFETY: the reads are inside `weights` (checked just above: `3 · triples` rows of
    // `groups` words at multiples of `stride`; unaligned `LDR` is allowed on ARMv7-M, whose
    // reset value of CCR.UNALIGN_TRP is 0 and which the crate never changes) and inside
    // `packed` (`groups` pairs; `LDRD` gets the 4-byte alignment of a `u32` slice). The
    // writes are `3 · triples` words of `out` (`STM` of the three sums, aligned `i32`s) and
    // the `state` words, both exclusively borrowed here. With `finish` it also reads
    // `3 · triples` pairs (8 bytes each, `LDRD`: `layer_sums` passes only 4-byte aligned
    // pairs) and biases (`LDR`) from `finish`'s slices, whose lengths are checked above. Every register it changes is
    // declared (inputs consumed as `=> _`, the others `out`), the flags too; no stack.
    #[allow(unsafe_code)]
    unsafe {
        core::arch::asm!(
            "2:",
            "ldr r5, [lr]",
            "ldr r8, [lr, #4]",
            "movs r0, #0",
            "movs r1, #0",
            "movs r2, #0",
            "tst r8, #1",
            "beq 3f",
            one_group!(),
            "3:",
            "tst r8, #2",
            "beq 7f",
            one_group!(),
            one_group!(),
            "7:",
            "lsrs r8, r8, #2",
            "beq 5f",
            "4:",
            one_group!(),
            one_group!(),
            one_group!(),
            one_group!(),
            "subs r8, r8, #1",
            "bne 4b",
            "5:",
            // Finishing (pairs pointer non-zero): per row, m and s from the pair, then
            // SMMLA = hi(acc · m) + 2^(s−33), ASR by s − 32, QADD the bias.
            "ldr r5, [lr, #20]",
            "cmp r5, #0",
            "beq 6f",
            "ldr r12, [lr, #24]",
            "movs r11, #1",
            finish_row!("r0"),
            finish_row!("r1"),
            finish_row!("r2"),
            "str r5, [lr, #20]",
            "str r12, [lr, #24]",
            "6:",
            "ldr r10, [lr, #16]",
            "stmia r10!, {{r0, r1, r2}}",
            "str r10, [lr, #16]",
            "ldr r10, [lr, #8]",
            "add r3, r3, r10",
            "ldr r10, [lr, #12]",
            "subs r10, r10, #1",
            "str r10, [lr, #12]",
            "bne 2b",
            in("lr") state.as_mut_ptr(),
            inout("r3") weights.as_ptr() => _,
            in("r4") stride,
            out("r0") _,
            out("r1") _,
            out("r2") _,
            out("r5") _,
            out("r8") _,
            out("r9") _,
            out("r10") _,
            out("r11") _,
            out("r12") _,
            options(nostack),
        );
    }
}

/// Three `i16` rows (little-endian bytes) × `x` in `i64`, two products per `SMLALD`; equals
/// [`crate::fixed::dot3_i16`]`(w, x)`.
pub fn dot3_i16(w: [I16Le<'_>; 3], x: &[i16]) -> [i64; 3] {
    let [a, b, c] = w;
    let n = x.len().min(a.len()).min(b.len()).min(c.len());
    let pairs = n / 2;
    let (ba, bb, bc) = (a.bytes(), b.bytes(), c.bytes());
    let mut acc = [0i64; 3];
    let words = ba
        .chunks_exact(4)
        .zip(bb.chunks_exact(4))
        .zip(bc.chunks_exact(4))
        .zip(x.chunks_exact(2))
        .take(pairs);
    for (((wa, wb), wc), xp) in words {
        let x01 = pair(xp[0], xp[1]);
        acc[0] = smlald(word(wa), x01, acc[0]);
        acc[1] = smlald(word(wb), x01, acc[1]);
        acc[2] = smlald(word(wc), x01, acc[2]);
    }
    if n % 2 == 1 {
        let j = n - 1;
        let xj = i32::from(x[j]);
        let at = |r: &[u8]| i32::from(i16::from_le_bytes([r[2 * j], r[2 * j + 1]]));
        acc[0] = acc[0].wrapping_add(i64::from(at(ba) * xj));
        acc[1] = acc[1].wrapping_add(i64::from(at(bb) * xj));
        acc[2] = acc[2].wrapping_add(i64::from(at(bc) * xj));
    }
    acc
}

// ---------------------------------------------------------------------------------------------
// Row quads (numeric kind 3): two rows per halfword, one `SXTB16` per two products.
// ---------------------------------------------------------------------------------------------

/// Packs `x` for layers stored in row quads ([`crate::format::NumericKind::Int8Interleaved`]):
/// word `k` is `(x_2k, x_2k+1)` (low half first), the last group of four zero-filled, so
/// [`packed_len`]`(x.len())` words; returns them (or the whole groups that fit in `out`) and
/// the quads' correction `128 · Σ x_j` (modulo 2³²).
pub fn pack_pairs<'o>(x: &[i16], out: &'o mut [u32]) -> (&'o [u32], i32) {
    const ONES: u32 = 0x0001_0001;
    let groups = x.len().div_ceil(4).min(out.len() / 2);
    let (whole, last) = x.as_chunks::<4>();
    let (pairs, _) = out.as_chunks_mut::<2>();
    // Whole groups over two slices of one length (no bounds checks in the loop); the sum of
    // both halves of a word is one `SMLAD` with (1, 1).
    let n = whole.len().min(pairs.len());
    let mut sum = 0i32;
    for (g, o) in whole[..n].iter().zip(pairs[..n].iter_mut()) {
        *o = [pair(g[0], g[1]), pair(g[2], g[3])];
        sum = smlad(o[1], ONES, smlad(o[0], ONES, sum));
    }
    if let (false, Some(o)) = (last.is_empty(), pairs.get_mut(n)) {
        let v = |k: usize| last.get(k).copied().unwrap_or(0);
        *o = [pair(v(0), v(1)), pair(v(2), v(3))];
        sum = smlad(o[1], ONES, smlad(o[0], ONES, sum));
    }
    // Values beyond the packed groups are not part of the correction: the kernels refuse a
    // prefix (`quad_sums` needs all of `x`'s groups).
    (out.get(..groups * 2).unwrap_or(&[]), sum.wrapping_mul(128))
}

/// The four rows of one quad from its first `groups` groups of 16 bytes and `words`' first
/// `2 · groups` pairs (fewer when a slice is shorter): per column pair, word A holds rows 0
/// and 1 as halfwords `(a + 128) + 256 b`, word B rows 2 and 3. `SMLAD` of a word gives
/// `Σ (a + 128) x + 256 Σ b x`, `SMLAD` of its `SXTB16 … ROR #8` gives `Σ b x`, so
/// `Σ a x = S1 − 256 · S2 − 128 Σ x`, all modulo 2³² and exact when the true sum fits `i32`.
#[cfg(not(aps_dsp))]
fn quad_core(weights: &[u8], words: &[u32], groups: usize, correction: i32) -> [i32; 4] {
    let mut s = [0i32; 4];
    let pairs = weights.chunks_exact(8).zip(words).take(2 * groups);
    for (w, &x) in pairs {
        let (a, b) = (word(&w[..4]), word(&w[4..]));
        s[0] = smlad(a, x, s[0]);
        s[1] = smlad(sxtb16_ror8(a), x, s[1]);
        s[2] = smlad(b, x, s[2]);
        s[3] = smlad(sxtb16_ror8(b), x, s[3]);
    }
    let low = |s1: i32, s2: i32| s1.wrapping_sub(s2.wrapping_shl(8)).wrapping_sub(correction);
    [low(s[0], s[1]), s[1], low(s[2], s[3]), s[3]]
}

/// The `i8` sums of a layer stored in row quads: quad `q` (rows `4q .. 4q + 4`) starts at
/// byte `q · quad_stride` of `weights`, and `out[r]` = row `r` · `x` over the first
/// `4 · groups` columns, with `(words, correction)` = [`pack_pairs`]`(x)` and `groups` =
/// `x`'s groups. Rows of quads that `weights` does not hold are 0. With `finish`, the rows of
/// whole quads are also requantised and biased (as [`layer_sums`] does). Returns how many
/// leading rows are finished, or `None`, with nothing written, when `weights` or
/// `quad_stride` is not 4-byte aligned (the kernel's `LDRD` needs it; the caller then takes
/// the scalar path). On the M4 one assembly loop walks the layer a quad at a time
/// (15 instructions per 16 multiply-accumulates).
pub fn quad_sums(
    weights: &[u8],
    quad_stride: usize,
    (words, correction): (&[u32], i32),
    groups: usize,
    finish: Option<HighWordFinish<'_>>,
    out: &mut [i32],
) -> Option<usize> {
    let aligned = (weights.as_ptr() as usize).is_multiple_of(4) && quad_stride.is_multiple_of(4);
    if !aligned && !weights.is_empty() {
        return None;
    }
    let groups = groups.min(words.len() / 2);
    let held = rows_holding(weights, quad_stride, 4 * groups).min(out.len().div_ceil(4));
    let rows = (4 * held).min(out.len());
    let (computed, beyond) = out.split_at_mut(rows);
    beyond.fill(0);
    let (whole, rest) = computed.split_at_mut(rows / 4 * 4);
    // (The M4 reads the pairs with `LDRD` and four biases with one `LDM`: both need 4-byte
    // aligned addresses, which a weights file's tensors have.)
    let finish = finish.filter(|f| {
        f.pairs.len() >= whole.len()
            && f.bias.len() >= whole.len()
            && (f.pairs.as_ptr() as usize).is_multiple_of(4)
            && (f.bias.as_ptr() as usize).is_multiple_of(4)
    });
    let packed = (words, correction);
    quad_rows(weights, quad_stride, packed, groups, finish, whole);
    if !rest.is_empty() {
        // The last, partial quad: the same kernel into four sums, the rows that exist kept.
        let last = weights.get(whole.len() / 4 * quad_stride..).unwrap_or(&[]);
        let mut four = [0i32; 4];
        quad_rows(last, quad_stride, packed, groups, None, &mut four);
        rest.copy_from_slice(four.get(..rest.len()).unwrap_or(&[]));
    }
    Some(if finish.is_some() { whole.len() } else { 0 })
}

/// Requantises and biases `out`'s sums with `finish`'s first pairs (the portable twins'
/// epilogue).
#[cfg(not(aps_dsp))]
fn finish_portable(finish: HighWordFinish<'_>, out: &mut [i32]) {
    for ((o, pair), bias) in out.iter_mut().zip(finish.pairs).zip(finish.bias) {
        let (m, shift) = crate::fixed::decode_pair(pair);
        *o = crate::fixed::requantize_high_word(*o, m, shift)
            .saturating_add(i32::from_le_bytes(*bias));
    }
}

/// [`quad_sums`]' whole quads (the caller has checked that `weights` holds them, 4-byte
/// aligned): the portable twin of the M4's loop.
#[cfg(not(aps_dsp))]
#[inline(never)]
fn quad_rows(
    weights: &[u8],
    quad_stride: usize,
    (words, correction): (&[u32], i32),
    groups: usize,
    finish: Option<HighWordFinish<'_>>,
    out: &mut [i32],
) {
    for (q, o) in out.chunks_exact_mut(4).enumerate() {
        let w = weights.get(q * quad_stride..).unwrap_or(&[]);
        o.copy_from_slice(&quad_core(w, words, groups, correction));
    }
    if let Some(f) = finish {
        finish_portable(f, out);
    }
}

/// One group of four columns of a quad (16 multiply-accumulates, 14 instructions): `LDRD` of
/// the two value pairs, one `LDM` of the group's four weight words (rows 0/1 and 2/3 for
/// columns 0 and 1, then for columns 2 and 3), eight `SMLAD` and four `SXTB16`.
#[cfg(aps_dsp)]
macro_rules! quad_group {
    () => {
        concat!(
            "ldrd r9, r10, [r5], #8\n",
            "ldmia r3!, {{r6, r7, r11, r12}}\n",
            "smlad r0, r6, r9, r0\n",
            "sxtb16 r6, r6, ror #8\n",
            "smlad r1, r6, r9, r1\n",
            "smlad r2, r7, r9, r2\n",
            "sxtb16 r7, r7, ror #8\n",
            "smlad r4, r7, r9, r4\n",
            "smlad r0, r11, r10, r0\n",
            "sxtb16 r11, r11, ror #8\n",
            "smlad r1, r11, r10, r1\n",
            "smlad r2, r12, r10, r2\n",
            "sxtb16 r12, r12, ror #8\n",
            "smlad r4, r12, r10, r4\n",
        )
    };
}

/// Requantises the sum in `$acc` with the next pair (`r5`, post-incremented) and adds the bias
/// in `$bias` (7 instructions): `((hi(acc · m) >> (s − 33)) + 1) >> 1` is
/// `(hi + 2^(s−33)) >> (s − 32)` (both floor an exact quotient), so the result is
/// [`crate::fixed::requantize_high_word`]'s.
#[cfg(aps_dsp)]
macro_rules! quad_finish {
    ($acc:literal, $bias:literal) => {
        concat!(
            "ldrd r10, r11, [r5], #8\n",
            "smmul ",
            $acc,
            ", ",
            $acc,
            ", r10\n",
            "sub r11, r11, #33\n",
            "asr ",
            $acc,
            ", ",
            $acc,
            ", r11\n",
            "add ",
            $acc,
            ", ",
            $acc,
            ", #1\n",
            "asr ",
            $acc,
            ", ",
            $acc,
            ", #1\n",
            "qadd ",
            $acc,
            ", ",
            $acc,
            ", ",
            $bias,
            "\n",
        )
    };
}

/// [`quad_sums`]' whole quads on the M4: one `asm!` loop over the layer, a quad per outer
/// iteration, first `groups % 4` single groups, then four groups per inner iteration (58
/// instructions for 64 MACs), then the
/// corrections (4 instructions per quad), the requantisation when asked (7 per row) and one
/// `STM` of the four sums.
#[cfg(aps_dsp)]
#[inline(never)]
fn quad_rows(
    weights: &[u8],
    quad_stride: usize,
    (words, correction): (&[u32], i32),
    groups: usize,
    finish: Option<HighWordFinish<'_>>,
    out: &mut [i32],
) {
    let quads = out.len() / 4;
    if quads == 0 {
        return;
    }
    // What the loop reads: for quad q < quads, `16 · groups` bytes at `q · quad_stride`, and
    // `2 · groups` words of `words`. `quad_sums` passes quads that `weights` holds, 4-byte
    // aligned; check it again here, where the memory is read.
    let aligned = (weights.as_ptr() as usize).is_multiple_of(4) && quad_stride.is_multiple_of(4);
    if !aligned
        || groups > words.len() / 2
        || rows_holding(weights, quad_stride, 4 * groups) < quads
    {
        out.fill(0);
        return;
    }
    // Loop state the assembly reloads per quad: words base, group count, the step from the
    // end of a quad's groups to the next quad, quads left, where the next sums go, the next
    // requantisation pair and bias (0: no finishing), and the correction.
    let step = quad_stride.wrapping_sub(16 * groups);
    let mut state: [usize; 8] = [words.as_ptr() as usize, groups, step, quads, 0, 0, 0, 0];
    state[4] = out.as_mut_ptr() as usize;
    state[7] = correction as u32 as usize;
    if let Some(f) = finish {
        if f.pairs.len() < 4 * quads || f.bias.len() < 4 * quads {
            out.fill(0);
            return;
        }
        state[5] = f.pairs.as_ptr() as usize;
        state[6] = f.bias.as_ptr() as usize;
    }
    // SAFETY: the reads are inside `weights` (checked just above: `quads` quads of
    // `16 · groups` bytes at multiples of `quad_stride`, every address 4-byte aligned as
    // `LDRD` needs) and inside `words` (`2 · groups` aligned `u32`s). The writes are
    // `4 · quads` words of `out` (`STM` of the four sums, aligned `i32`s) and the `state`
    // words, both exclusively borrowed here. With `finish` it also reads `4 · quads` pairs
    // (8 bytes each, `LDRD`: `quad_sums` passes only 4-byte aligned pairs) and biases (`LDR`)
    // from `finish`'s slices, whose lengths are checked above (four biases per `LDM`: the
    // bias pointer is 4-byte aligned too). Every register it changes is
    // declared (inputs consumed as `=> _`, the others `out`), the flags too. `r6` and `r7`,
    // which Rust reserves (base and frame pointer) and the `LDM` needs, are pushed on entry and
    // popped before the end: 8 bytes of stack, nothing else read or written there.
    #[allow(unsafe_code)]
    unsafe {
        core::arch::asm!(
            "push {{r6, r7}}",
            "2:",
            "ldr r5, [lr]",
            "ldr r8, [lr, #4]",
            "movs r0, #0",
            "movs r1, #0",
            "movs r2, #0",
            "movs r4, #0",
            // groups % 4 single groups, then four per iteration.
            "ands r9, r8, #3",
            "beq 7f",
            "3:",
            quad_group!(),
            "subs r8, r8, #1",
            "tst r8, #3",
            "bne 3b",
            "7:",
            "lsrs r8, r8, #2",
            "beq 5f",
            "4:",
            quad_group!(),
            quad_group!(),
            quad_group!(),
            quad_group!(),
            "subs r8, r8, #1",
            "bne 4b",
            "5:",
            // Rows 0 and 2: S1 − 256 · S2 − 128 Σ x.
            "ldr r9, [lr, #28]",
            "sub r0, r0, r1, lsl #8",
            "sub r0, r0, r9",
            "sub r2, r2, r4, lsl #8",
            "sub r2, r2, r9",
            "ldr r5, [lr, #20]",
            "cmp r5, #0",
            "beq 6f",
            "ldr r12, [lr, #24]",
            "ldmia r12!, {{r6, r7, r8, r9}}",
            quad_finish!("r0", "r6"),
            quad_finish!("r1", "r7"),
            quad_finish!("r2", "r8"),
            quad_finish!("r4", "r9"),
            "str r5, [lr, #20]",
            "str r12, [lr, #24]",
            "6:",
            "ldr r10, [lr, #16]",
            "stmia r10!, {{r0, r1, r2, r4}}",
            "str r10, [lr, #16]",
            "ldr r10, [lr, #8]",
            "add r3, r3, r10",
            "ldr r10, [lr, #12]",
            "subs r10, r10, #1",
            "str r10, [lr, #12]",
            "bne 2b",
            "pop {{r6, r7}}",
            in("lr") state.as_mut_ptr(),
            inout("r3") weights.as_ptr() => _,
            out("r0") _,
            out("r1") _,
            out("r2") _,
            out("r4") _,
            out("r5") _,
            out("r8") _,
            out("r9") _,
            out("r10") _,
            out("r11") _,
            out("r12") _,
            options(),
        );
    }
}
