//! The one bus interface the host's CANopen master uses, and its backends.
//!
//! * [`CanBus`]: `send`, `recv(deadline)`, `now`. Time is the bus's own clock: virtual time for
//!   the in-process simulated bus (waiting advances the simulation), a monotonic wall clock
//!   (µs since the backend was opened) otherwise.
//! * Backends: [`socketcand::SocketcandBus`] (TCP, talks to `modrob sim --socketcand` or a real
//!   socketcand daemon), [`socketcan::SocketCanBus`] (Linux kernel CAN, `can0`/`vcan0`), and the
//!   simulated bus (`sim::world::SimBusClient`, adapted in `modrob_lab::sim_bus`: this crate
//!   never depends on `sim`).
//! * [`addr::BusAddr`]: parsing of `--bus` addresses.

pub mod addr;
pub mod socketcan;
pub mod socketcand;
pub mod trace;

use protocol::time::Instant;
use protocol::wire::CanFrame;

pub use addr::{BusAddr, BusAddrError};

/// A failure of the bus backend (not of a CANopen exchange).
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// Opening or using the transport failed (socket, TCP); `what` names the endpoint.
    #[error("{what}: {cause}")]
    Io {
        /// The endpoint or operation, e.g. `socketcand 127.0.0.1:29536/can0: connect`.
        what: String,
        /// The OS error (part of the message, deliberately not an error `source`: a report
        /// printed with its cause chain would say it twice).
        cause: std::io::Error,
    },
    /// The peer broke the protocol (e.g. a socketcand server answered something unexpected).
    #[error("{what}: protocol error: {detail}")]
    Protocol {
        /// The endpoint.
        what: String,
        /// What was received or expected.
        detail: String,
    },
    /// The host's controller is bus-off.
    #[error("bus-off")]
    BusOff,
    /// The connection was closed by the peer.
    #[error("{0}: connection closed")]
    Closed(String),
    /// Frames were lost before the host read them (reported once).
    #[error("receive overrun: frames were lost")]
    Overrun,
    /// The backend cannot queue more frames right now.
    #[error("transmit queue full")]
    TxFull,
    /// The CAN controller reported an error condition (a kernel `CAN_ERR` frame other than
    /// bus-off: error-passive, no ACK, a protocol violation, a lost arbitration, …).
    #[error("{what}: CAN error frame: {detail}")]
    ErrorFrame {
        /// The endpoint, e.g. `socketcan can0`.
        what: String,
        /// The decoded causes, e.g. `transmission timeout; no ACK`.
        detail: String,
    },
    /// The interface is down (administratively, or it went down during the run): `iface` names
    /// it. Frames are neither sent nor received until it is brought up again.
    #[error(
        "socketcan {iface}: interface is down (bring it up: `ip link set {iface} up`, for a real adapter `ip link set {iface} up type can bitrate 1000000`)"
    )]
    InterfaceDown {
        /// The interface, e.g. `can0`.
        iface: String,
    },
    /// One of our frames had no echo within the bound (`commission::timing::ECHO_BOUND`): it was
    /// not on the wire — the bus is busy with frames of higher priority, or no other node
    /// acknowledges.
    #[error(
        "busy bus: our frame {id:#05x} has not been on the wire for {waited_ms} ms (no echo): the bus is busy with frames of higher priority, or no other node acknowledges"
    )]
    NotOnWire {
        /// The frame's COB-ID.
        id: u32,
        /// How long it waited, ms.
        waited_ms: u64,
    },
    /// A wait was ended by a stop request (SIGINT/SIGTERM) — not a failure of the bus.
    #[error("interrupted by SIGINT/SIGTERM")]
    Interrupted,
    /// A wait reached the total time bound of the exchange it belongs to (e.g. a commissioning
    /// phase): `what` names the exchange and the node, `limit_ms` the bound.
    #[error("{what} did not end within its bound of {limit_ms} ms")]
    Bound {
        /// The exchange, e.g. `record upload of node 3 (serial 1003)`.
        what: String,
        /// The bound, ms (bus clock).
        limit_ms: u64,
    },
}

/// What [`CanBus::recv_timed`] delivers: a frame of another node, or the echo of one of ours,
/// with the time it was on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Received {
    /// The frame.
    pub frame: CanFrame,
    /// When it was on the bus (bus clock): the kernel's receive timestamp on SocketCAN, the
    /// time of reading where the backend knows no better.
    pub at: Instant,
    /// `true`: the echo of a frame this endpoint sent (it has been on the wire), never handed to
    /// the master as a frame.
    pub echo: bool,
}

