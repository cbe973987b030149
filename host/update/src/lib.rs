//! Firmware update over CAN, the host side of CiA 302-3 program download: update images
//! (`modrob firmware pack`) and the update of one node (`modrob firmware update`).
//!
//! The sequence [`update`] drives (each step bounded):
//! 1. read 0x1018 (vendor, product code, serial), 0x1F56:1 (running software id); refuse an image
//!    for another product code unless allowed;
//! 2. NMT *enter pre-operational* to the node (program download is refused in operational; a
//!    drive enabled in operational stops, brake closed, when its node leaves operational);
//! 3. 0x1F51:1 ← 0 (stop: torque is refused from now on), ← 3 (clear);
//! 4. SDO block download (CRC on) of the image to 0x1F50:1 — the module streams it into its dfu
//!    slot and verifies the CRC-32 read back from flash before it answers the last block;
//! 5. 0x1F57:1 must say *verified, waiting for start*; 0x1F51:1 ← 1 (start): the module resets,
//!    its boot decision installs the image (backup of the old one first), boots it on trial, the
//!    image confirms itself;
//! 6. wait for the node's boot-up, read 0x1F56:1 and 0x1F57:1: updated, or rolled back.

use std::fmt;

use protocol::cob::{self, NodeId};
use protocol::image::{HEADER_LEN, IMAGE_OFFSET, ImageHeader, crc32};
use protocol::profile::{self as od, flash_status as fs};
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, Mode};
use protocol::time::Duration;

use modrob_canopen::bus::{BusError, CanBus};
use modrob_canopen::commission::blocking::BlockingBus;
use modrob_canopen::commission::sdo::{self, SdoFailure};

/// Largest update image the host reads, bytes (a slot of the board is 152 KiB).
pub const MAX_IMAGE_LEN: usize = 1024 * 1024;

/// A software identification as modrob packs it: `major << 24 | minor << 16 | patch`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SoftwareId(pub u32);

impl fmt::Display for SoftwareId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let v = self.0;
        write!(
            f,
            "{}.{}.{} ({v:#010x})",
            v >> 24,
            (v >> 16) & 0xFF,
            v & 0xFFFF
        )
    }
}

/// Why a software identification does not parse (`modrob firmware pack --version`).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SoftwareIdError {
    /// `0x…` with something that is not a 32-bit hexadecimal number.
    #[error("'{text}': not a 32-bit hexadecimal number after 0x")]
    Hex { text: String },
    /// Not three dot-separated parts.
    #[error("'{text}': expected MAJOR.MINOR.PATCH or 0xHEX")]
    Shape { text: String },
    /// A part is not a decimal number.
    #[error("'{text}': {part} '{value}' is not a number")]
    NotANumber {
        text: String,
        part: &'static str,
        value: String,
    },
    /// A part is out of its range.
    #[error("'{text}': {part} {value} exceeds {max}")]
    Range {
        text: String,
        part: &'static str,
        value: u32,
        max: u32,
    },
}

impl std::str::FromStr for SoftwareId {
    type Err = SoftwareIdError;
    /// `MAJOR.MINOR.PATCH` (major, minor ≤ 255, patch ≤ 65535) or `0x…` (a raw 0x1F56 value).
    fn from_str(s: &str) -> Result<Self, SoftwareIdError> {
        let text = || s.to_owned();
        if let Some(hex) = s.strip_prefix("0x") {
            return u32::from_str_radix(hex, 16)
                .map(SoftwareId)
                .map_err(|_| SoftwareIdError::Hex { text: text() });
        }
        let parts: Vec<&str> = s.split('.').collect();
        let [a, b, c] = parts.as_slice() else {
            return Err(SoftwareIdError::Shape { text: text() });
        };
        let num = |x: &str, max: u32, part: &'static str| -> Result<u32, SoftwareIdError> {
            let value: u32 = x.parse().map_err(|_| SoftwareIdError::NotANumber {
                text: text(),
                part,
                value: x.to_owned(),
            })?;
            if value > max {
                return Err(SoftwareIdError::Range {
                    text: text(),
                    part,
                    value,
                    max,
                });
            }
            Ok(value)
        };
        Ok(SoftwareId(
            num(a, 255, "major")? << 24 | num(b, 255, "minor")? << 16 | num(c, 65535, "patch")?,
        ))
    }
}

