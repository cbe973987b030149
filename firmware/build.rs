//! Linker setup for the board binaries. Acts only when building for a bare-metal target
//! (`target_os = "none"`) with feature `board`: host builds (tests, clippy, the simulator) are
//! left untouched.
//!
//! cortex-m-rt's `link.x` includes a file named `memory.x` from the linker's search path, so each
//! binary gets its own directory: `OUT_DIR/application/memory.x` (a copy of `memory.x`, the
//! active slot) for `firmware`, `OUT_DIR/bootloader/memory.x` (a copy of `memory-bootloader.x`,
//! 0x08000000) for `bootloader`, each on that binary's link line only.
use std::{env, fs, path::PathBuf};

fn main() {
    println!("cargo:rerun-if-changed=memory.x");
    println!("cargo:rerun-if-changed=memory-bootloader.x");
    println!("cargo:rerun-if-changed=build.rs");
    // The board images only (feature `board`): a bare-metal user of the library alone (the
    // target-test harness) brings its own memory.x, and these must not shadow it.
    if env::var("CARGO_CFG_TARGET_OS").as_deref() != Ok("none")
        || env::var_os("CARGO_FEATURE_BOARD").is_none()
    {
        return;
    }
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    for (bin, dir, script) in [
        ("firmware", "application", "memory.x"),
        ("bootloader", "bootloader", "memory-bootloader.x"),
    ] {
        let d = out.join(dir);
        fs::create_dir_all(&d).expect("create the linker script directory in OUT_DIR");
        fs::copy(script, d.join("memory.x")).expect("copy the linker script to OUT_DIR");
        println!("cargo:rustc-link-arg-bin={bin}=-L{}", d.display());
    }
    println!("cargo:rustc-link-arg-bins=--nmagic");
    println!("cargo:rustc-link-arg-bins=-Tlink.x");
    println!("cargo:rustc-link-arg-bins=-Tdefmt.x");
}
