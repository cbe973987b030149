//! SDO frame layouts (CiA 301 §7.2.4.3): 8 data bytes, byte 0 the command specifier, bytes 1–2 the index
//! (LE), byte 3 the sub-index, bytes 4–7 data / size / abort code.
//!
//! Segments of a *block* are context dependent (every byte 0 is a sequence number), so they have their
//! own type [`BlockSegment`]; [`SdoRequest::parse`] / [`SdoResponse::parse`] decode everything else.
//! Frames shorter than 8 bytes are read as if zero-padded (some masters send short frames).

use crate::sdo::AbortCode;

/// Reasons a frame is not a well-formed SDO message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum WireError {
    /// No data byte at all.
    Empty,
    /// A count field is out of range (expedited size, segment unused-byte count, sequence number).
    BadField,
}

/// Data carried by an initiate download request / initiate upload response.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Initiate {
    /// Expedited: `len` (1..=4; 4 when the size is not indicated) bytes in `data`.
    Expedited {
        /// Number of valid bytes.
        len: u8,
        /// Data, zero past `len`.
        data: [u8; 4],
    },
    /// Segmented follows; total size if indicated.
    Segmented {
        /// Indicated size in bytes.
        size: Option<u32>,
    },
}

/// Seven-byte segment payload of a segmented transfer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Segment {
    /// Toggle bit.
    pub toggle: bool,
    /// Valid bytes (0..=7).
    pub len: u8,
    /// Data, zero past `len`.
    pub data: [u8; 7],
    /// No more segments follow (`c` bit).
    pub last: bool,
}

/// Client → server messages (ccs = byte 0 bits 7..5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SdoRequest {
    /// ccs 1: `001x nnes`.
    InitiateDownload { index: u16, sub: u8, kind: Initiate },
    /// ccs 0: `000t nnnc`.
    DownloadSegment(Segment),
    /// ccs 2: 0x40.
    InitiateUpload { index: u16, sub: u8 },
    /// ccs 3: `011t 0000`.
    UploadSegment { toggle: bool },
    /// ccs 4: 0x80 + code.
    Abort {
        index: u16,
        sub: u8,
        code: AbortCode,
    },
    /// ccs 5 cs 0: `1010 0c00` + blksize + pst.
    BlockUploadInitiate {
        index: u16,
        sub: u8,
        crc: bool,
        blksize: u8,
        pst: u8,
    },
    /// ccs 5 cs 3: 0xA3.
    BlockUploadStart,
    /// ccs 5 cs 2: 0xA2 ackseq blksize.
    BlockUploadAck { ackseq: u8, blksize: u8 },
    /// ccs 5 cs 1: 0xA1.
    BlockUploadEnd,
    /// ccs 6 cs 0: `1100 0cs0` + size.
    BlockDownloadInitiate {
        index: u16,
        sub: u8,
        crc: bool,
        size: Option<u32>,
    },
    /// ccs 6 cs 1: `110n nn01` + CRC.
    BlockDownloadEnd { unused: u8, crc: u16 },
    /// Any other command byte (ccs 7), kept verbatim.
    Unknown([u8; 8]),
}

/// Server → client messages (scs = byte 0 bits 7..5).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SdoResponse {
    /// scs 3: 0x60.
    InitiateDownload { index: u16, sub: u8 },
    /// scs 1: `001t 0000`.
    DownloadSegment { toggle: bool },
    /// scs 2: `010x nnes`.
    InitiateUpload { index: u16, sub: u8, kind: Initiate },
    /// scs 0: `000t nnnc`.
    UploadSegment(Segment),
    /// 0x80 + code.
    Abort {
        index: u16,
        sub: u8,
        code: AbortCode,
    },
    /// scs 6 ss 0: `1100 0cs0` + size.
    BlockUploadInitiate {
        index: u16,
        sub: u8,
        crc: bool,
        size: Option<u32>,
    },
    /// scs 6 ss 1: `110n nn01` + CRC.
    BlockUploadEnd { unused: u8, crc: u16 },
    /// scs 5 ss 0: `1010 0c00` + blksize.
    BlockDownloadInitiate {
        index: u16,
        sub: u8,
        crc: bool,
        blksize: u8,
    },
    /// scs 5 ss 2: 0xA2 ackseq blksize.
    BlockDownloadAck { ackseq: u8, blksize: u8 },
    /// scs 5 ss 1: 0xA1.
    BlockDownloadEnd,
    /// Any other command byte, kept verbatim.
    Unknown([u8; 8]),
}

