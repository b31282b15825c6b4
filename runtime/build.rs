//! `cfg(aps_dsp)`: the target has the ARMv7E-M DSP extension (`thumbv7em-*`: Cortex-M4/M7), so
//! the integer kernels use `SMLAD`/`SMLALD`/`SXTB16` (`src/dsp.rs`).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(aps_dsp)");
    println!("cargo::rerun-if-env-changed=TARGET");
    let target = std::env::var("TARGET").unwrap_or_default();
    if target.starts_with("thumbv7em") {
        println!("cargo::rustc-cfg=aps_dsp");
    }
}
