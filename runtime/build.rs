//! `cfg(aps_dsp)`: the target has the ARMv7E-M DSP extension (`thumbv7em-*`: Cortex-M4/M7), so
//! the integer kernels use `SMLAD`/`SMLALD`/`SXTB16` (`src/dsp.rs`). `cfg(aps_fpu)`: the same
//! with the hard-float ABI (`thumbv7em-none-eabihf`), so the f32 kernels use `VLDM`/`VMLA`
//! (`src/fpu.rs`).
fn main() {
    println!("cargo::rustc-check-cfg=cfg(aps_dsp)");
    println!("cargo::rustc-check-cfg=cfg(aps_fpu)");
    println!("cargo::rerun-if-env-changed=TARGET");
    let target = std::env::var("TARGET").unwrap_or_default();
    if target.starts_with("thumbv7em") {
        println!("cargo::rustc-cfg=aps_dsp");
        // The hard-float ABI: the FPU (FPv4-SP on a Cortex-M4F) is there.
        if target.ends_with("eabihf") {
            println!("cargo::rustc-cfg=aps_fpu");
        }
    }
}
