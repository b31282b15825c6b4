//! Lane-parallel f32 kernels ([`F32Kernels::Lanes`](crate::float::F32Kernels)): the same
//! layers as [`crate::kernels`] (dot, linear, GRU cell), with each row's sum split over
//! [`LANES`] independent accumulators so that the compiler emits SIMD (SSE/AVX on x86_64, NEON
//! on aarch64) from portable, safe code.
//!
//! # Summation order (differs from the reference kernels)
//! For a row `w` and input `x` of common length `n` with `m = n − n mod 8`:
//!
//! ```text
//! acc[k] = Σ_{i < m/8} w[8i+k]·x[8i+k]            (k = 0..8, i in increasing order)
//! s      = ((acc0+acc4) + (acc1+acc5)) + ((acc2+acc6) + (acc3+acc7))
//! s     += w[j]·x[j]   for j = m..n in order       (the tail)
//! ```
//!
//! then the bias is added as in the reference. The order is fixed by the code (Rust never
//! contracts `a·b + c` and never reassociates f32), so the result is still a function of the
//! input bits only — the same on every target — just not the same bits as the sequential
//! reference: the difference is that of a reordered f32 sum (a few ulp of `Σ|w_j x_j|`).
//! The multi-row functions ([`dot4`], [`linear`], [`gru_cell`]) give exactly the bits of one
//! [`dot`] per row. `tests/lanes.rs` checks them against the reference kernels (within 1e-5 on
//! the layers, bit-identical per-row consistency) and the policies (identical actions).
//!
//! Activations are the reference's (`libm`), so only the sums differ.

use crate::kernels::{self, aligned_f32, f32_le, F32Le, GruParams, MatrixLe};

/// Independent accumulators per row (8 f32: two SSE/NEON registers, one AVX register).
pub const LANES: usize = 8;

/// Four lanes: one SSE/NEON register once vectorised.
type Quad = [f32; 4];

#[inline(always)]
fn add4(a: Quad, b: Quad) -> Quad {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]]
}

/// `acc[k] += w[k] · x[k]` (a product, then a sum: never fused).
#[inline(always)]
fn mac4(acc: &mut Quad, w: &Quad, x: &Quad) {
    for k in 0..4 {
        acc[k] += w[k] * x[k];
    }
}

/// The two quads of an 8-lane chunk.
#[inline(always)]
fn halves(c: &[f32; LANES]) -> (&Quad, &Quad) {
    let (lo, hi) = c.split_at(4);
    (
        lo.first_chunk().unwrap_or(&[0.0; 4]),
        hi.first_chunk().unwrap_or(&[0.0; 4]),
    )
}

/// One row's lane accumulators: lanes 0–3 and 4–7 (two SSE registers).
#[derive(Clone, Copy)]
struct Acc {
    lo: Quad,
    hi: Quad,
}

impl Acc {
    const ZERO: Acc = Acc {
        lo: [0.0; 4],
        hi: [0.0; 4],
    };

    #[inline(always)]
    fn mac(&mut self, w: &[f32; LANES], x: (&Quad, &Quad)) {
        let (wl, wh) = halves(w);
        mac4(&mut self.lo, wl, x.0);
        mac4(&mut self.hi, wh, x.1);
    }

    /// The fixed reduction (module doc): `s = lo + hi`, then `(s0 + s1) + (s2 + s3)`.
    ///
    /// `black_box` (an identity: the values and so the bits are unchanged) is an optimisation
    /// barrier for LLVM's SLP vectoriser: when it can see the horizontal sum it re-lays the
    /// accumulators to match it (two lanes wide, or across the four rows of [`dot4_native`],
    /// with a shuffle per product; measured 1.4–2× slower). Behind the barrier each row's loop
    /// is plain `movups`/`mulps`/`addps` on SSE2.
    #[inline(always)]
    fn sum(self) -> f32 {
        let s = core::hint::black_box(add4(self.lo, self.hi));
        (s[0] + s[1]) + (s[2] + s[3])
    }
}

