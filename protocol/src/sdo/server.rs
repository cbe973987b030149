//! SDO server: one per node, serving the host's SDO client from an [`ObjectDictionary`].
//!
//! Sans-IO. Feed every frame with [`SdoServer::handle_frame`] (frames for other COB-IDs are ignored),
//! call [`SdoServer::handle_timeout`] when [`SdoServer::poll_timeout`] has passed, and after each input
//! drain [`SdoServer::poll_transmit`] (which, during a block upload, reads the next segment from the
//! dictionary — so it takes the dictionary too) and [`SdoServer::poll_event`].
//!
//! Accepts exactly what python-canopen 2.4.1 sends (block upload with `blksize` 127, `pst` 0, CRC
//! requested). Any new initiate request while a transfer runs restarts the server on the new request
//! (the old download is discarded with [`ObjectDictionary::abort_write`]), so a lost abort frame never
//! wedges it. Block uploads re-read ranges after a partial acknowledgement: reads must be repeatable.

use crate::cob::{self, NodeId};
use crate::crc16;
use crate::od::ObjectDictionary;
use crate::sdo::{AbortCode, segments_for};
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;
use crate::wire::sdo::{BlockSegment, Initiate, SdoRequest, SdoResponse, Segment};

/// Server settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServerConfig {
    /// A transfer with no client frame for this long is aborted with [`AbortCode::Timeout`].
    pub timeout: Duration,
    /// Block size offered for block downloads (1..=127 segments per sub-block).
    pub blksize: u8,
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            timeout: Duration::from_millis(1000),
            blksize: 127,
        }
    }
}

