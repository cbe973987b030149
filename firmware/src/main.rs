//! modrob module firmware — board binary (placeholder while the board module is written).
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(all(target_os = "none", feature = "board"))]
mod board;

#[cfg(not(target_os = "none"))]
fn main() {
    eprintln!(
        "the modrob board firmware runs on thumbv7em-none-eabihf; on the host, use `modrob sim`"
    );
}