/// The same reduction on eight lanes held in one array (the byte-decoding path).
#[inline(always)]
fn reduce(a: [f32; LANES]) -> f32 {
    ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]))
}

/// The tail after the reduced lanes: `s += w[j] · x[j]` in order.
#[inline(always)]
fn tail(mut s: f32, w: &[f32], x: &[f32]) -> f32 {
    for (&wj, &xj) in w.iter().zip(x) {
        s += wj * xj;
    }
    s
}

/// One native row (the fast path); `w` and `x` of equal length.
#[inline(always)]
fn dot_native(w: &[f32], x: &[f32]) -> f32 {
    let (xc, xt) = x.as_chunks::<LANES>();
    let (wc, wt) = w.as_chunks::<LANES>();
    let mut acc = Acc::ZERO;
    for (wa, xa) in wc.iter().zip(xc) {
        acc.mac(wa, halves(xa));
    }
    tail(acc.sum(), wt, xt)
}

/// Four native rows against one `x`, all of equal length: each `x` chunk loaded once, eight
/// independent accumulator registers in flight.
#[inline(always)]
fn dot4_native(w: [&[f32]; 4], x: &[f32]) -> [f32; 4] {
    let (xc, xt) = x.as_chunks::<LANES>();
    let [(a, at), (b, bt), (c, ct), (d, dt)] = w.map(|r| r.as_chunks::<LANES>());
    let mut acc = [Acc::ZERO; 4];
    for ((((xa, wa), wb), wc), wd) in xc.iter().zip(a).zip(b).zip(c).zip(d) {
        let x = halves(xa);
        acc[0].mac(wa, x);
        acc[1].mac(wb, x);
        acc[2].mac(wc, x);
        acc[3].mac(wd, x);
    }
    [
        tail(acc[0].sum(), at, xt),
        tail(acc[1].sum(), bt, xt),
        tail(acc[2].sum(), ct, xt),
        tail(acc[3].sum(), dt, xt),
    ]
}

/// A row of little-endian bytes (unaligned or big-endian target): the same lane order on
/// decoded values, so the same bits as [`dot_native`].
fn dot_bytes(w: F32Le<'_>, x: &[f32]) -> f32 {
    let bytes = w.as_bytes();
    let n = w.len().min(x.len());
    let full = n - n % LANES;
    let mut acc = [0.0f32; LANES];
    let chunks = bytes.chunks_exact(4 * LANES).zip(x.chunks_exact(LANES));
    for (wb, xa) in chunks.take(full / LANES) {
        for (k, (a, wk)) in acc.iter_mut().zip(wb.chunks_exact(4)).enumerate() {
            *a += f32_le(wk) * xa.get(k).copied().unwrap_or(0.0);
        }
    }
    let mut s = reduce(acc);
    for j in full..n {
        s += w.get(j).unwrap_or(0.0) * x.get(j).copied().unwrap_or(0.0);
    }
    s
}