/// Builds an update image: header, 0xFF up to [`IMAGE_OFFSET`], then `program`.
pub fn pack(vendor_id: u32, product_code: u32, id: SoftwareId, program: &[u8]) -> Vec<u8> {
    let h = ImageHeader::for_program(vendor_id, product_code, id.0, program);
    let mut out = vec![0xFF; IMAGE_OFFSET as usize];
    out[..HEADER_LEN].copy_from_slice(&h.to_bytes());
    out.extend_from_slice(program);
    out
}

/// Why an update image file is not valid (byte offsets into the file).
#[derive(Debug, thiserror::Error)]
pub enum ImageFileError {
    /// Shorter than the header area.
    #[error("{len} bytes: an update image has at least {min} (header and padding)")]
    Short { len: usize, min: usize },
    /// The header does not check.
    #[error("header: {0}")]
    Header(protocol::image::ImageError),
    /// The file length disagrees with the header's program length.
    #[error(
        "{len} bytes, but the header (bytes 20..24) says {expected} (512 + program of {program})"
    )]
    Length {
        len: usize,
        expected: u64,
        program: u32,
    },
    /// The program's CRC-32 does not match the header.
    #[error(
        "program (bytes 512..{end}): CRC-32 {computed:#010x}, header (bytes 24..28) says {stored:#010x}"
    )]
    Crc {
        end: usize,
        stored: u32,
        computed: u32,
    },
}

/// Checks an update image file completely (header, length, program CRC).
pub fn check_image(bytes: &[u8]) -> Result<ImageHeader, ImageFileError> {
    if bytes.len() < IMAGE_OFFSET as usize {
        return Err(ImageFileError::Short {
            len: bytes.len(),
            min: IMAGE_OFFSET as usize,
        });
    }
    let mut h = [0u8; HEADER_LEN];
    h.copy_from_slice(&bytes[..HEADER_LEN]);
    let hdr = ImageHeader::parse(&h, u32::MAX - IMAGE_OFFSET).map_err(ImageFileError::Header)?;
    if bytes.len() as u64 != hdr.image_len() {
        return Err(ImageFileError::Length {
            len: bytes.len(),
            expected: hdr.image_len(),
            program: hdr.length,
        });
    }
    let computed = crc32(&bytes[IMAGE_OFFSET as usize..]);
    if computed != hdr.crc {
        return Err(ImageFileError::Crc {
            end: bytes.len(),
            stored: hdr.crc,
            computed,
        });
    }
    Ok(hdr)
}

/// Settings of [`update`].
#[derive(Clone, Copy, Debug)]
pub struct UpdateOptions {
    /// SDO client settings (timeout per frame, retries).
    pub sdo: ClientConfig,
    /// Flash an image whose product code differs from the module's 0x1018:2.
    pub allow_other_product: bool,
    /// Longest wait for the boot-up after "start" (install, trial boot, possibly rollback).
    pub boot_timeout: Duration,
    /// Total bound of the download, bus time.
    pub download_timeout: Duration,
}

impl UpdateOptions {
    /// Settings for a real bus (or socketcand): 300 ms per SDO frame, 10 s to boot, 60 s download.
    pub fn real_bus() -> Self {
        UpdateOptions {
            sdo: ClientConfig::default(),
            allow_other_product: false,
            boot_timeout: Duration::from_millis(10_000),
            download_timeout: Duration::from_millis(60_000),
        }
    }
}

/// What an update did.
#[derive(Clone, Debug, PartialEq)]
pub struct UpdateReport {
    /// The node.
    pub node: u8,
    /// 0x1018:4.
    pub serial: u32,
    /// 0x1018:2.
    pub product_code: u32,
    /// 0x1F56:1 before.
    pub old: SoftwareId,
    /// 0x1F56:1 after the boot-up.
    pub new: SoftwareId,
    /// The image's software id.
    pub image: SoftwareId,
    /// The update did not confirm: the module rolled back to `old`.
    pub rolled_back: bool,
    /// 0x1F57:1 after the boot-up.
    pub flash_status: u32,
    /// Image bytes downloaded.
    pub bytes: usize,
    /// Bus time of the block download (initiate to end confirmed).
    pub download_time: Duration,
    /// Bus time of the whole update (first request to the read-back after boot-up).
    pub total_time: Duration,
    /// Frames sent / received by the host during the update.
    pub frames: (u64, u64),
}

