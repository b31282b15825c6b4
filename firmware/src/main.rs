//! Runs an APS policy on a Cortex-M4F from an embedded `weights.bin` over a recorded episode,
//! prints the actions and instruction counts over semihosting, compares them (and a CRC-32 of
//! every Q-value's bits) with the host's, and exits 0 on agreement, 1 otherwise.
//!
//! Three variants: the default runs the f32 `data/weights.bin` on `data/episode.bin`; feature
//! `int8` runs the integer path (`data/weights_int8.bin`, numeric kind 1) on
//! `data/episode_int8.bin` (Q3.12 observations) through `Policy::act_fixed_with_q_values`, so
//! no floating point runs in a decision, and checks a CRC-32 of every Q.12 value; feature
//! `int8-compact` does the same with `W_hh` in `i8` too (`data/weights_int8_compact.bin`,
//! numeric kind 2, on `data/episode_int8_compact.bin`); `int8-interleaved` runs the same
//! numbers with the rows stored in quads (`data/weights_int8_interleaved.bin`, numeric kind 3)
//! on the same episode.
//!
//! Instruction counts: QEMU runs with `-icount shift=5`, so SysTick (core clock) advances a fixed
//! number of ticks per instruction; the ratio is calibrated against `cortex_m::asm::delay(n)`,
//! whose loop (`subs; bne`, cortex-m 0.7.10) executes `2 (n + 1)` instructions.
//! Peak stack: cortex-m-rt's `paint-stack` fills the stack with `0xCCCC_CCCC` before `main`; the
//! lowest scrubbed word gives the deepest use.

#![no_std]
#![no_main]

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::SYST;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};
use runtime::format::Crc32;
use runtime::{AgentState, Policy};
use ufmt::{uwrite, uwriteln};

/// Semihosting's stdout as a `ufmt` writer: the image links no `core::fmt` (its formatting
/// machinery is ≈ 6 KB of flash), and the runtime's errors print through their `uDebug`.
struct Console(Option<hio::HostStream>);

impl Console {
    fn open() -> Self {
        Console(hio::hstdout().ok())
    }
}

impl ufmt::uWrite for Console {
    type Error = ();

    fn write_str(&mut self, s: &str) -> Result<(), ()> {
        self.0.as_mut().ok_or(())?.write_all(s.as_bytes())
    }
}

/// Prints over semihosting, ignoring a host that does not listen.
macro_rules! say {
    ($($arg:tt)*) => {{
        let _ = uwrite!(Console::open(), $($arg)*);
    }};
}

/// [`say!`] and a newline.
macro_rules! sayln {
    ($($arg:tt)*) => {{
        let _ = uwriteln!(Console::open(), $($arg)*);
    }};
}

/// A panic (none is expected: the runtime reports bad input as errors) prints where it
/// happened and fails the run.
#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    match info.location() {
        Some(at) => sayln!("PANIC at {}:{}", at.file(), at.line()),
        None => sayln!("PANIC"),
    }
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Aligns embedded data so the tensor section sits at a 16-byte boundary in flash.
#[repr(C, align(16))]
struct Aligned<T: ?Sized>(T);

/// The interrupt part of the vector table: the MPS2 AN386's 32 external interrupts (QEMU's
/// `mps2-an386` has 32), none enabled here, all on cortex-m-rt's `DefaultHandler`. (Without
/// cortex-m-rt's `device` feature the table has 240 entries: 832 bytes more flash.)
#[link_section = ".vector_table.interrupts"]
#[no_mangle]
static __INTERRUPTS: [unsafe extern "C" fn(); 32] = [DefaultHandler; 32];

extern "C" {
    /// cortex-m-rt's handler for every exception and interrupt without its own.
    fn DefaultHandler();
}

/// What differs between the f32 and the integer firmware.
#[cfg(not(any(feature = "int8", feature = "int8-interleaved")))]
mod variant {
    use super::Aligned;
    use runtime::{ActError, AgentState, Policy};

    pub const NAME: &str = "f32";
    pub static WEIGHTS: &Aligned<[u8]> = &Aligned(*include_bytes!("../data/weights.bin"));
    pub static EPISODE: &[u8] = include_bytes!("../data/episode.bin");
    pub const MAGIC: &[u8; 4] = b"APSE";
    pub const OBS_BYTES: usize = 4;
    pub type Obs = f32;
    pub type Q = f32;
    pub const ZERO_OBS: Obs = 0.0;
    pub const ZERO_Q: Q = 0.0;

