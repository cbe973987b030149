//! SDO transfers of the cyclic master's non-real-time phases (configure, quick stop, enable,
//! stop) that keep the host heartbeat alive and feed the drives' command watchdog in between.

use protocol::cob::NodeId;
use protocol::pdo::TorqueGroup;
use protocol::sdo::client::{ClientConfig, Mode};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use super::{CyclicError, Group};
use crate::bus::CanBus;
use crate::commission::link::Link;
use crate::commission::sdo;

/// SDO helper that keeps the host heartbeat alive between transfers and, once drives are
/// enabled, feeds their command watchdog with zero-torque RPDOs + SYNC at the control period
/// (an enabled drive faults when no torque arrives within its deadline).
pub(super) struct Sdo<'a, B: CanBus + ?Sized> {
    pub(super) link: Link<'a, B>,
    pub(super) cfg: ClientConfig,
    pub(super) heartbeat: Option<(CanFrame, Duration, Instant)>,
    pub(super) feed: Option<(Vec<CanFrame>, Duration, Instant)>,
}

/// Zero-torque group frames followed by SYNC.
pub(super) fn zero_feed(groups: &[Group], sync: CanFrame) -> Vec<CanFrame> {
    let zeros = [0i16; TorqueGroup::JOINTS_PER_FRAME];
    groups
        .iter()
        .filter_map(|g| TorqueGroup::encode(g.cob_id, &zeros[..g.len]))
        .chain(core::iter::once(sync))
        .collect()
}

impl<B: CanBus + ?Sized> Sdo<'_, B> {
    pub(super) fn keep_alive(&mut self) -> Result<(), CyclicError> {
        let now = self.link.now();
        if let Some((f, period, next)) = &mut self.heartbeat
            && now >= *next
        {
            self.link.send(f)?;
            *next = now + *period;
        }
        if let Some((frames, period, next)) = &mut self.feed
            && now >= *next
        {
            for f in frames.iter() {
                self.link.send(f)?;
            }
            *next = now + *period;
        }
        Ok(())
    }

    pub(super) fn write(
        &mut self,
        node: NodeId,
        serial: u32,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<(), CyclicError> {
        self.keep_alive()?;
        sdo::download(&mut self.link, node, self.cfg, index, sub, data).map_err(|source| {
            CyclicError::Sdo {
                node: node.get(),
                serial,
                action: "write",
                index,
                sub,
                source,
            }
        })?;
        Ok(())
    }

    pub(super) fn read_u32(
        &mut self,
        node: NodeId,
        serial: u32,
        index: u16,
        sub: u8,
        size: usize,
    ) -> Result<u32, CyclicError> {
        self.keep_alive()?;
        let mut buf = [0u8; 8];
        let (len, _) = sdo::upload(
            &mut self.link,
            node,
            self.cfg,
            index,
            sub,
            Mode::Segmented,
            &mut buf,
        )
        .map_err(|source| CyclicError::Sdo {
            node: node.get(),
            serial,
            action: "read",
            index,
            sub,
            source,
        })?;
        if len != size {
            return Err(CyclicError::Length {
                node: node.get(),
                serial,
                index,
                sub,
                expected: size,
                got: len,
            });
        }
        let mut b = [0u8; 4];
        b[..size.min(4)].copy_from_slice(&buf[..size.min(4)]);
        Ok(u32::from_le_bytes(b))
    }
}
