//! Puts this harness's memory.x (QEMU mps2-an386) on the linker path for cortex-m-rt's link.x.
use std::{env, fs, path::PathBuf};

fn main() {
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("copy memory.x to OUT_DIR");
    println!("cargo:rustc-link-search={}", out.display());
    let target = env::var("TARGET").expect("cargo sets TARGET");
    println!("cargo:rustc-env=TARGET_TRIPLE={target}");
}
