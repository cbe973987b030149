//! Feeds arbitrary frame sequences to the SDO server. Input: repeated `[len, dt, bytes…]` where
//! `len % 9` data bytes follow and `dt` advances virtual time by `dt × 10 ms`. Every answer must be an
//! 8-byte frame on 0x585.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::cob::NodeId;
use protocol::od::ObjectDictionary;
use protocol::sdo::AbortCode;
use protocol::sdo::server::{SdoServer, ServerConfig};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

/// A 1200-byte staged DOMAIN at 0x2000 and a U32 at 0x1000.
struct Od {
    domain: [u8; 1200],
    len: usize,
    stage: [u8; 1200],
    staged: usize,
}

impl ObjectDictionary for Od {
    fn size(&self, index: u16, sub: u8) -> Result<usize, AbortCode> {
        match (index, sub) {
            (0x1000, 0) => Ok(4),
            (0x2000, 0) => Ok(self.len),
            _ => Err(AbortCode::NoObject),
        }
    }
    fn read(
        &mut self,
        index: u16,
        sub: u8,
        offset: usize,
        buf: &mut [u8],
    ) -> Result<usize, AbortCode> {
        let src: &[u8] = match (index, sub) {
            (0x1000, 0) => &[0x92, 0x01, 0x02, 0x00],
            (0x2000, 0) => &self.domain[..self.len],
            _ => return Err(AbortCode::NoObject),
        };
        let n = src.len().saturating_sub(offset).min(buf.len());
        buf[..n].copy_from_slice(&src[offset..offset + n]);
        Ok(n)
    }
    fn begin_write(&mut self, index: u16, _sub: u8, size: Option<usize>) -> Result<(), AbortCode> {
        self.staged = 0;
        match index {
            0x2000 if size.is_some_and(|s| s > 1200) => Err(AbortCode::OutOfMemory),
            0x2000 => Ok(()),
            0x1000 => Err(AbortCode::ReadOnly),
            _ => Err(AbortCode::NoObject),
        }
    }
    fn write(
        &mut self,
        index: u16,
        _sub: u8,
        offset: usize,
        data: &[u8],
        last: bool,
    ) -> Result<(), AbortCode> {
        if index != 0x2000 {
            return Err(AbortCode::NoObject);
        }
        assert_eq!(offset, self.staged, "chunks in order");
        let end = offset + data.len();
        if end > 1200 {
            return Err(AbortCode::OutOfMemory);
        }
        self.stage[offset..end].copy_from_slice(data);
        self.staged = end;
        if last {
            self.domain[..end].copy_from_slice(&self.stage[..end]);
            self.len = end;
        }
        Ok(())
    }
}

fuzz_target!(|data: &[u8]| {
    let node = NodeId::new(5).unwrap();
    let mut server = SdoServer::new(node, ServerConfig::default());
    let mut od = Od {
        domain: [0x5A; 1200],
        len: 1000,
        stage: [0; 1200],
        staged: 0,
    };
    let mut now = Instant::ZERO;
    let mut rest = data;
    while let [len, dt, tail @ ..] = rest {
        let n = usize::from(*len % 9).min(tail.len());
        let (bytes, next) = tail.split_at(n);
        rest = next;
        now += Duration::from_millis(u64::from(*dt) * 10);
        let id = if len & 0x80 != 0 {
            0x605
        } else {
            0x600 + u16::from(*len & 0x7F)
        };
        let Some(frame) = CanFrame::new_standard(id, bytes) else {
            continue;
        };
        server.handle_frame(now, &frame, &mut od);
        server.handle_timeout(now, &mut od);
        let mut count = 0;
        while let Some(out) = server.poll_transmit(&mut od) {
            count += 1;
            assert!(count <= 128);
            assert_eq!(out.cob_id(), Some(0x585));
            assert_eq!(out.payload().len(), 8);
        }
        let _ = server.poll_event();
    }
});