/// One segment of a block transfer: `c seqno(7)` + 7 data bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BlockSegment {
    /// Sequence number 1..=127.
    pub seqno: u8,
    /// Last segment of the whole transfer.
    pub last: bool,
    /// Data (the valid count of the last segment is told by the end message).
    pub data: [u8; 7],
}

fn pad(bytes: &[u8]) -> Result<[u8; 8], WireError> {
    if bytes.is_empty() {
        return Err(WireError::Empty);
    }
    let mut b = [0u8; 8];
    let n = bytes.len().min(8);
    b[..n].copy_from_slice(&bytes[..n]);
    Ok(b)
}

fn mux(b: &[u8; 8]) -> (u16, u8) {
    (u16::from_le_bytes([b[1], b[2]]), b[3])
}

fn u32_at4(b: &[u8; 8]) -> u32 {
    u32::from_le_bytes([b[4], b[5], b[6], b[7]])
}

fn put_mux(out: &mut [u8; 8], cmd: u8, index: u16, sub: u8) {
    out[0] = cmd;
    out[1..3].copy_from_slice(&index.to_le_bytes());
    out[3] = sub;
}

fn parse_initiate(b: &[u8; 8]) -> Initiate {
    let e = b[0] & 0x02 != 0;
    let s = b[0] & 0x01 != 0;
    if e {
        let len = if s { 4 - ((b[0] >> 2) & 0x03) } else { 4 };
        let mut data = [0u8; 4];
        data[..usize::from(len)].copy_from_slice(&b[4..4 + usize::from(len)]);
        Initiate::Expedited { len, data }
    } else {
        Initiate::Segmented {
            size: s.then(|| u32_at4(b)),
        }
    }
}

fn emit_initiate(kind: &Initiate, base: u8, out: &mut [u8; 8]) {
    match *kind {
        Initiate::Expedited { len, data } => {
            let len = len.clamp(1, 4);
            out[0] = base | ((4 - len) << 2) | 0x03;
            out[4..4 + usize::from(len)].copy_from_slice(&data[..usize::from(len)]);
        }
        Initiate::Segmented { size: Some(n) } => {
            out[0] = base | 0x01;
            out[4..8].copy_from_slice(&n.to_le_bytes());
        }
        Initiate::Segmented { size: None } => out[0] = base,
    }
}

fn parse_segment(b: &[u8; 8]) -> Segment {
    let unused = (b[0] >> 1) & 0x07;
    let len = 7 - unused;
    let mut data = [0u8; 7];
    data[..usize::from(len)].copy_from_slice(&b[1..1 + usize::from(len)]);
    Segment {
        toggle: b[0] & 0x10 != 0,
        len,
        data,
        last: b[0] & 0x01 != 0,
    }
}

fn emit_segment(s: &Segment, base: u8, out: &mut [u8; 8]) {
    let len = s.len.min(7);
    out[0] = base | (u8::from(s.toggle) << 4) | ((7 - len) << 1) | u8::from(s.last);
    out[1..1 + usize::from(len)].copy_from_slice(&s.data[..usize::from(len)]);
}

impl SdoRequest {
    /// Decode a client → server frame payload (not a block segment).
    pub fn parse(bytes: &[u8]) -> Result<Self, WireError> {
        let b = pad(bytes)?;
        let (index, sub) = mux(&b);
        Ok(match b[0] >> 5 {
            0 => SdoRequest::DownloadSegment(parse_segment(&b)),
            1 => SdoRequest::InitiateDownload {
                index,
                sub,
                kind: parse_initiate(&b),
            },
            2 => SdoRequest::InitiateUpload { index, sub },
            3 => SdoRequest::UploadSegment {
                toggle: b[0] & 0x10 != 0,
            },
            4 => SdoRequest::Abort {
                index,
                sub,
                code: AbortCode::from_code(u32_at4(&b)),
            },
            5 => match b[0] & 0x03 {
                0 => SdoRequest::BlockUploadInitiate {
                    index,
                    sub,
                    crc: b[0] & 0x04 != 0,
                    blksize: b[4],
                    pst: b[5],
                },
                1 => SdoRequest::BlockUploadEnd,
                2 => SdoRequest::BlockUploadAck {
                    ackseq: b[1],
                    blksize: b[2],
                },
                _ => SdoRequest::BlockUploadStart,
            },
            6 => match b[0] & 0x01 {
                0 => SdoRequest::BlockDownloadInitiate {
                    index,
                    sub,
                    crc: b[0] & 0x04 != 0,
                    size: (b[0] & 0x02 != 0).then(|| u32_at4(&b)),
                },
                _ => SdoRequest::BlockDownloadEnd {
                    unused: (b[0] >> 2) & 0x07,
                    crc: u16::from_le_bytes([b[1], b[2]]),
                },
            },
            _ => SdoRequest::Unknown(b),
        })
    }