/// A CAN bus as the host's CANopen master sees it.
pub trait CanBus {
    /// Queues `frame` for transmission. Does not wait for it to be on the wire.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// The next received frame, waiting until at most `deadline` (bus clock); `Ok(None)` when the
    /// deadline passed with nothing received.
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError>;
    /// The bus clock.
    fn now(&self) -> Instant;
    /// Whether [`CanBus::recv_timed`] reports the echo of every frame sent (SocketCAN with
    /// `CAN_RAW_RECV_OWN_MSGS`, socketcand with modrob's `< ownframes >` extension). The
    /// commissioning pump then counts its windows from the echo.
    fn echoes(&self) -> bool {
        false
    }
    /// Whether [`CanBus::now`] is a wall clock (SocketCAN, socketcand) rather than the virtual
    /// time of a simulation: the commissioning pump then tolerates the latencies of a real
    /// host and bus (`commission::timing`). Default: `false` (exact time, nothing to tolerate).
    fn wall_clock(&self) -> bool {
        false
    }
    /// As [`CanBus::recv`], with when the frame was on the bus and, on a bus that
    /// [`echoes`](CanBus::echoes), the echoes of our own frames. Frames already received when
    /// `deadline` has passed are still returned (a host that woke late reads what the bus
    /// delivered in time). Default: [`CanBus::recv`], stamped with [`CanBus::now`].
    fn recv_timed(&mut self, deadline: Instant) -> Result<Option<Received>, BusError> {
        Ok(self.recv(deadline)?.map(|frame| Received {
            frame,
            at: self.now(),
            echo: false,
        }))
    }
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        (**self).recv(deadline)
    }
    fn now(&self) -> Instant {
        (**self).now()
    }
    fn echoes(&self) -> bool {
        (**self).echoes()
    }
    fn wall_clock(&self) -> bool {
        (**self).wall_clock()
    }
    fn recv_timed(&mut self, deadline: Instant) -> Result<Option<Received>, BusError> {
        (**self).recv_timed(deadline)
    }
}

/// A monotonic wall clock as a bus clock: µs since `epoch`.
#[derive(Clone, Copy, Debug)]
pub struct WallClock {
    epoch: std::time::Instant,
}

impl WallClock {
    /// A clock reading zero now.
    pub fn start() -> Self {
        WallClock {
            epoch: std::time::Instant::now(),
        }
    }

    /// Current reading.
    pub fn now(&self) -> Instant {
        Instant::from_micros(u64::try_from(self.epoch.elapsed().as_micros()).unwrap_or(u64::MAX))
    }

    /// Wall time left until `deadline`, zero if passed.
    pub fn until(&self, deadline: Instant) -> std::time::Duration {
        deadline - self.now()
    }
}

/// Waits until `fd` is readable or `timeout` passed (`Ok(false)`), with the kernel's
/// high-resolution timers (`ppoll`): socket receive timeouts (`SO_RCVTIMEO`) are rounded up to
/// whole jiffies (4 ms at HZ = 250), `poll` to whole milliseconds — both far too coarse for a
/// bus cycle that waits a few hundred µs for SYNC or a TPDO.
pub(crate) fn wait_readable(
    fd: std::os::fd::RawFd,
    timeout: std::time::Duration,
) -> std::io::Result<bool> {
    wait_for(fd, libc::POLLIN, timeout)
}

/// As [`wait_readable`], for writability.
pub(crate) fn wait_writable(
    fd: std::os::fd::RawFd,
    timeout: std::time::Duration,
) -> std::io::Result<bool> {
    wait_for(fd, libc::POLLOUT, timeout)
}

fn wait_for(
    fd: std::os::fd::RawFd,
    events: libc::c_short,
    timeout: std::time::Duration,
) -> std::io::Result<bool> {
    let mut pfd = libc::pollfd {
        fd,
        events,
        revents: 0,
    };
    let ts = libc::timespec {
        tv_sec: libc::time_t::try_from(timeout.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: libc::c_long::from(timeout.subsec_nanos() as i32),
    };
    // SAFETY: `pfd` is one valid pollfd, `ts` a valid timespec, no signal mask is passed.
    let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
    match rc {
        0 => Ok(false),
        n if n > 0 => Ok(true),
        _ => {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                Ok(false)
            } else {
                Err(e)
            }
        }
    }
}
