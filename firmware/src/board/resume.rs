//! The node-ID across the warm reset of a program start or reset (0x1F51): two words in CCM SRAM
//! at [`firmware::layout::RESUME_ADDR`], which neither the bootloader nor the application links
//! (so neither start-up touches them) and which a system reset does not clear. A power-on leaves
//! them random: the word pair counts only with its magic and the complement check.
//!
//! CCM SRAM keeps its contents over a system reset only with the option bit `CCMSRAM_RST` = 1
//! (RM0440, FLASH_OPTR bit 25; 1 is the factory value). With 0 the node-ID is lost at a program
//! start and the module comes back unconfigured (commission it again); [`survives_reset`] lets
//! the board say so at boot.

use firmware::layout::RESUME_ADDR;
use protocol::cob::NodeId;

/// "NODE" in the first word, the node-ID and its complement in the second.
const MAGIC: u32 = u32::from_le_bytes(*b"NODE");

fn words() -> (*mut u32, *mut u32) {
    (RESUME_ADDR as *mut u32, (RESUME_ADDR + 4) as *mut u32)
}

/// The node-ID stored before the last reset, if any; clears it (a later power cycle or a reset
/// for another reason starts unconfigured, as CiA 305 wants).
pub fn take() -> Option<NodeId> {
    let (m, v) = words();
    // SAFETY: RESUME_ADDR is CCM SRAM (always clocked, 32 KiB at 0x1000_0000 on the STM32G474),
    // word-aligned, reserved for this pair by firmware::layout and linked by no binary; volatile
    // accesses only, from the single main thread.
    let (magic, value) = unsafe { (m.read_volatile(), v.read_volatile()) };
    // SAFETY: as above.
    unsafe { m.write_volatile(0) };
    if magic != MAGIC || (value >> 16) as u16 != !(value as u16) {
        return None;
    }
    NodeId::new(value as u8)
}

/// Whether CCM SRAM survives a system reset (option bit `CCMSRAM_RST` = 1).
pub fn survives_reset() -> bool {
    /// FLASH_OPTR (RM0440: FLASH registers at 0x4002_2000, OPTR at offset 0x20).
    const FLASH_OPTR: u32 = 0x4002_2020;
    // SAFETY: a read-only volatile access to a memory-mapped register of the flash interface,
    // always readable; it has no side effects.
    let optr = unsafe { (FLASH_OPTR as *const u32).read_volatile() };
    optr & (1 << 25) != 0
}

/// Keeps `node` for the next start (called just before the reset).
pub fn store(node: NodeId) {
    let (m, v) = words();
    let n = u32::from(node.get());
    // SAFETY: as in `take`.
    unsafe {
        v.write_volatile(n | (u32::from(!(n as u16)) << 16));
        m.write_volatile(MAGIC);
    }
}