    /// Encode into 8 bytes (unused bytes zero).
    pub fn emit(&self, out: &mut [u8; 8]) {
        *out = [0; 8];
        match self {
            SdoRequest::InitiateDownload { index, sub, kind } => {
                put_mux(out, 0, *index, *sub);
                emit_initiate(kind, 0x20, out);
            }
            SdoRequest::DownloadSegment(s) => emit_segment(s, 0x00, out),
            SdoRequest::InitiateUpload { index, sub } => put_mux(out, 0x40, *index, *sub),
            SdoRequest::UploadSegment { toggle } => out[0] = 0x60 | (u8::from(*toggle) << 4),
            SdoRequest::Abort { index, sub, code } => {
                put_mux(out, 0x80, *index, *sub);
                out[4..8].copy_from_slice(&code.code().to_le_bytes());
            }
            SdoRequest::BlockUploadInitiate {
                index,
                sub,
                crc,
                blksize,
                pst,
            } => {
                put_mux(out, 0xA0 | (u8::from(*crc) << 2), *index, *sub);
                out[4] = *blksize;
                out[5] = *pst;
            }
            SdoRequest::BlockUploadStart => out[0] = 0xA3,
            SdoRequest::BlockUploadAck { ackseq, blksize } => {
                out[0] = 0xA2;
                out[1] = *ackseq;
                out[2] = *blksize;
            }
            SdoRequest::BlockUploadEnd => out[0] = 0xA1,
            SdoRequest::BlockDownloadInitiate {
                index,
                sub,
                crc,
                size,
            } => {
                put_mux(
                    out,
                    0xC0 | (u8::from(*crc) << 2) | (u8::from(size.is_some()) << 1),
                    *index,
                    *sub,
                );
                out[4..8].copy_from_slice(&size.unwrap_or(0).to_le_bytes());
            }
            SdoRequest::BlockDownloadEnd { unused, crc } => {
                out[0] = 0xC1 | ((unused & 0x07) << 2);
                out[1..3].copy_from_slice(&crc.to_le_bytes());
            }
            SdoRequest::Unknown(b) => *out = *b,
        }
    }
}

impl SdoResponse {
    /// Decode a server → client frame payload (not a block segment).
    pub fn parse(bytes: &[u8]) -> Result<Self, WireError> {
        let b = pad(bytes)?;
        let (index, sub) = mux(&b);
        Ok(match b[0] >> 5 {
            0 => SdoResponse::UploadSegment(parse_segment(&b)),
            1 => SdoResponse::DownloadSegment {
                toggle: b[0] & 0x10 != 0,
            },
            2 => SdoResponse::InitiateUpload {
                index,
                sub,
                kind: parse_initiate(&b),
            },
            3 => SdoResponse::InitiateDownload { index, sub },
            4 => SdoResponse::Abort {
                index,
                sub,
                code: AbortCode::from_code(u32_at4(&b)),
            },
            5 => match b[0] & 0x03 {
                0 => SdoResponse::BlockDownloadInitiate {
                    index,
                    sub,
                    crc: b[0] & 0x04 != 0,
                    blksize: b[4],
                },
                1 => SdoResponse::BlockDownloadEnd,
                2 => SdoResponse::BlockDownloadAck {
                    ackseq: b[1],
                    blksize: b[2],
                },
                _ => SdoResponse::Unknown(b),
            },
            6 => match b[0] & 0x01 {
                0 => SdoResponse::BlockUploadInitiate {
                    index,
                    sub,
                    crc: b[0] & 0x04 != 0,
                    size: (b[0] & 0x02 != 0).then(|| u32_at4(&b)),
                },
                _ => SdoResponse::BlockUploadEnd {
                    unused: (b[0] >> 2) & 0x07,
                    crc: u16::from_le_bytes([b[1], b[2]]),
                },
            },
            _ => SdoResponse::Unknown(b),
        })
    }