/// Why an update failed. The module's state is named in each case.
#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    /// The image file is not valid.
    #[error("image: {0}")]
    Image(#[from] ImageFileError),
    /// The image is for another product.
    #[error(
        "node {node} (serial {serial}) is product code {module} (0x1018:2), the image is for product code {image}: refused, the module is unchanged (--allow-other-product flashes it anyway)"
    )]
    Product {
        node: u8,
        serial: u32,
        module: u32,
        image: u32,
    },
    /// A step failed.
    #[error("node {node}: {step}: {cause}")]
    Step {
        node: u8,
        step: &'static str,
        cause: String,
    },
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
}

fn step(node: u8, step: &'static str) -> impl Fn(SdoFailure) -> UpdateError {
    move |e| UpdateError::Step {
        node,
        step,
        cause: explain(&e),
    }
}

/// An SDO failure, with what the module's abort means for a program download.
fn explain(e: &SdoFailure) -> String {
    let hint = match e {
        SdoFailure::Server { code } => match code {
            AbortCode::CannotStoreDeviceState => {
                " — the module must be pre-operational with its drive disabled and its program stopped"
            }
            AbortCode::NoObject | AbortCode::NoSubIndex | AbortCode::UnsupportedAccess => {
                " — the module's firmware has no program download (CiA 302-3)"
            }
            AbortCode::CannotStore => " — the image did not verify (see 0x1F57)",
            AbortCode::HardwareError => " — flash error in the module",
            _ => "",
        },
        _ => "",
    };
    format!("{e}{hint}")
}

fn read_u32<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
    index: u16,
    sub: u8,
) -> Result<u32, SdoFailure> {
    let mut b = [0u8; 4];
    let (n, _) = sdo::upload(link, node, cfg, index, sub, Mode::Segmented, &mut b)?;
    Ok(u32::from_le_bytes(b)
        & if n >= 4 {
            u32::MAX
        } else {
            (1u32 << (8 * n)) - 1
        })
}

/// Updates `node`'s firmware with `image` (an update file, see [`pack`]); `progress(sent,
/// total)` is called as the download goes.
pub fn update<B: CanBus + ?Sized>(
    bus: &mut B,
    node: NodeId,
    image: &[u8],
    opts: &UpdateOptions,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<UpdateReport, UpdateError> {
    let hdr = check_image(image)?;
    let mut link = BlockingBus::new(bus);
    let t0 = link.now();
    let n = node.get();
    // Frames still queued from an earlier, failed attempt (e.g. the answers of a module that
    // rebooted under a block download) must not be taken for answers to this one.
    let settle = link.now() + Duration::from_millis(2);
    link.drain_until(settle)?;
    let cfg = opts.sdo;
    let product =
        read_u32(&mut link, node, cfg, od::IDENTITY, 2).map_err(step(n, "reading 0x1018:2"))?;
    let serial =
        read_u32(&mut link, node, cfg, od::IDENTITY, 4).map_err(step(n, "reading 0x1018:4"))?;
    let old = read_u32(&mut link, node, cfg, od::PROGRAM_SOFTWARE_ID, 1)
        .map_err(step(n, "reading 0x1F56:1 (software identification)"))?;
    if product != hdr.product_code && !opts.allow_other_product {
        return Err(UpdateError::Product {
            node: n,
            serial,
            module: product,
            image: hdr.product_code,
        });
    }
    // Pre-operational, then stop and clear.
    link.nmt(0x80, Some(node))?;
    let settle = link.now() + Duration::from_millis(2);
    link.drain_until(settle)?;
    sdo::download(
        &mut link,
        node,
        cfg,
        od::PROGRAM_CONTROL,
        1,
        &[od::PROGRAM_STOP as u8],
    )
    .map_err(step(n, "stop (0x1F51:1 = 0)"))?;
    sdo::download(
        &mut link,
        node,
        cfg,
        od::PROGRAM_CONTROL,
        1,
        &[od::PROGRAM_CLEAR as u8],
    )
    .map_err(step(n, "clear (0x1F51:1 = 3)"))?;
    // The download.
    let d0 = link.now();
    let prev = link.bound(
        format!("program download to node {n}"),
        opts.download_timeout,
    );
    let r = block_download(&mut link, node, cfg, image, progress);
    link.restore_bound(prev, Duration::ZERO);
    r.map_err(|e| match e {
        SdoFailure::Bus(b) => UpdateError::Bus(b),
        e => step(n, "download to 0x1F50:1")(e),
    })?;
    let download_time = link.now() - d0;
    let st = read_u32(&mut link, node, cfg, od::FLASH_STATUS, 1)
        .map_err(step(n, "reading 0x1F57:1 (flash status)"))?;
    if st & fs::READY == 0 {
        return Err(UpdateError::Step {
            node: n,
            step: "after the download",
            cause: format!(
                "0x1F57:1 = {st:#010x}: the image is not marked verified (error code {}); the old image stays",
                (st & fs::ERROR_MASK) >> 1
            ),
        });
    }
    // Start: reset, install, trial boot, confirm (or rollback).
    link.take_unsolicited();
    sdo::download(
        &mut link,
        node,
        cfg,
        od::PROGRAM_CONTROL,
        1,
        &[od::PROGRAM_START as u8],
    )
    .map_err(step(n, "start (0x1F51:1 = 1)"))?;
    wait_boot_up(&mut link, node, opts.boot_timeout)?;
    let new = read_u32(&mut link, node, cfg, od::PROGRAM_SOFTWARE_ID, 1)
        .map_err(step(n, "reading 0x1F56:1 after the boot-up"))?;
    let st = read_u32(&mut link, node, cfg, od::FLASH_STATUS, 1)
        .map_err(step(n, "reading 0x1F57:1 after the boot-up"))?;
    let rolled_back = st & fs::ROLLED_BACK != 0 || new != hdr.software_id;
    Ok(UpdateReport {
        node: n,
        serial,
        product_code: product,
        old: SoftwareId(old),
        new: SoftwareId(new),
        image: SoftwareId(hdr.software_id),
        rolled_back,
        flash_status: st,
        bytes: image.len(),
        download_time,
        total_time: link.now() - t0,
        frames: (link.sent, link.received),
    })
}

fn wait_boot_up<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    timeout: Duration,
) -> Result<(), UpdateError> {
    let deadline = link.now() + timeout;
    let id = cob::heartbeat(node);
    loop {
        match link.recv(deadline)? {
            Some(f) if f.cob_id() == Some(id) && f.payload() == [0] => return Ok(()),
            Some(_) => {
                link.take_unsolicited();
            }
            None => {
                return Err(UpdateError::Step {
                    node: node.get(),
                    step: "waiting for the boot-up after start",
                    cause: format!(
                        "no boot-up within {} ms (a power cut during the install leaves the module without its node-ID: commission the arm and retry)",
                        timeout.as_micros() / 1000
                    ),
                });
            }
        }
    }
}

