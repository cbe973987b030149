//! SDO client: runs one transfer at a time against one node's SDO server.
//!
//! Sans-IO, no allocation. Buffers belong to the caller and are lent on every call:
//!
//! * uploads write into `rx_buf` given to [`SdoClient::handle_frame`] (its length is the capacity; a
//!   larger object aborts with [`AbortCode::OutOfMemory`]);
//! * downloads read from `tx_data` given to [`SdoClient::poll_transmit`] — pass the same bytes as to
//!   [`SdoClient::download`] until the transfer ends.
//!
//! After each command or input, drain [`SdoClient::poll_transmit`], then read [`SdoClient::poll_timeout`]
//! and [`SdoClient::poll_event`]. When no answer comes within [`ClientConfig::timeout`], the client sends
//! an abort ([`AbortCode::Timeout`]) and restarts the whole transfer, up to [`ClientConfig::retries`]
//! times ([`ClientEvent::Retrying`]), then reports [`ClientEvent::Failed`]. A block upload that the server
//! refuses with [`AbortCode::InvalidCommand`] is repeated as a segmented upload.
//!
//! **Every transfer ends.** Only a frame that advances the transfer (the expected response, the
//! next segment in sequence, a block acknowledgement) restarts the timeout; a frame on the
//! server's channel that the client ignores (a stale or foreign response, a block segment out of
//! sequence, a repeated acknowledgement that acknowledges nothing) does not, so a server — or a
//! fault — flooding 0x580 + node cannot keep a transfer alive. Each attempt also has a total
//! bound independent of progress: once the size is known (`n` bytes, the download's length or the
//! size the server indicated, else the upload buffer's capacity), an attempt ends at the latest
//! `timeout × (segments_for(n) + 3)` after it started — the time of a server that takes the whole
//! timeout for every frame it owes. A transfer therefore fails at the latest after
//! `(retries + 1)` such attempts.

use crate::cob::{self, NodeId};
use crate::crc16;
use crate::sdo::{AbortCode, segments_for};
use crate::time::{Duration, Instant};
use crate::wire::CanFrame;
use crate::wire::sdo::{BlockSegment, Initiate, SdoRequest, SdoResponse, Segment};

/// Client settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClientConfig {
    /// Longest wait for the server's next frame (python-canopen uses 0.3 s).
    pub timeout: Duration,
    /// Restarts after a timeout or CRC error before giving up.
    pub retries: u8,
    /// Block size asked for in block uploads (1..=127).
    pub blksize: u8,
    /// Request CRC checking in block transfers.
    pub crc: bool,
}

impl Default for ClientConfig {
    fn default() -> Self {
        ClientConfig {
            timeout: Duration::from_millis(300),
            retries: 2,
            blksize: 127,
            crc: true,
        }
    }
}

/// Transfer protocol to use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Mode {
    /// Expedited when the data fits in 4 bytes (downloads; the server chooses for uploads), else segmented.
    Segmented,
    /// Block transfer with CRC (if configured).
    Block,
}

/// Why a transfer failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ClientError {
    /// The server aborted with this code.
    ServerAbort(AbortCode),
    /// We aborted with this code (timeout after retries, toggle, CRC, buffer too small, protocol error).
    LocalAbort(AbortCode),
}