    pub fn decode(c: &[u8]) -> Obs {
        f32::from_le_bytes([c[0], c[1], c[2], c[3]])
    }

    pub fn q_bytes(v: Q) -> [u8; 4] {
        v.to_le_bytes()
    }

    pub fn act<const H: usize>(
        policy: &Policy<'_>,
        state: &mut AgentState<H>,
        agent: usize,
        obs: &[Obs],
        avail: &[bool],
        last: Option<usize>,
        q: &mut [Q],
    ) -> Result<usize, ActError> {
        policy
            .act_with_q_values(state, agent, obs, avail, last, q)
            .map(|d| d.action)
    }
}

#[cfg(any(feature = "int8", feature = "int8-interleaved"))]
mod variant {
    use super::Aligned;
    use runtime::{ActError, AgentState, Policy};

    #[cfg(not(any(feature = "int8-compact", feature = "int8-interleaved")))]
    pub const NAME: &str = "int8";
    #[cfg(not(any(feature = "int8-compact", feature = "int8-interleaved")))]
    pub static WEIGHTS: &Aligned<[u8]> = &Aligned(*include_bytes!("../data/weights_int8.bin"));
    #[cfg(not(any(feature = "int8-compact", feature = "int8-interleaved")))]
    pub static EPISODE: &[u8] = include_bytes!("../data/episode_int8.bin");
    #[cfg(feature = "int8-compact")]
    pub const NAME: &str = "int8-compact";
    #[cfg(feature = "int8-compact")]
    pub static WEIGHTS: &Aligned<[u8]> =
        &Aligned(*include_bytes!("../data/weights_int8_compact.bin"));
    #[cfg(all(feature = "int8-interleaved", not(feature = "int8-compact")))]
    pub const NAME: &str = "int8-interleaved";
    #[cfg(all(feature = "int8-interleaved", not(feature = "int8-compact")))]
    pub static WEIGHTS: &Aligned<[u8]> =
        &Aligned(*include_bytes!("../data/weights_int8_interleaved.bin"));
    // Kind 3 decides exactly as kind 2: both replay kind 2's recorded episode.
    #[cfg(any(feature = "int8-compact", feature = "int8-interleaved"))]
    pub static EPISODE: &[u8] = include_bytes!("../data/episode_int8_compact.bin");
    pub const MAGIC: &[u8; 4] = b"APSQ";
    pub const OBS_BYTES: usize = 2;
    pub type Obs = i16;
    pub type Q = i32;
    pub const ZERO_OBS: Obs = 0;
    pub const ZERO_Q: Q = 0;

    pub fn decode(c: &[u8]) -> Obs {
        i16::from_le_bytes([c[0], c[1]])
    }

    pub fn q_bytes(v: Q) -> [u8; 4] {
        v.to_le_bytes()
    }

    pub fn act<const H: usize>(
        policy: &Policy<'_>,
        state: &mut AgentState<H>,
        agent: usize,
        obs: &[Obs],
        avail: &[bool],
        last: Option<usize>,
        q: &mut [Q],
    ) -> Result<usize, ActError> {
        policy
            .act_fixed_with_q_values(state, agent, obs, avail, last, q)
            .map(|d| d.action)
    }
}

use variant::{EPISODE, OBS_BYTES, WEIGHTS, ZERO_OBS, ZERO_Q};

/// State capacity: the largest d_h / d_e this firmware serves.
const H: usize = 64;
const MAX_AGENTS: usize = 8;
const MAX_OBS: usize = 128;
const MAX_ACTIONS: usize = 32;
const SYST_MASK: u32 = 0x00FF_FFFF;

fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    let b = bytes.get(at..at + 4)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

/// SysTick ticks elapsed since `start` (a 24-bit down-counter).
fn ticks_since(start: u32) -> u32 {
    start.wrapping_sub(SYST::get_current()) & SYST_MASK
}

