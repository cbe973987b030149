//! CRC-16/XMODEM (CRC-16-CCITT, poly 0x1021, init 0x0000, no reflection, no final xor), the checksum of
//! SDO block transfers (CiA 301 §7.2.4.3.16). Computed over the payload bytes only.

use crc::{CRC_16_XMODEM, Crc};

static XMODEM: Crc<u16> = Crc::<u16>::new(&CRC_16_XMODEM);

/// CRC of `data` from the initial value 0.
pub fn checksum(data: &[u8]) -> u16 {
    XMODEM.checksum(data)
}

/// Continue a CRC: `update(update(0, a), b) == checksum(a ++ b)` (valid because XMODEM has no
/// reflection and no final xor, so the register is the result).
pub fn update(crc: u16, data: &[u8]) -> u16 {
    let mut d = XMODEM.digest_with_initial(crc);
    d.update(data);
    d.finalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value() {
        assert_eq!(checksum(b"123456789"), 0x31C3);
        assert_eq!(update(update(0, b"1234"), b"56789"), 0x31C3);
        assert_eq!(checksum(b""), 0);
    }
}