    /// Encode into 8 bytes (unused bytes zero).
    pub fn emit(&self, out: &mut [u8; 8]) {
        *out = [0; 8];
        match self {
            SdoResponse::InitiateDownload { index, sub } => put_mux(out, 0x60, *index, *sub),
            SdoResponse::DownloadSegment { toggle } => out[0] = 0x20 | (u8::from(*toggle) << 4),
            SdoResponse::InitiateUpload { index, sub, kind } => {
                put_mux(out, 0, *index, *sub);
                emit_initiate(kind, 0x40, out);
            }
            SdoResponse::UploadSegment(s) => emit_segment(s, 0x00, out),
            SdoResponse::Abort { index, sub, code } => {
                put_mux(out, 0x80, *index, *sub);
                out[4..8].copy_from_slice(&code.code().to_le_bytes());
            }
            SdoResponse::BlockUploadInitiate {
                index,
                sub,
                crc,
                size,
            } => {
                put_mux(
                    out,
                    0xC0 | (u8::from(*crc) << 2) | (u8::from(size.is_some()) << 1),
                    *index,
                    *sub,
                );
                out[4..8].copy_from_slice(&size.unwrap_or(0).to_le_bytes());
            }
            SdoResponse::BlockUploadEnd { unused, crc } => {
                out[0] = 0xC1 | ((unused & 0x07) << 2);
                out[1..3].copy_from_slice(&crc.to_le_bytes());
            }
            SdoResponse::BlockDownloadInitiate {
                index,
                sub,
                crc,
                blksize,
            } => {
                put_mux(out, 0xA0 | (u8::from(*crc) << 2), *index, *sub);
                out[4] = *blksize;
            }
            SdoResponse::BlockDownloadAck { ackseq, blksize } => {
                out[0] = 0xA2;
                out[1] = *ackseq;
                out[2] = *blksize;
            }
            SdoResponse::BlockDownloadEnd => out[0] = 0xA1,
            SdoResponse::Unknown(b) => *out = *b,
        }
    }
}

impl BlockSegment {
    /// Decode a block segment. Sequence number 0 is invalid (that byte pattern 0x80 is an abort).
    pub fn parse(bytes: &[u8]) -> Result<Self, WireError> {
        let b = pad(bytes)?;
        let seqno = b[0] & 0x7F;
        if seqno == 0 {
            return Err(WireError::BadField);
        }
        let mut data = [0u8; 7];
        data.copy_from_slice(&b[1..8]);
        Ok(BlockSegment {
            seqno,
            last: b[0] & 0x80 != 0,
            data,
        })
    }