/// SDO block download of `data` to 0x1F50:1 with progress (segments sent × 7, clamped; shown
/// every 5 %, from 0 again after a retry) — `commission::sdo::download_with` drives the client.
fn block_download<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
    data: &[u8],
    progress: &mut dyn FnMut(usize, usize),
) -> Result<(), SdoFailure> {
    let total = data.len();
    let mut shown = 0usize;
    let mut last_frames = 0usize;
    let mut sent_frames = |frames: usize| {
        if frames < last_frames {
            shown = 0; // a retry started over
        }
        last_frames = frames;
        let sent = (frames.saturating_sub(1) * 7).min(total);
        if sent >= shown + total / 20 || (sent == total && shown != total) {
            shown = sent;
            progress(sent, total);
        }
    };
    let r = sdo::download_with(
        link,
        node,
        cfg,
        od::PROGRAM_DATA,
        1,
        data,
        Mode::Block,
        &mut sent_frames,
    );
    // Boot-ups and EMCYs seen during the download are not this command's business.
    link.take_unsolicited();
    r?;
    if shown != total {
        progress(total, total);
    }
    Ok(())
}

#[cfg(test)]
mod software_id_tests {
    use super::{SoftwareId, SoftwareIdError};

    #[test]
    fn versions_parse_and_bad_ones_name_the_part() {
        assert_eq!("1.2.3".parse(), Ok(SoftwareId(0x0102_0003)));
        assert_eq!("0x01020003".parse(), Ok(SoftwareId(0x0102_0003)));
        assert!(matches!(
            "1.256.0".parse::<SoftwareId>(),
            Err(SoftwareIdError::Range {
                part: "minor",
                value: 256,
                max: 255,
                ..
            })
        ));
        assert!(matches!(
            "1.x.0".parse::<SoftwareId>(),
            Err(SoftwareIdError::NotANumber { part: "minor", .. })
        ));
        assert!(matches!(
            "1.2".parse::<SoftwareId>(),
            Err(SoftwareIdError::Shape { .. })
        ));
        assert!(matches!(
            "0xZZ".parse::<SoftwareId>(),
            Err(SoftwareIdError::Hex { .. })
        ));
        let e = "1.2.70000".parse::<SoftwareId>().unwrap_err().to_string();
        assert_eq!(e, "'1.2.70000': patch 70000 exceeds 65535");
    }
}