/// Results of transfers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ClientEvent {
    /// Upload finished: `len` bytes are in the front of `rx_buf`.
    Uploaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Bytes received.
        len: usize,
    },
    /// Download confirmed by the server.
    Downloaded {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// The transfer failed for good.
    Failed {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Why.
        error: ClientError,
    },
    /// Restarting after a timeout / CRC error (`attempt` counts from 1).
    Retrying {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// Retry number.
        attempt: u8,
        /// What went wrong.
        reason: AbortCode,
    },
    /// The server refused a block upload; continuing with a segmented upload.
    FellBackToSegmented {
        /// Index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
}

/// Misuse of the command API.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum StartError {
    /// A transfer is still running.
    Busy,
    /// The data does not fit the 32-bit size field.
    TooLong,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Job {
    index: u16,
    sub: u8,
    upload: bool,
    len: usize,
    mode: Mode,
    attempt: u8,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum DownWait {
    Sending { next_seq: u8 },
    Ack { sent: u8 },
    End,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Idle,
    InitUp,
    UpSeg {
        offset: usize,
        toggle: bool,
        size: Option<usize>,
    },
    InitDown,
    DownSeg {
        offset: usize,
        toggle: bool,
    },
    BlkUpInit,
    BlkUp {
        size: Option<usize>,
        acked: usize,
        expected: u8,
        crc_on: bool,
        at_end: bool,
    },
    BlkDownInit,
    BlkDown {
        acked: usize,
        blksize: u8,
        crc_on: bool,
        wait: DownWait,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Tx {
    Nothing,
    Initiate,
    DownSegment,
    Request(SdoRequest),
    BlockEnd,
}

/// An SDO client talking to node `node` (sends on 0x600 + node, listens on 0x580 + node).
#[derive(Clone, Debug)]
pub struct SdoClient {
    node: NodeId,
    cfg: ClientConfig,
    job: Option<Job>,
    phase: Phase,
    deadline: Option<Instant>,
    /// Start of the running attempt (for [`SdoClient::limit`]).
    attempt_start: Instant,
    /// Total bound of the running attempt, once its size is known.
    limit: Option<Instant>,
    first_out: Option<CanFrame>,
    tx: Tx,
    event: Option<ClientEvent>,
}

impl SdoClient {
    /// A client for `node`'s server. `cfg.blksize` is clamped into 1..=127.
    pub fn new(node: NodeId, cfg: ClientConfig) -> Self {
        let cfg = ClientConfig {
            blksize: cfg.blksize.clamp(1, 127),
            ..cfg
        };
        SdoClient {
            node,
            cfg,
            job: None,
            phase: Phase::Idle,
            deadline: None,
            attempt_start: Instant::ZERO,
            limit: None,
            first_out: None,
            tx: Tx::Nothing,
            event: None,
        }
    }

    /// The server's node-ID.
    pub fn node(&self) -> NodeId {
        self.node
    }

    /// Is a transfer running?
    pub fn is_busy(&self) -> bool {
        self.job.is_some()
    }

    /// Start reading (`index`, `sub`). The data will land in the `rx_buf` lent to `handle_frame`.
    pub fn upload(
        &mut self,
        now: Instant,
        index: u16,
        sub: u8,
        mode: Mode,
    ) -> Result<(), StartError> {
        self.start(now, index, sub, true, 0, mode)
    }

    /// Start writing `data.len()` bytes to (`index`, `sub`); pass `data` to every `poll_transmit` until
    /// the transfer ends.
    pub fn download(
        &mut self,
        now: Instant,
        index: u16,
        sub: u8,
        data: &[u8],
        mode: Mode,
    ) -> Result<(), StartError> {
        if u32::try_from(data.len()).is_err() {
            return Err(StartError::TooLong);
        }
        self.start(now, index, sub, false, data.len(), mode)
    }

    /// Give up the running transfer, sending an abort with `code`. No event is reported.
    pub fn cancel(&mut self, code: AbortCode) {
        if let Some(job) = self.job {
            self.send_abort(job.index, job.sub, code);
        }
        self.idle();
    }

    fn start(
        &mut self,
        now: Instant,
        index: u16,
        sub: u8,
        upload: bool,
        len: usize,
        mode: Mode,
    ) -> Result<(), StartError> {
        if self.job.is_some() {
            return Err(StartError::Busy);
        }
        self.job = Some(Job {
            index,
            sub,
            upload,
            len,
            mode,
            attempt: 0,
        });
        self.begin(now);
        Ok(())
    }

    fn begin(&mut self, now: Instant) {
        let Some(job) = self.job else { return };
        self.phase = match (job.upload, job.mode) {
            (true, Mode::Segmented) => Phase::InitUp,
            (true, Mode::Block) => Phase::BlkUpInit,
            (false, Mode::Segmented) => Phase::InitDown,
            (false, Mode::Block) => Phase::BlkDownInit,
        };
        self.tx = Tx::Initiate;
        self.attempt_start = now;
        self.limit = None;
        if !job.upload {
            self.set_limit(job.len);
        }
        self.deadline = Some(now + self.cfg.timeout);
    }

    /// The total bound of the running attempt for a transfer of `len` bytes: a server that takes
    /// the whole timeout for every frame it owes (initiate, every segment, block acks, end).
    fn set_limit(&mut self, len: usize) {
        let frames = u32::try_from(segments_for(len).saturating_add(3)).unwrap_or(u32::MAX);
        self.limit = Some(self.attempt_start + self.cfg.timeout.saturating_mul(frames));
    }

    /// Restarts the per-frame timeout (the transfer advanced), within the attempt's total bound.
    fn restart_timeout(&mut self, now: Instant) {
        let d = now + self.cfg.timeout;
        self.deadline = Some(match self.limit {
            Some(l) => d.min(l),
            None => d,
        });
    }

    fn idle(&mut self) {
        self.job = None;
        self.phase = Phase::Idle;
        self.deadline = None;
        self.limit = None;
        self.tx = Tx::Nothing;
    }

    fn send_abort(&mut self, index: u16, sub: u8, code: AbortCode) {
        let mut b = [0u8; 8];
        SdoRequest::Abort { index, sub, code }.emit(&mut b);
        self.first_out = CanFrame::new_standard(cob::sdo_rx(self.node), &b);
    }

    /// Abort locally and fail (no retry).
    fn fail_local(&mut self, code: AbortCode) {
        if let Some(job) = self.job {
            self.send_abort(job.index, job.sub, code);
            self.event = Some(ClientEvent::Failed {
                index: job.index,
                sub: job.sub,
                error: ClientError::LocalAbort(code),
            });
        }
        self.idle();
    }

    /// Abort locally, then restart if retries remain.
    fn fail_retry(&mut self, now: Instant, code: AbortCode) {
        let Some(mut job) = self.job else { return };
        if job.attempt >= self.cfg.retries {
            return self.fail_local(code);
        }
        self.send_abort(job.index, job.sub, code);
        job.attempt += 1;
        self.job = Some(job);
        self.event = Some(ClientEvent::Retrying {
            index: job.index,
            sub: job.sub,
            attempt: job.attempt,
            reason: code,
        });
        self.begin(now);
    }

    fn done(&mut self, ev: ClientEvent) {
        self.event = Some(ev);
        self.idle();
    }

    /// When [`Self::handle_timeout`] should be called.
    #[must_use]
    pub fn poll_timeout(&self) -> Option<Instant> {
        self.deadline
    }

    /// The outcome of the transfer (only the latest event is kept).
    #[must_use]
    pub fn poll_event(&mut self) -> Option<ClientEvent> {
        self.event.take()
    }

    /// Handle a passed deadline: abort with [`AbortCode::Timeout`] and retry or fail. Early calls are no-ops.
    pub fn handle_timeout(&mut self, now: Instant) {
        if let Some(d) = self.deadline
            && now >= d
        {
            self.fail_retry(now, AbortCode::Timeout);
        }
    }

    /// Next frame to send; `tx_data` is the download's data (ignored for uploads).
    #[must_use]
    pub fn poll_transmit(&mut self, tx_data: &[u8]) -> Option<CanFrame> {
        if let Some(f) = self.first_out.take() {
            return Some(f);
        }
        let job = self.job?;
        let data = &tx_data[..job.len.min(tx_data.len())];
        let mut b = [0u8; 8];
        match core::mem::replace(&mut self.tx, Tx::Nothing) {
            Tx::Nothing => {
                // Block download streams its segments from here.
                let Phase::BlkDown {
                    acked,
                    blksize,
                    crc_on,
                    wait: DownWait::Sending { next_seq },
                } = self.phase
                else {
                    return None;
                };
                let g = acked + usize::from(next_seq) - 1;
                let off = g * 7;
                let n = data.len().saturating_sub(off).min(7);
                let mut seg = [0u8; 7];
                seg[..n].copy_from_slice(&data[off..off + n]);
                let last = g + 1 >= segments_for(job.len);
                BlockSegment {
                    seqno: next_seq,
                    last,
                    data: seg,
                }
                .emit(&mut b);
                let wait = if last || next_seq >= blksize {
                    DownWait::Ack { sent: next_seq }
                } else {
                    DownWait::Sending {
                        next_seq: next_seq + 1,
                    }
                };
                self.phase = Phase::BlkDown {
                    acked,
                    blksize,
                    crc_on,
                    wait,
                };
            }
            Tx::Initiate => {
                let (index, sub) = (job.index, job.sub);
                let req = match self.phase {
                    Phase::InitUp => SdoRequest::InitiateUpload { index, sub },
                    Phase::BlkUpInit => SdoRequest::BlockUploadInitiate {
                        index,
                        sub,
                        crc: self.cfg.crc,
                        blksize: self.cfg.blksize,
                        pst: 0,
                    },
                    Phase::InitDown if (1..=4).contains(&data.len()) => {
                        let mut d = [0u8; 4];
                        d[..data.len()].copy_from_slice(data);
                        SdoRequest::InitiateDownload {
                            index,
                            sub,
                            kind: Initiate::Expedited {
                                len: data.len() as u8,
                                data: d,
                            },
                        }
                    }
                    Phase::InitDown => SdoRequest::InitiateDownload {
                        index,
                        sub,
                        kind: Initiate::Segmented {
                            size: Some(data.len() as u32),
                        },
                    },
                    Phase::BlkDownInit => SdoRequest::BlockDownloadInitiate {
                        index,
                        sub,
                        crc: self.cfg.crc,
                        size: Some(data.len() as u32),
                    },
                    _ => return None,
                };
                req.emit(&mut b);
            }
            Tx::DownSegment => {
                let Phase::DownSeg { offset, toggle } = self.phase else {
                    return None;
                };
                let n = data.len().saturating_sub(offset).min(7);
                let mut seg = [0u8; 7];
                seg[..n].copy_from_slice(&data[offset..offset + n]);
                SdoRequest::DownloadSegment(Segment {
                    toggle,
                    len: n as u8,
                    data: seg,
                    last: offset + n >= data.len(),
                })
                .emit(&mut b);
            }
            Tx::Request(r) => r.emit(&mut b),
            Tx::BlockEnd => {
                let Phase::BlkDown { crc_on, .. } = self.phase else {
                    return None;
                };
                let unused = (segments_for(data.len()) * 7 - data.len()) as u8;
                let crc = if crc_on { crc16::checksum(data) } else { 0 };
                SdoRequest::BlockDownloadEnd { unused, crc }.emit(&mut b);
            }
        }
        CanFrame::new_standard(cob::sdo_rx(self.node), &b)
    }

    /// Process a received frame (others than 0x580 + node are ignored). Upload data goes to `rx_buf`.
    ///
    /// Only a frame that advances the transfer restarts the timeout (see the module docs).
    pub fn handle_frame(&mut self, now: Instant, frame: &CanFrame, rx_buf: &mut [u8]) {
        if frame.cob_id() != Some(cob::sdo_tx(self.node))
            || embedded_can::Frame::is_remote_frame(frame)
        {
            return;
        }
        let before = (self.job, self.phase);
        self.handle_frame_inner(now, frame, rx_buf);
        // Advanced: the job (attempt, mode) or the phase (offset, toggle, sequence, acked) moved.
        // A frame the client ignored left both as they were.
        if self.job.is_some() && (self.job, self.phase) != before {
            if self.limit.is_none()
                && let Some(n) = self.known_size(rx_buf.len())
            {
                self.set_limit(n);
            }
            self.restart_timeout(now);
        }
    }

    /// The upload's size once the server answered the initiate (indicated, else the capacity).
    fn known_size(&self, capacity: usize) -> Option<usize> {
        match self.phase {
            Phase::UpSeg { size, .. } | Phase::BlkUp { size, .. } => Some(size.unwrap_or(capacity)),
            _ => None,
        }
    }

    fn handle_frame_inner(&mut self, now: Instant, frame: &CanFrame, rx_buf: &mut [u8]) {
        let Some(job) = self.job else { return };
        let bytes = frame.payload();
        let Some(&cmd) = bytes.first() else { return };
        if let Phase::BlkUp { at_end: false, .. } = self.phase
            && cmd != 0x80
        {
            return self.block_up_segment(bytes, rx_buf);
        }
        let Ok(resp) = SdoResponse::parse(bytes) else {
            return;
        };
        let (index, sub) = (job.index, job.sub);
        let ok_mux = |i: u16, s: u8| i == index && s == sub;
        match (self.phase, resp) {
            (_, SdoResponse::Abort { code, .. }) => {
                if self.phase == Phase::BlkUpInit && code == AbortCode::InvalidCommand {
                    self.job = Some(Job {
                        mode: Mode::Segmented,
                        ..job
                    });
                    self.begin(now);
                    self.event = Some(ClientEvent::FellBackToSegmented { index, sub });
                } else {
                    self.done(ClientEvent::Failed {
                        index,
                        sub,
                        error: ClientError::ServerAbort(code),
                    });
                }
            }
            (
                Phase::InitUp,
                SdoResponse::InitiateUpload {
                    index: i,
                    sub: s,
                    kind,
                },
            ) if ok_mux(i, s) => match kind {
                Initiate::Expedited { len, data } => {
                    let n = usize::from(len);
                    if n > rx_buf.len() {
                        return self.fail_local(AbortCode::OutOfMemory);
                    }
                    rx_buf[..n].copy_from_slice(&data[..n]);
                    self.done(ClientEvent::Uploaded { index, sub, len: n });
                }
                Initiate::Segmented { size } => {
                    let size = size.map(|s| s as usize);
                    if size.is_some_and(|s| s > rx_buf.len()) {
                        return self.fail_local(AbortCode::OutOfMemory);
                    }
                    self.phase = Phase::UpSeg {
                        offset: 0,
                        toggle: false,
                        size,
                    };
                    self.tx = Tx::Request(SdoRequest::UploadSegment { toggle: false });
                }
            },
            (
                Phase::UpSeg {
                    offset,
                    toggle,
                    size,
                },
                SdoResponse::UploadSegment(seg),
            ) => {
                if seg.toggle != toggle {
                    return self.fail_local(AbortCode::ToggleNotAlternated);
                }
                let n = usize::from(seg.len);
                if offset + n > rx_buf.len() {
                    return self.fail_local(AbortCode::OutOfMemory);
                }
                rx_buf[offset..offset + n].copy_from_slice(&seg.data[..n]);
                let end = offset + n;
                if seg.last {
                    if size.is_some_and(|s| s != end) {
                        return self.fail_local(AbortCode::LengthMismatch);
                    }
                    self.done(ClientEvent::Uploaded {
                        index,
                        sub,
                        len: end,
                    });
                } else {
                    self.phase = Phase::UpSeg {
                        offset: end,
                        toggle: !toggle,
                        size,
                    };
                    self.tx = Tx::Request(SdoRequest::UploadSegment { toggle: !toggle });
                }
            }
            (Phase::InitDown, SdoResponse::InitiateDownload { index: i, sub: s })
                if ok_mux(i, s) =>
            {
                if (1..=4).contains(&job.len) {
                    self.done(ClientEvent::Downloaded { index, sub });
                } else {
                    self.phase = Phase::DownSeg {
                        offset: 0,
                        toggle: false,
                    };
                    self.tx = Tx::DownSegment;
                }
            }
            (Phase::DownSeg { offset, toggle }, SdoResponse::DownloadSegment { toggle: t }) => {
                if t != toggle {
                    return self.fail_local(AbortCode::ToggleNotAlternated);
                }
                let end = offset + job.len.saturating_sub(offset).min(7);
                if end >= job.len {
                    self.done(ClientEvent::Downloaded { index, sub });
                } else {
                    self.phase = Phase::DownSeg {
                        offset: end,
                        toggle: !toggle,
                    };
                    self.tx = Tx::DownSegment;
                }
            }
            (
                Phase::BlkUpInit,
                SdoResponse::BlockUploadInitiate {
                    index: i,
                    sub: s,
                    crc,
                    size,
                },
            ) if ok_mux(i, s) => {
                let size = size.map(|s| s as usize);
                if size.is_some_and(|s| s > rx_buf.len()) {
                    return self.fail_local(AbortCode::OutOfMemory);
                }
                self.phase = Phase::BlkUp {
                    size,
                    acked: 0,
                    expected: 1,
                    crc_on: crc && self.cfg.crc,
                    at_end: false,
                };
                self.tx = Tx::Request(SdoRequest::BlockUploadStart);
            }
            // A server may answer a block upload with a normal upload (pst switch).
            (
                Phase::BlkUpInit,
                SdoResponse::InitiateUpload {
                    index: i, sub: s, ..
                },
            ) if ok_mux(i, s) => {
                self.phase = Phase::InitUp;
                self.handle_frame_inner(now, frame, rx_buf);
            }
            (
                Phase::BlkUp {
                    acked,
                    crc_on,
                    size,
                    at_end: true,
                    ..
                },
                SdoResponse::BlockUploadEnd { unused, crc },
            ) => {
                let Some(total) = (acked * 7).checked_sub(usize::from(unused)) else {
                    return self.fail_local(AbortCode::InvalidCommand);
                };
                if total > rx_buf.len() {
                    return self.fail_local(AbortCode::OutOfMemory);
                }
                if size.is_some_and(|s| s != total) {
                    return self.fail_local(AbortCode::LengthMismatch);
                }
                if crc_on && crc16::checksum(&rx_buf[..total]) != crc {
                    return self.fail_retry(now, AbortCode::CrcError);
                }
                let mut b = [0u8; 8];
                SdoRequest::BlockUploadEnd.emit(&mut b);
                // Sent after the event: the transfer is complete on our side.
                self.first_out = CanFrame::new_standard(cob::sdo_rx(self.node), &b);
                self.done(ClientEvent::Uploaded {
                    index,
                    sub,
                    len: total,
                });
            }
            (
                Phase::BlkDownInit,
                SdoResponse::BlockDownloadInitiate {
                    index: i,
                    sub: s,
                    crc,
                    blksize,
                },
            ) if ok_mux(i, s) => {
                if !(1..=127).contains(&blksize) {
                    return self.fail_local(AbortCode::InvalidBlockSize);
                }
                self.phase = Phase::BlkDown {
                    acked: 0,
                    blksize,
                    crc_on: crc && self.cfg.crc,
                    wait: DownWait::Sending { next_seq: 1 },
                };
            }
            (
                Phase::BlkDown {
                    acked,
                    crc_on,
                    wait: DownWait::Ack { sent },
                    ..
                },
                SdoResponse::BlockDownloadAck { ackseq, blksize },
            ) => {
                if ackseq > sent {
                    return self.fail_local(AbortCode::InvalidSequence);
                }
                if !(1..=127).contains(&blksize) {
                    return self.fail_local(AbortCode::InvalidBlockSize);
                }
                let acked = acked + usize::from(ackseq);
                let wait = if acked >= segments_for(job.len) {
                    self.tx = Tx::BlockEnd;
                    DownWait::End
                } else {
                    DownWait::Sending { next_seq: 1 }
                };
                self.phase = Phase::BlkDown {
                    acked,
                    blksize,
                    crc_on,
                    wait,
                };
            }
            (
                Phase::BlkDown {
                    wait: DownWait::End,
                    ..
                },
                SdoResponse::BlockDownloadEnd,
            ) => self.done(ClientEvent::Downloaded { index, sub }),
            // Frames from an earlier attempt or for another object: ignore.
            (_, SdoResponse::InitiateUpload { .. } | SdoResponse::InitiateDownload { .. }) => {}
            // Segments of an earlier attempt still arriving while this one is initiated (a
            // block the server was streaming when our abort crossed it): ignore. Ignored frames
            // do not restart the timeout, so they cannot keep the attempt alive.
            (
                Phase::InitUp | Phase::BlkUpInit,
                SdoResponse::UploadSegment(_) | SdoResponse::DownloadSegment { .. },
            ) => {}
            _ => self.fail_local(AbortCode::InvalidCommand),
        }
    }

    fn block_up_segment(&mut self, bytes: &[u8], rx_buf: &mut [u8]) {
        let Phase::BlkUp {
            size,
            acked,
            mut expected,
            crc_on,
            ..
        } = self.phase
        else {
            return;
        };
        let Ok(seg) = BlockSegment::parse(bytes) else {
            return self.fail_local(AbortCode::InvalidSequence);
        };
        // A frame that cannot belong to the running sub-block (sequence number beyond the block
        // size, or a "last" segment at a position other than the transfer's last one —
        // e.g. a late duplicate of the initiate response, 0xC6 = seqno 70 + last) is ignored:
        // acknowledging it while the server is still streaming would desynchronize the
        // sub-block count and, without CRC, accept misplaced data.
        let remaining = size.map(|s| segments_for(s).saturating_sub(acked));
        if seg.seqno > self.cfg.blksize
            || (seg.last && remaining.is_some_and(|r| usize::from(seg.seqno) != r))
        {
            return;
        }
        let mut at_end = false;
        if seg.seqno == expected {
            let g = acked + usize::from(seg.seqno) - 1;
            let off = g * 7;
            let room = rx_buf.len().saturating_sub(off).min(7);
            if room < 7 && !seg.last {
                return self.fail_local(AbortCode::OutOfMemory);
            }
            let start = off.min(rx_buf.len());
            rx_buf[start..start + room].copy_from_slice(&seg.data[..room]);
            expected += 1;
            at_end = seg.last;
        }
        if seg.last || seg.seqno >= self.cfg.blksize {
            self.tx = Tx::Request(SdoRequest::BlockUploadAck {
                ackseq: expected - 1,
                blksize: self.cfg.blksize,
            });
            self.phase = Phase::BlkUp {
                size,
                acked: acked + usize::from(expected - 1),
                expected: 1,
                crc_on,
                at_end,
            };
        } else {
            self.phase = Phase::BlkUp {
                size,
                acked,
                expected,
                crc_on,
                at_end: false,
            };
        }
    }
}