    /// Encode into 8 bytes.
    pub fn emit(&self, out: &mut [u8; 8]) {
        out[0] = (self.seqno & 0x7F) | (u8::from(self.last) << 7);
        out[1..8].copy_from_slice(&self.data);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(r: SdoRequest) -> [u8; 8] {
        let mut b = [0; 8];
        r.emit(&mut b);
        assert_eq!(SdoRequest::parse(&b), Ok(r), "request round trip");
        b
    }
    fn resp(r: SdoResponse) -> [u8; 8] {
        let mut b = [0; 8];
        r.emit(&mut b);
        assert_eq!(SdoResponse::parse(&b), Ok(r), "response round trip");
        b
    }

    /// Byte-exact frames per command specifier, from the CiA 301 layouts and the python-canopen trace
    /// (ecosystem-notes §5.2).
    #[test]
    fn known_answer_frames() {
        let exp2 = Initiate::Expedited {
            len: 2,
            data: [1, 2, 0, 0],
        };
        assert_eq!(
            req(SdoRequest::InitiateDownload {
                index: 0x2001,
                sub: 0,
                kind: exp2
            }),
            [0x2b, 0x01, 0x20, 0x00, 0x01, 0x02, 0x00, 0x00]
        );
        for (len, cmd) in [(1u8, 0x2F), (2, 0x2B), (3, 0x27), (4, 0x23)] {
            let kind = Initiate::Expedited { len, data: [0; 4] };
            assert_eq!(
                req(SdoRequest::InitiateDownload {
                    index: 0,
                    sub: 0,
                    kind
                })[0],
                cmd
            );
            assert_eq!(
                resp(SdoResponse::InitiateUpload {
                    index: 0,
                    sub: 0,
                    kind
                })[0],
                cmd + 0x20
            );
        }
        let seg = Initiate::Segmented { size: Some(300) };
        assert_eq!(
            req(SdoRequest::InitiateDownload {
                index: 0x2000,
                sub: 0,
                kind: seg
            }),
            [0x21, 0x00, 0x20, 0x00, 0x2c, 0x01, 0x00, 0x00]
        );
        assert_eq!(
            resp(SdoResponse::InitiateUpload {
                index: 0x2000,
                sub: 0,
                kind: seg
            }),
            [0x41, 0x00, 0x20, 0x00, 0x2c, 0x01, 0x00, 0x00]
        );
        assert_eq!(
            resp(SdoResponse::InitiateDownload {
                index: 0x2001,
                sub: 0
            })[..4],
            [0x60, 1, 0x20, 0]
        );
        assert_eq!(
            req(SdoRequest::InitiateUpload {
                index: 0x1018,
                sub: 4
            })[..4],
            [0x40, 0x18, 0x10, 4]
        );
        assert_eq!(req(SdoRequest::UploadSegment { toggle: false })[0], 0x60);
        assert_eq!(req(SdoRequest::UploadSegment { toggle: true })[0], 0x70);
        assert_eq!(resp(SdoResponse::DownloadSegment { toggle: true })[0], 0x30);
        let s = Segment {
            toggle: true,
            len: 3,
            data: [9, 8, 7, 0, 0, 0, 0],
            last: true,
        };
        assert_eq!(
            req(SdoRequest::DownloadSegment(s)),
            [0x19, 9, 8, 7, 0, 0, 0, 0]
        );
        let s = Segment {
            toggle: false,
            len: 7,
            data: [1; 7],
            last: false,
        };
        assert_eq!(
            resp(SdoResponse::UploadSegment(s)),
            [0x00, 1, 1, 1, 1, 1, 1, 1]
        );
        assert_eq!(
            req(SdoRequest::Abort {
                index: 0x2000,
                sub: 1,
                code: AbortCode::Timeout
            }),
            [0x80, 0x00, 0x20, 0x01, 0x00, 0x00, 0x04, 0x05]
        );
        // python-canopen block upload trace, node 5, 300 bytes.
        assert_eq!(
            req(SdoRequest::BlockUploadInitiate {
                index: 0x2000,
                sub: 0,
                crc: true,
                blksize: 127,
                pst: 0
            }),
            [0xa4, 0x00, 0x20, 0x00, 0x7f, 0x00, 0x00, 0x00]
        );
        assert_eq!(
            resp(SdoResponse::BlockUploadInitiate {
                index: 0x2000,
                sub: 0,
                crc: true,
                size: Some(300)
            }),
            [0xc6, 0x00, 0x20, 0x00, 0x2c, 0x01, 0x00, 0x00]
        );
        assert_eq!(req(SdoRequest::BlockUploadStart)[0], 0xa3);
        assert_eq!(
            req(SdoRequest::BlockUploadAck {
                ackseq: 43,
                blksize: 127
            })[..3],
            [0xa2, 0x2b, 0x7f]
        );
        assert_eq!(
            resp(SdoResponse::BlockUploadEnd {
                unused: 1,
                crc: 0x9536
            })[..3],
            [0xc5, 0x36, 0x95]
        );
        assert_eq!(req(SdoRequest::BlockUploadEnd)[0], 0xa1);
        assert_eq!(
            req(SdoRequest::BlockDownloadInitiate {
                index: 0x2000,
                sub: 0,
                crc: true,
                size: Some(1024)
            }),
            [0xc6, 0x00, 0x20, 0x00, 0x00, 0x04, 0x00, 0x00]
        );
        assert_eq!(
            resp(SdoResponse::BlockDownloadInitiate {
                index: 0x2000,
                sub: 0,
                crc: true,
                blksize: 127
            })[..5],
            [0xa4, 0x00, 0x20, 0x00, 0x7f]
        );
        assert_eq!(
            resp(SdoResponse::BlockDownloadAck {
                ackseq: 5,
                blksize: 127
            })[..3],
            [0xa2, 5, 127]
        );
        assert_eq!(
            req(SdoRequest::BlockDownloadEnd {
                unused: 6,
                crc: 0x1234
            })[..3],
            [0xd9, 0x34, 0x12]
        );
        assert_eq!(resp(SdoResponse::BlockDownloadEnd)[0], 0xa1);
        let mut b = [0; 8];
        BlockSegment {
            seqno: 43,
            last: true,
            data: [0x0d, 0x14, 0x1b, 0x22, 0x29, 0x30, 0],
        }
        .emit(&mut b);
        assert_eq!(b, [0xab, 0x0d, 0x14, 0x1b, 0x22, 0x29, 0x30, 0x00]);
        assert_eq!(BlockSegment::parse(&[0x80]), Err(WireError::BadField));
        assert_eq!(SdoRequest::parse(&[]), Err(WireError::Empty));
        assert!(matches!(
            SdoRequest::parse(&[0xE0]),
            Ok(SdoRequest::Unknown(_))
        ));
    }
}