fn fail(msg: &str) -> ! {
    sayln!("FAIL: {}", msg);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

const PAINT: u32 = 0xCCCC_CCCC;

/// Lowest stack address whose paint was scrubbed (cortex-m-rt's `paint-stack` paints the whole
/// stack before `main`; [`repaint_free_stack`] repaints the unused part).
fn lowest_scrubbed() -> usize {
    // SAFETY: only the addresses of the linker symbols are taken; the words between them are
    // RAM reserved for the stack, read with aligned volatile loads (`_stack_end % 4 == 0` is
    // asserted by the linker script).
    unsafe {
        let top = core::ptr::addr_of!(_stack_start) as usize;
        let mut p = core::ptr::addr_of!(_stack_end) as usize;
        while p < top && core::ptr::read_volatile(p as *const u32) == PAINT {
            p += 4;
        }
        p
    }
}

/// Deepest stack use of the whole program so far, in bytes.
fn peak_stack_bytes() -> usize {
    let top = core::ptr::addr_of!(_stack_start) as usize;
    top - lowest_scrubbed()
}

/// Paints the free stack below this function's frame again, so the next scan measures only
/// what runs afterwards.
#[inline(never)]
fn repaint_free_stack() {
    let sp = cortex_m::register::msp::read() as usize;
    // SAFETY: words from `_stack_end` up to 64 bytes below the current stack pointer are unused
    // stack (no interrupts are enabled); aligned volatile stores.
    unsafe {
        let mut p = core::ptr::addr_of!(_stack_end) as usize;
        while p + 64 < sp {
            core::ptr::write_volatile(p as *mut u32, PAINT);
            p += 4;
        }
    }
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap_or_else(|| fail("peripherals taken"));
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(SYST_MASK);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();

    // Calibrate: delay(N) runs 2 (N + 1) instructions (plus a few for the call).
    const CAL: u32 = 1_000_000;
    const CAL_INSTRUCTIONS: u64 = 2 * (CAL as u64 + 1);
    let t = SYST::get_current();
    cortex_m::asm::delay(CAL);
    let cal_ticks = ticks_since(t).max(1);
    sayln!(
        "calibration: delay({}) = {} instructions = {} SysTick ticks",
        CAL,
        CAL_INSTRUCTIONS,
        cal_ticks
    );
    let to_instructions = |ticks: u32| u64::from(ticks) * CAL_INSTRUCTIONS / u64::from(cal_ticks);

    let t = SYST::get_current();
    let policy = Policy::from_bytes(&WEIGHTS.0).unwrap_or_else(|e| {
        sayln!("load error: {:?}", e);
        fail("weights.bin refused")
    });
    let load_ticks = ticks_since(t);
    let spec = *policy.spec();
    sayln!(
        "policy: d_o {} actions {} agents {} d_h {} d_e {}; {} weight bytes, {} MACs/decision; load+validate {} instructions",
        spec.obs_dim,
        spec.n_actions,
        spec.n_agents,
        spec.d_h,
        spec.d_e,
        policy.weight_bytes(),
        policy.macs_per_decision(),
        to_instructions(load_ticks)
    );

    // Episode header.
    sayln!("variant: {}", variant::NAME);
    if EPISODE.get(..4) != Some(variant::MAGIC.as_slice()) {
        fail("episode.bin: bad magic");
    }
    let field = |i: usize| u32_at(EPISODE, 4 + 4 * i).map(|v| v as usize);
    let (Some(steps), Some(agents), Some(obs_dim), Some(n_actions)) =
        (field(0), field(1), field(2), field(3))
    else {
        fail("episode.bin: truncated header")
    };
    if agents > MAX_AGENTS || obs_dim > MAX_OBS || n_actions > MAX_ACTIONS {
        fail("episode.bin: dimensions above this firmware's buffers");
    }
    let record = obs_dim * OBS_BYTES + n_actions + 1;

    let mut states: [Option<AgentState<H>>; MAX_AGENTS] = [const { None }; MAX_AGENTS];
    for slot in states.iter_mut().take(agents) {
        *slot = Some(AgentState::new(&policy).unwrap_or_else(|_| fail("state capacity")));
    }
    let mut last: [Option<usize>; MAX_AGENTS] = [None; MAX_AGENTS];
    let mut crc = Crc32::new();
    let (mut mismatches, mut decisions) = (0u32, 0u64);
    let (mut total_ticks, mut min_ticks, mut max_ticks) = (0u64, u32::MAX, 0u32);
    let mut at = 20;
    for step in 0..steps {
        say!("step {}{}: actions", if step < 10 { " " } else { "" }, step);
        for (agent, (slot, last_action)) in states
            .iter_mut()
            .zip(last.iter_mut())
            .take(agents)
            .enumerate()
        {
            let rec = EPISODE
                .get(at..at + record)
                .unwrap_or_else(|| fail("episode.bin: truncated record"));
            at += record;
            let mut obs = [ZERO_OBS; MAX_OBS];
            for (o, c) in obs
                .iter_mut()
                .zip(rec.chunks_exact(OBS_BYTES).take(obs_dim))
            {
                *o = variant::decode(c);
            }
            let mut avail = [false; MAX_ACTIONS];
            for (a, &b) in avail
                .iter_mut()
                .zip(&rec[obs_dim * OBS_BYTES..obs_dim * OBS_BYTES + n_actions])
            {
                *a = b != 0;
            }
            let expected = usize::from(rec[record - 1]);
            let Some(state) = slot.as_mut() else {
                fail("no state")
            };
            let mut q = [ZERO_Q; MAX_ACTIONS];

            let t = SYST::get_current();
            let decision = variant::act(
                &policy,
                state,
                agent,
                &obs[..obs_dim],
                &avail[..n_actions],
                *last_action,
                &mut q,
            );
            let ticks = ticks_since(t);

            let decision = decision.unwrap_or_else(|e| {
                sayln!("\nact error: {:?}", e);
                fail("act refused the recorded input")
            });
            for &v in &q[..n_actions] {
                crc.update(&variant::q_bytes(v));
            }
            total_ticks += u64::from(ticks);
            min_ticks = min_ticks.min(ticks);
            max_ticks = max_ticks.max(ticks);
            decisions += 1;
            *last_action = Some(decision);
            if decision == expected {
                say!(" {}", decision);
            } else {
                mismatches += 1;
                say!(" {}(host {})", decision, expected);
            }
        }
        sayln!("");
    }
    let host_crc = u32_at(EPISODE, at).unwrap_or_else(|| fail("episode.bin: no Q checksum"));
    let q_crc = crc.finish();

    sayln!(
        "instructions per decision: mean {} min {} max {} ({} decisions)",
        to_instructions((total_ticks / decisions.max(1)) as u32),
        to_instructions(min_ticks),
        to_instructions(max_ticks),
        decisions
    );
    let peak = peak_stack_bytes();

    // Stack of one `act` call alone: repaint, decide once on the first record, scan.
    let mut state = AgentState::<H>::new(&policy).unwrap_or_else(|_| fail("state capacity"));
    let mut obs = [ZERO_OBS; MAX_OBS];
    for (o, c) in obs
        .iter_mut()
        .zip(EPISODE[20..].chunks_exact(OBS_BYTES).take(obs_dim))
    {
        *o = variant::decode(c);
    }
    let avail = [true; MAX_ACTIONS];
    repaint_free_stack();
    let caller_sp = cortex_m::register::msp::read() as usize;
    let mut q = [ZERO_Q; MAX_ACTIONS];
    let d = variant::act(
        &policy,
        &mut state,
        0,
        &obs[..obs_dim],
        &avail[..n_actions],
        None,
        &mut q,
    );
    let act_stack = caller_sp.saturating_sub(lowest_scrubbed());
    if d.is_err() {
        fail("act on the first record");
    }
    sayln!(
        "per-agent state: {} bytes; peak stack: {} bytes (whole program), {} bytes (one act call)",
        core::mem::size_of::<AgentState<H>>(),
        peak,
        act_stack
    );
    sayln!(
        "Q-bits CRC-32: device {:#010x}, host {:#010x}",
        q_crc,
        host_crc
    );
    if mismatches == 0 && q_crc == host_crc {
        sayln!(
            "PASS: {} decisions, actions and Q-value bits identical to the host",
            decisions
        );
        debug::exit(debug::EXIT_SUCCESS);
    } else {
        sayln!("FAIL: {} action mismatches", mismatches);
        debug::exit(debug::EXIT_FAILURE);
    }
    loop {
        cortex_m::asm::wfi();
    }
}
