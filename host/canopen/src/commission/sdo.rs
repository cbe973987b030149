//! Blocking SDO transfers over a [`BlockingBus`], one at a time, with the bounded retries of
//! `protocol::sdo::client` (timeout → abort, restart, up to `retries` times).
//!
//! Commissioning no longer uses it (the master runs its SDO clients itself); used by `cyclic/`,
//! `modrob-update` and the swarm until those are moved onto the sans-IO master (issue 15).
//! [`SdoFailure`] is also the failure type of [`super::CommissionError::Sdo`].

use protocol::cob::NodeId;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use protocol::wire::CanFrame;

use super::blocking::BlockingBus;
use crate::bus::{BusError, CanBus};

/// Why a transfer failed.
#[derive(Debug, thiserror::Error)]
pub enum SdoFailure {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The server aborted.
    #[error("module aborted with {} ({code:?})", hex(*code))]
    Server {
        /// Abort code.
        code: AbortCode,
    },
    /// We gave up (timeout after every retry, protocol error, CRC, too large).
    #[error("{} ({code:?}) after {attempts} attempt(s)", hex(*code))]
    Local {
        /// Our abort code.
        code: AbortCode,
        /// Attempts made.
        attempts: u8,
    },
}

fn hex(c: AbortCode) -> String {
    format!("abort {:#010x}", c.code())
}

/// What a finished transfer reports besides its data.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TransferNotes {
    /// Restarts after a timeout or CRC error.
    pub retries: u8,
    /// The block upload was refused and repeated segmented.
    pub fell_back: bool,
}

/// Drives `c` to its end. `sent(frames)` is told after every burst how many frames this attempt
/// has sent so far (a retry starts again at 0).
fn pump<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    c: &mut SdoClient,
    tx: &[u8],
    rx: &mut [u8],
    sent: &mut dyn FnMut(usize),
) -> Result<(TransferNotes, Option<usize>), SdoFailure> {
    let mut notes = TransferNotes::default();
    let mut frames = 0usize;
    loop {
        while let Some(f) = c.poll_transmit(tx) {
            link.send(&f)?;
            frames += 1;
        }
        sent(frames);
        match c.poll_event() {
            Some(ClientEvent::Uploaded { len, .. }) => return Ok((notes, Some(len))),
            Some(ClientEvent::Downloaded { .. }) => return Ok((notes, None)),
            Some(ClientEvent::Failed { error, .. }) => {
                return Err(match error {
                    ClientError::ServerAbort(code) => SdoFailure::Server { code },
                    ClientError::LocalAbort(code) => SdoFailure::Local {
                        code,
                        attempts: notes.retries + 1,
                    },
                });
            }
            Some(ClientEvent::Retrying { attempt, .. }) => {
                tracing::debug!(
                    attempt,
                    "SDO transfer timed out or failed its CRC: restarted"
                );
                notes.retries = attempt;
                frames = 0;
            }
            Some(ClientEvent::FellBackToSegmented { .. }) => {
                tracing::debug!("SDO block transfer refused: repeated segmented");
                notes.fell_back = true;
            }
            None => {}
        }
        if !c.is_busy() {
            // Finished without an event (cannot happen with the client's contract); stop.
            return Ok((notes, None));
        }
        let Some(deadline) = c.poll_timeout() else {
            continue;
        };
        match link.recv(deadline)? {
            Some(f) => handle(c, link, &f, rx),
            None => c.handle_timeout(link.now()),
        }
    }
}

fn handle<B: CanBus + ?Sized>(
    c: &mut SdoClient,
    link: &BlockingBus<'_, B>,
    f: &CanFrame,
    rx: &mut [u8],
) {
    c.handle_frame(link.now(), f, rx);
}

/// Uploads (`index`, `sub`) of `node` into `buf`; returns the length.
pub fn upload<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
    index: u16,
    sub: u8,
    mode: Mode,
    buf: &mut [u8],
) -> Result<(usize, TransferNotes), SdoFailure> {
    let mut c = SdoClient::new(node, cfg);
    if c.upload(link.now(), index, sub, mode).is_err() {
        return Err(SdoFailure::Local {
            code: AbortCode::General,
            attempts: 0,
        });
    }
    let (notes, len) = pump(link, &mut c, &[], buf, &mut |_| {})?;
    Ok((len.unwrap_or(0), notes))
}

/// Downloads `data` to (`index`, `sub`) of `node` (expedited when it fits in 4 bytes).
pub fn download<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<TransferNotes, SdoFailure> {
    download_with(
        link,
        node,
        cfg,
        index,
        sub,
        data,
        Mode::Segmented,
        &mut |_| {},
    )
}

/// [`download`] in `mode`; `sent(frames)` is told after every burst how many frames the
/// current attempt has sent (a retry starts again at 0) — for progress reports.
#[allow(clippy::too_many_arguments)]
pub fn download_with<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
    index: u16,
    sub: u8,
    data: &[u8],
    mode: Mode,
    sent: &mut dyn FnMut(usize),
) -> Result<TransferNotes, SdoFailure> {
    let mut c = SdoClient::new(node, cfg);
    if c.download(link.now(), index, sub, data, mode).is_err() {
        return Err(SdoFailure::Local {
            code: AbortCode::General,
            attempts: 0,
        });
    }
    let mut rx = [0u8; 0];
    Ok(pump(link, &mut c, data, &mut rx, sent)?.0)
}