/// Rows as native f32 of the common length with `x` (all aligned), or `None`.
#[inline(always)]
fn native_rows<'w, const R: usize>(
    rows: [F32Le<'w>; R],
    x: &[f32],
) -> Option<([&'w [f32]; R], usize)> {
    let n = rows.iter().map(|r| r.len()).fold(x.len(), usize::min);
    let mut out = [&[][..]; R];
    for (o, r) in out.iter_mut().zip(rows) {
        *o = aligned_f32(r.as_bytes())?.get(..n)?;
    }
    Some((out, n))
}

/// `Σ_j w[j] · x[j]` over the common prefix, in the lane order (module doc).
pub fn dot(w: F32Le<'_>, x: &[f32]) -> f32 {
    match native_rows([w], x) {
        Some(([w], n)) => dot_native(w, x.get(..n).unwrap_or(&[])),
        None => dot_bytes(w, x),
    }
}

/// [`dot`] of four rows with the same `x` in one pass (over the common prefix of all rows and
/// `x`); bit-identical to four [`dot`]s.
pub fn dot4(w: [F32Le<'_>; 4], x: &[f32]) -> [f32; 4] {
    match native_rows(w, x) {
        Some((rows, n)) => dot4_native(rows, x.get(..n).unwrap_or(&[])),
        None => {
            let n = w.iter().map(|r| r.len()).fold(x.len(), usize::min);
            let x = x.get(..n).unwrap_or(&[]);
            w.map(|r| dot_bytes(r, x))
        }
    }
}

/// `out[r] = dot(w.row(r), x) + b[r]` for every `r` in range of `out`, `b` and `w`, four rows
/// per pass; bit-identical to one [`dot`] per row.
pub fn linear(w: MatrixLe<'_>, b: F32Le<'_>, x: &[f32], out: &mut [f32]) {
    kernels::linear_by(w, b, x, out, dot4, dot)
}

/// One GRU step as [`kernels::gru_cell`] (same gate formulas, biases and activations) with the
/// gate sums in the lane order; four units per pass. `h_new` must not alias `h`; units whose
/// biases are missing are left untouched.
pub fn gru_cell(p: &GruParams<'_>, x: &[f32], h: &[f32], h_new: &mut [f32]) {
    let units = h_new.len().min(h.len());
    let h_new = h_new.get_mut(..units).unwrap_or(&mut []);
    let gate_rows = |m: MatrixLe<'_>, gate: usize, j: usize, input: &[f32]| -> [f32; 4] {
        let base = gate * units + j;
        dot4(
            [base, base + 1, base + 2, base + 3].map(|r| m.row(r)),
            input,
        )
    };
    let mut blocks = h_new.chunks_exact_mut(4);
    let mut j = 0;
    for block in &mut blocks {
        let gi = [0, 1, 2].map(|g| gate_rows(p.w_ih, g, j, x));
        let gh = [0, 1, 2].map(|g| gate_rows(p.w_hh, g, j, h));
        for (k, out) in block.iter_mut().enumerate() {
            let u = j + k;
            gate(
                p,
                units,
                u,
                [gi[0][k], gi[1][k], gi[2][k]],
                [gh[0][k], gh[1][k], gh[2][k]],
                h,
                out,
            );
        }
        j += 4;
    }
    for (k, out) in blocks.into_remainder().iter_mut().enumerate() {
        let u = j + k;
        let gi = [0, 1, 2].map(|g| dot(p.w_ih.row(g * units + u), x));
        let gh = [0, 1, 2].map(|g| dot(p.w_hh.row(g * units + u), h));
        gate(p, units, u, gi, gh, h, out);
    }
}

/// The reference's gate arithmetic for unit `u` from its six gate sums (before biases).
#[inline(always)]
fn gate(
    p: &GruParams<'_>,
    units: usize,
    u: usize,
    gi: [f32; 3],
    gh: [f32; 3],
    h: &[f32],
    out: &mut f32,
) {
    let (rz, zz, nz) = (u, units + u, 2 * units + u);
    let biases = (
        p.b_ih.get(rz).zip(p.b_ih.get(zz)).zip(p.b_ih.get(nz)),
        p.b_hh.get(rz).zip(p.b_hh.get(zz)).zip(p.b_hh.get(nz)),
    );
    if let (Some(((bir, biz), bin)), Some(((bhr, bhz), bhn)), Some(&h_u)) =
        (biases.0, biases.1, h.get(u))
    {
        let r = kernels::sigmoid((gi[0] + bir) + (gh[0] + bhr));
        let z = kernels::sigmoid((gi[1] + biz) + (gh[1] + bhz));
        let n = kernels::tanh((gi[2] + bin) + r * (gh[2] + bhn));
        *out = (1.0 - z) * n + z * h_u;
    }
}
