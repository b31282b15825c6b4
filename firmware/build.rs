//! Puts `memory.x` and `device.x` on the linker search path and rebuilds when it or the embedded data change.

use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    std::fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x");
    std::fs::copy("device.x", out.join("device.x")).expect("copy device.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=device.x");
    println!("cargo:rerun-if-changed=data/weights.bin");
    println!("cargo:rerun-if-changed=data/episode.bin");
    println!("cargo:rerun-if-changed=data/weights_int8.bin");
    println!("cargo:rerun-if-changed=data/episode_int8.bin");
    println!("cargo:rerun-if-changed=data/weights_int8_compact.bin");
    println!("cargo:rerun-if-changed=data/episode_int8_compact.bin");
}