/// What the application may want to know about finished transfers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ServerEvent {
    /// A download was committed by the dictionary.
    Downloaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Bytes written.
        len: usize,
    },
    /// An upload completed.
    Uploaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// A transfer ended with an abort (`by_client`: the client sent it; else we did).
    Aborted {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Abort code.
        code: AbortCode,
        /// The abort came from the client.
        by_client: bool,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum UpPhase {
    WaitStart,
    Streaming { next_seq: u8 },
    WaitAck { sent: u8 },
    WaitEnd,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    Idle,
    DownSeg {
        index: u16,
        sub: u8,
        offset: usize,
        toggle: bool,
        size: Option<usize>,
    },
    UpSeg {
        index: u16,
        sub: u8,
        offset: usize,
        toggle: bool,
        size: usize,
    },
    BlockDown {
        index: u16,
        sub: u8,
        crc_on: bool,
        size: Option<usize>,
        /// Bytes staged in the dictionary (excludes `held`).
        offset: usize,
        /// CRC over the staged bytes.
        crc: u16,
        expected: u8,
        /// The segment flagged last, held until the end message says how many bytes are valid.
        held: Option<[u8; 7]>,
    },
    BlockUp {
        index: u16,
        sub: u8,
        crc_on: bool,
        size: usize,
        blksize: u8,
        /// Segments acknowledged so far.
        acked: usize,
        /// CRC over the acknowledged bytes.
        crc: u16,
        phase: UpPhase,
    },
}

impl State {
    fn mux(&self) -> (u16, u8) {
        match *self {
            State::Idle => (0, 0),
            State::DownSeg { index, sub, .. }
            | State::UpSeg { index, sub, .. }
            | State::BlockDown { index, sub, .. }
            | State::BlockUp { index, sub, .. } => (index, sub),
        }
    }
    fn is_download(&self) -> bool {
        matches!(self, State::DownSeg { .. } | State::BlockDown { .. })
    }
}

/// The SDO server of node `node` (listens on 0x600 + node, answers on 0x580 + node).
#[derive(Clone, Debug)]
pub struct SdoServer {
    node: NodeId,
    cfg: ServerConfig,
    state: State,
    deadline: Option<Instant>,
    out: Option<CanFrame>,
    event: Option<ServerEvent>,
}

fn total_len(size: usize) -> usize {
    segments_for(size) * 7
}

impl SdoServer {
    /// A server for `node`. A `cfg.blksize` outside 1..=127 is clamped into it.
    pub fn new(node: NodeId, cfg: ServerConfig) -> Self {
        let cfg = ServerConfig {
            blksize: cfg.blksize.clamp(1, 127),
            ..cfg
        };
        SdoServer {
            node,
            cfg,
            state: State::Idle,
            deadline: None,
            out: None,
            event: None,
        }
    }

    /// The node this server answers for.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// Change the node-ID (after LSS configuration). Any running transfer is dropped.
    pub fn set_node(&mut self, node: NodeId, od: &mut impl ObjectDictionary) {
        self.reset(od);
        self.node = node;
    }

    /// Is a transfer in progress?
    pub fn is_busy(&self) -> bool {
        self.state != State::Idle
    }

    /// Drop any transfer silently (NMT reset communication).
    pub fn reset(&mut self, od: &mut impl ObjectDictionary) {
        if self.state.is_download() {
            let (i, s) = self.state.mux();
            od.abort_write(i, s);
        }
        self.state = State::Idle;
        self.deadline = None;
        self.out = None;
    }

    /// Next frame to send. During a block upload this produces the segments, reading them from `od`.
    #[must_use]
    pub fn poll_transmit(&mut self, od: &mut impl ObjectDictionary) -> Option<CanFrame> {
        if let Some(f) = self.out.take() {
            return Some(f);
        }
        let State::BlockUp {
            index,
            sub,
            size,
            blksize,
            acked,
            phase: UpPhase::Streaming { next_seq },
            ..
        } = self.state
        else {
            return None;
        };
        let g = acked + usize::from(next_seq) - 1;
        let mut data = [0u8; 7];
        let off = g * 7;
        let want = size.saturating_sub(off).min(7);
        match od.read(index, sub, off, &mut data[..want]) {
            Ok(n) if n == want => {}
            Ok(_) => {
                self.abort(index, sub, AbortCode::General);
                return self.out.take();
            }
            Err(code) => {
                self.abort(index, sub, code);
                return self.out.take();
            }
        }
        let last = g + 1 == segments_for(size);
        let seg = BlockSegment {
            seqno: next_seq,
            last,
            data,
        };
        let mut b = [0u8; 8];
        seg.emit(&mut b);
        let phase = if last || next_seq == blksize {
            UpPhase::WaitAck { sent: next_seq }
        } else {
            UpPhase::Streaming {
                next_seq: next_seq + 1,
            }
        };
        if let State::BlockUp { phase: p, .. } = &mut self.state {
            *p = phase;
        }
        CanFrame::new_standard(cob::sdo_tx(self.node), &b)
    }

    /// When [`Self::handle_timeout`] should be called next.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.deadline
    }

    /// Completed transfers and aborts, one at a time (only the latest is kept).
    #[must_use]
    pub fn poll_event(&mut self) -> Option<ServerEvent> {
        self.event.take()
    }

    /// Abort the running transfer if its deadline has passed. Early calls are no-ops.
    pub fn handle_timeout(&mut self, now: Instant, od: &mut impl ObjectDictionary) {
        if let Some(d) = self.deadline
            && now >= d
            && self.state != State::Idle
        {
            let (i, s) = self.state.mux();
            if self.state.is_download() {
                od.abort_write(i, s);
            }
            self.abort(i, s, AbortCode::Timeout);
        }
    }

    fn respond(&mut self, r: SdoResponse) {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        self.out = CanFrame::new_standard(cob::sdo_tx(self.node), &b);
    }

    /// Send an abort and go idle (the caller has already told the dictionary if needed).
    fn abort(&mut self, index: u16, sub: u8, code: AbortCode) {
        self.respond(SdoResponse::Abort { index, sub, code });
        self.event = Some(ServerEvent::Aborted {
            index,
            sub,
            code,
            by_client: false,
        });
        self.state = State::Idle;
        self.deadline = None;
    }

    fn fail(&mut self, od: &mut impl ObjectDictionary, code: AbortCode) {
        let (i, s) = self.state.mux();
        if self.state.is_download() {
            od.abort_write(i, s);
        }
        self.abort(i, s, code);
    }

    /// Process one received frame. Only data frames to 0x600 + node are looked at.
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame, od: &mut impl ObjectDictionary) {
        if frame.cob_id() != Some(cob::sdo_rx(self.node))
            || embedded_can::Frame::is_remote_frame(frame)
        {
            return;
        }
        let bytes = frame.payload();
        let Some(&cmd) = bytes.first() else {
            return; // an empty frame carries no command to answer
        };
        // Inside a block download sub-block every frame is a segment (0x80 = abort).
        if let State::BlockDown { held: None, .. } = self.state
            && cmd != 0x80
        {
            self.block_down_segment(bytes, od);
        } else if let Ok(req) = SdoRequest::parse(bytes) {
            self.request(req, od);
        }
        // Every client frame restarts the protocol timer of a running transfer.
        self.deadline = (self.state != State::Idle).then(|| now + self.cfg.timeout);
    }

    fn request(&mut self, req: SdoRequest, od: &mut impl ObjectDictionary) {
        match req {
            SdoRequest::Abort { index, sub, code } => {
                if self.state != State::Idle {
                    let (i, s) = self.state.mux();
                    if self.state.is_download() {
                        od.abort_write(i, s);
                    }
                    self.state = State::Idle;
                    self.out = None;
                    self.event = Some(ServerEvent::Aborted {
                        index,
                        sub,
                        code,
                        by_client: true,
                    });
                }
            }
            SdoRequest::InitiateDownload { index, sub, kind } => {
                self.reset(od);
                self.initiate_download(index, sub, kind, od);
            }
            SdoRequest::InitiateUpload { index, sub } => {
                self.reset(od);
                self.initiate_upload(index, sub, od);
            }
            SdoRequest::BlockUploadInitiate {
                index,
                sub,
                crc,
                blksize,
                pst,
            } => {
                self.reset(od);
                if !(1..=127).contains(&blksize) {
                    return self.abort(index, sub, AbortCode::InvalidBlockSize);
                }
                let size = match od.size(index, sub) {
                    Ok(n) => n,
                    Err(code) => return self.abort(index, sub, code),
                };
                if pst != 0 && size <= usize::from(pst) {
                    return self.initiate_upload(index, sub, od);
                }
                let Ok(size32) = u32::try_from(size) else {
                    return self.abort(index, sub, AbortCode::LengthTooHigh);
                };
                self.respond(SdoResponse::BlockUploadInitiate {
                    index,
                    sub,
                    crc: true,
                    size: Some(size32),
                });
                self.state = State::BlockUp {
                    index,
                    sub,
                    crc_on: crc,
                    size,
                    blksize,
                    acked: 0,
                    crc: 0,
                    phase: UpPhase::WaitStart,
                };
            }
            SdoRequest::BlockDownloadInitiate {
                index,
                sub,
                crc,
                size,
            } => {
                self.reset(od);
                let size = size.map(|s| s as usize);
                if let Err(code) = od.begin_write(index, sub, size) {
                    return self.abort(index, sub, code);
                }
                self.respond(SdoResponse::BlockDownloadInitiate {
                    index,
                    sub,
                    crc: true,
                    blksize: self.cfg.blksize,
                });
                self.state = State::BlockDown {
                    index,
                    sub,
                    crc_on: crc,
                    size,
                    offset: 0,
                    crc: 0,
                    expected: 1,
                    held: None,
                };
            }
            SdoRequest::DownloadSegment(seg) => self.download_segment(seg, od),
            SdoRequest::UploadSegment { toggle } => self.upload_segment(toggle, od),
            SdoRequest::BlockUploadStart => match self.state {
                State::BlockUp {
                    phase: UpPhase::WaitStart,
                    ..
                } => self.set_up_phase(UpPhase::Streaming { next_seq: 1 }),
                _ => self.fail(od, AbortCode::InvalidCommand),
            },
            SdoRequest::BlockUploadAck { ackseq, blksize } => {
                self.block_up_ack(ackseq, blksize, od)
            }
            SdoRequest::BlockUploadEnd => match self.state {
                State::BlockUp {
                    index,
                    sub,
                    phase: UpPhase::WaitEnd,
                    ..
                } => {
                    self.state = State::Idle;
                    self.event = Some(ServerEvent::Uploaded { index, sub });
                }
                _ => self.fail(od, AbortCode::InvalidCommand),
            },
            SdoRequest::BlockDownloadEnd { unused, crc } => self.block_down_end(unused, crc, od),
            SdoRequest::Unknown(b) => {
                let index = u16::from_le_bytes([b[1], b[2]]);
                if self.state.is_download() {
                    let (i, s) = self.state.mux();
                    od.abort_write(i, s);
                }
                self.abort(index, b[3], AbortCode::InvalidCommand);
            }
        }
    }

    fn set_up_phase(&mut self, p: UpPhase) {
        if let State::BlockUp { phase, .. } = &mut self.state {
            *phase = p;
        }
    }

    fn initiate_download(
        &mut self,
        index: u16,
        sub: u8,
        kind: Initiate,
        od: &mut impl ObjectDictionary,
    ) {
        match kind {
            Initiate::Expedited { len, data } => {
                let data = &data[..usize::from(len)];
                let r = od
                    .begin_write(index, sub, Some(data.len()))
                    .and_then(|()| od.write(index, sub, 0, data, true));
                match r {
                    Ok(()) => {
                        self.respond(SdoResponse::InitiateDownload { index, sub });
                        self.event = Some(ServerEvent::Downloaded {
                            index,
                            sub,
                            len: data.len(),
                        });
                    }
                    Err(code) => {
                        od.abort_write(index, sub);
                        self.abort(index, sub, code);
                    }
                }
            }
            Initiate::Segmented { size } => {
                let size = size.map(|s| s as usize);
                if let Err(code) = od.begin_write(index, sub, size) {
                    return self.abort(index, sub, code);
                }
                self.respond(SdoResponse::InitiateDownload { index, sub });
                self.state = State::DownSeg {
                    index,
                    sub,
                    offset: 0,
                    toggle: false,
                    size,
                };
            }
        }
    }

    fn download_segment(&mut self, seg: Segment, od: &mut impl ObjectDictionary) {
        let State::DownSeg {
            index,
            sub,
            offset,
            toggle,
            size,
        } = self.state
        else {
            return self.fail(od, AbortCode::InvalidCommand);
        };
        if seg.toggle != toggle {
            return self.fail(od, AbortCode::ToggleNotAlternated);
        }
        let end = offset + usize::from(seg.len);
        if let Some(size) = size {
            if end > size {
                return self.fail(od, AbortCode::LengthTooHigh);
            }
            if seg.last && end < size {
                return self.fail(od, AbortCode::LengthTooLow);
            }
        }
        if let Err(code) = od.write(
            index,
            sub,
            offset,
            &seg.data[..usize::from(seg.len)],
            seg.last,
        ) {
            return self.fail(od, code);
        }
        self.respond(SdoResponse::DownloadSegment { toggle });
        if seg.last {
            self.state = State::Idle;
            self.event = Some(ServerEvent::Downloaded {
                index,
                sub,
                len: end,
            });
        } else {
            self.state = State::DownSeg {
                index,
                sub,
                offset: end,
                toggle: !toggle,
                size,
            };
        }
    }

    fn initiate_upload(&mut self, index: u16, sub: u8, od: &mut impl ObjectDictionary) {
        let size = match od.size(index, sub) {
            Ok(n) => n,
            Err(code) => return self.abort(index, sub, code),
        };
        if (1..=4).contains(&size) {
            let mut data = [0u8; 4];
            match od.read(index, sub, 0, &mut data[..size]) {
                Ok(n) if n == size => {}
                Ok(_) => return self.abort(index, sub, AbortCode::General),
                Err(code) => return self.abort(index, sub, code),
            }
            self.respond(SdoResponse::InitiateUpload {
                index,
                sub,
                kind: Initiate::Expedited {
                    len: size as u8,
                    data,
                },
            });
            self.event = Some(ServerEvent::Uploaded { index, sub });
            return;
        }
        let Ok(size32) = u32::try_from(size) else {
            return self.abort(index, sub, AbortCode::LengthTooHigh);
        };
        self.respond(SdoResponse::InitiateUpload {
            index,
            sub,
            kind: Initiate::Segmented { size: Some(size32) },
        });
        self.state = State::UpSeg {
            index,
            sub,
            offset: 0,
            toggle: false,
            size,
        };
    }

    fn upload_segment(&mut self, t: bool, od: &mut impl ObjectDictionary) {
        let State::UpSeg {
            index,
            sub,
            offset,
            toggle,
            size,
        } = self.state
        else {
            return self.fail(od, AbortCode::InvalidCommand);
        };
        if t != toggle {
            return self.abort(index, sub, AbortCode::ToggleNotAlternated);
        }
        let want = size.saturating_sub(offset).min(7);
        let mut data = [0u8; 7];
        match od.read(index, sub, offset, &mut data[..want]) {
            Ok(n) if n == want => {}
            Ok(_) => return self.abort(index, sub, AbortCode::General),
            Err(code) => return self.abort(index, sub, code),
        }
        let end = offset + want;
        let last = end >= size;
        self.respond(SdoResponse::UploadSegment(Segment {
            toggle,
            len: want as u8,
            data,
            last,
        }));
        if last {
            self.state = State::Idle;
            self.event = Some(ServerEvent::Uploaded { index, sub });
        } else {
            self.state = State::UpSeg {
                index,
                sub,
                offset: end,
                toggle: !toggle,
                size,
            };
        }
    }

    fn block_up_ack(&mut self, ackseq: u8, new_blksize: u8, od: &mut impl ObjectDictionary) {
        let State::BlockUp {
            index,
            sub,
            crc_on,
            size,
            acked,
            crc,
            phase,
            ..
        } = self.state
        else {
            return self.fail(od, AbortCode::InvalidCommand);
        };
        let sent = match phase {
            UpPhase::WaitAck { sent } => sent,
            // An ack while still streaming: the client gave up on this sub-block early.
            UpPhase::Streaming { next_seq } => next_seq - 1,
            _ => return self.fail(od, AbortCode::InvalidCommand),
        };
        if ackseq > sent {
            return self.abort(index, sub, AbortCode::InvalidSequence);
        }
        if !(1..=127).contains(&new_blksize) {
            return self.abort(index, sub, AbortCode::InvalidBlockSize);
        }
        let new_acked = acked + usize::from(ackseq);
        let mut crc = crc;
        if crc_on {
            for g in acked..new_acked {
                let off = g * 7;
                let want = size.saturating_sub(off).min(7);
                let mut data = [0u8; 7];
                match od.read(index, sub, off, &mut data[..want]) {
                    Ok(n) if n == want => crc = crc16::update(crc, &data[..want]),
                    Ok(_) => return self.abort(index, sub, AbortCode::General),
                    Err(code) => return self.abort(index, sub, code),
                }
            }
        }
        let phase = if new_acked >= segments_for(size) {
            let unused = (total_len(size) - size) as u8;
            self.respond(SdoResponse::BlockUploadEnd {
                unused,
                crc: if crc_on { crc } else { 0 },
            });
            UpPhase::WaitEnd
        } else {
            UpPhase::Streaming { next_seq: 1 }
        };
        self.state = State::BlockUp {
            index,
            sub,
            crc_on,
            size,
            blksize: new_blksize,
            acked: new_acked,
            crc,
            phase,
        };
    }

    fn block_down_segment(&mut self, bytes: &[u8], od: &mut impl ObjectDictionary) {
        let State::BlockDown {
            index,
            sub,
            crc_on,
            size,
            mut offset,
            mut crc,
            mut expected,
            held: None,
        } = self.state
        else {
            return;
        };
        let Ok(seg) = BlockSegment::parse(bytes) else {
            return self.fail(od, AbortCode::InvalidSequence);
        };
        // A frame that cannot belong to the running sub-block (sequence number beyond the block
        // size, or a "last" segment at a position other than the transfer's last one — e.g. a
        // late duplicate of the initiate request, 0xC2 = seqno 66 + last) is ignored:
        // acknowledging it while the client streams desynchronizes the sub-block count and,
        // without CRC, stores misplaced data.
        let before = (offset / 7 + 1).saturating_sub(usize::from(expected));
        let remaining = size.map(|s| segments_for(s).saturating_sub(before));
        if seg.seqno > self.cfg.blksize
            || (seg.last && remaining.is_some_and(|r| usize::from(seg.seqno) != r))
        {
            return;
        }
        let mut held = None;
        if seg.seqno == expected {
            if seg.last {
                held = Some(seg.data);
            } else {
                if let Some(size) = size
                    && offset + 7 > size
                {
                    return self.fail(od, AbortCode::LengthTooHigh);
                }
                if let Err(code) = od.write(index, sub, offset, &seg.data, false) {
                    return self.fail(od, code);
                }
                if crc_on {
                    crc = crc16::update(crc, &seg.data);
                }
                offset += 7;
            }
            expected += 1;
        }
        if seg.last || seg.seqno >= self.cfg.blksize {
            self.respond(SdoResponse::BlockDownloadAck {
                ackseq: expected - 1,
                blksize: self.cfg.blksize,
            });
            expected = 1;
        }
        self.state = State::BlockDown {
            index,
            sub,
            crc_on,
            size,
            offset,
            crc,
            expected,
            held,
        };
    }

    fn block_down_end(&mut self, unused: u8, their_crc: u16, od: &mut impl ObjectDictionary) {
        let State::BlockDown {
            index,
            sub,
            crc_on,
            size,
            offset,
            crc,
            held: Some(data),
            ..
        } = self.state
        else {
            return self.fail(od, AbortCode::InvalidCommand);
        };
        let len = 7 - usize::from(unused.min(7));
        let total = offset + len;
        if let Some(size) = size
            && total != size
        {
            return self.fail(
                od,
                if total > size {
                    AbortCode::LengthTooHigh
                } else {
                    AbortCode::LengthTooLow
                },
            );
        }
        if crc_on && crc16::update(crc, &data[..len]) != their_crc {
            return self.fail(od, AbortCode::CrcError);
        }
        if let Err(code) = od.write(index, sub, offset, &data[..len], true) {
            return self.fail(od, code);
        }
        self.respond(SdoResponse::BlockDownloadEnd);
        self.state = State::Idle;
        self.event = Some(ServerEvent::Downloaded {
            index,
            sub,
            len: total,
        });
    }
}
