//! Linux SocketCAN backend (`can0`, `vcan0`) via the `socketcan` crate. On other systems
//! [`SocketCanBus::open`] fails with a clear error.
//!
//! What the socket is set up for ([`SocketCanOptions`]):
//!
//! * the interface is checked before it is opened: a missing interface, one that is not CAN
//!   and one that is down are each a clear error naming it ([`BusError::InterfaceDown`]);
//! * acceptance filters (`CAN_RAW_FILTER`), so the host only wakes for the ids it serves;
//! * a receive buffer (`SO_RCVBUF`, forced when allowed) sized for a block-upload burst
//!   (127 segments back to back) with room to spare;
//! * kernel receive timestamps (`SO_TIMESTAMPNS`): [`SocketCanBus::last_rx_time`] is the time the
//!   kernel received the last frame, on the bus clock — not the time the host got round to
//!   reading it;
//! * controller error reports (`CAN_ERR` frames): bus-off is [`BusError::BusOff`], every other
//!   report [`BusError::ErrorFrame`] with its decoded causes;
//! * optionally the own-frame echo (`CAN_RAW_RECV_OWN_MSGS`): the kernel hands back every frame
//!   this socket sent once the driver sent it (on a real controller: once it was on the wire);
//!   [`SocketCanBus::last_echo`] tells when. Echoes are never returned by `recv`;
//! * a full transmit queue (`ENOBUFS`: the interface's qdisc is full) is retried for up to
//!   [`TX_RETRY`] before it is reported as [`BusError::TxFull`]; an interface that goes down
//!   during a run is [`BusError::InterfaceDown`] until it is up again (the socket stays bound, so
//!   the run recovers by itself).

use protocol::time::Instant;
use protocol::wire::CanFrame;

use super::{BusError, CanBus, WallClock};

/// How long `send` retries a full transmit queue (`ENOBUFS`) before [`BusError::TxFull`]: 160
/// frames at 1 Mbit/s, and room for a loaded machine's scheduling.
pub const TX_RETRY: std::time::Duration = std::time::Duration::from_millis(20);

/// The socket's receive buffer asked for by default, bytes: a block upload of 127 segments needs
/// ~130 KiB of kernel buffer (about 1 KiB of socket-buffer truesize per CAN frame); this holds
/// eight of them.
pub const DEFAULT_RCVBUF: usize = 1 << 20;

/// How a [`SocketCanBus`] socket is set up.
#[derive(Clone, Debug)]
pub struct SocketCanOptions {
    /// `SO_RCVBUF` asked for, bytes (`SO_RCVBUFFORCE` when the process may; the kernel doubles
    /// the value and caps `SO_RCVBUF` at `net.core.rmem_max`).
    pub rcvbuf_bytes: usize,
    /// Acceptance filters as (id, mask) pairs in the kernel's `can_filter` form: a frame passes
    /// when `received_id & mask == id & mask` for one of them. Empty: every frame.
    pub filters: Vec<(u32, u32)>,
    /// Ask the kernel for the echo of our own frames (`CAN_RAW_RECV_OWN_MSGS`).
    pub echo: bool,
}

impl Default for SocketCanOptions {
    fn default() -> Self {
        SocketCanOptions {
            rcvbuf_bytes: DEFAULT_RCVBUF,
            filters: Vec::new(),
            echo: false,
        }
    }
}

/// A raw CAN socket bound to one interface.
pub struct SocketCanBus {
    #[cfg(target_os = "linux")]
    sock: socketcan::CanSocket,
    iface: String,
    what: String,
    clock: WallClock,
    last_rx: Option<Instant>,
    last_echo: Option<(Instant, CanFrame)>,
    rcvbuf: usize,
    echo: bool,
}

/// Checks that `iface` names an existing CAN interface that is up (`/sys/class/net`).
#[cfg(target_os = "linux")]
fn check_interface(iface: &str) -> Result<(), BusError> {
    let open_err = |kind: std::io::ErrorKind, msg: String| BusError::Io {
        what: format!("socketcan {iface}: open"),
        cause: std::io::Error::new(kind, msg),
    };
    if iface.is_empty()
        || iface.len() >= libc::IF_NAMESIZE
        || iface.contains('/')
        || iface.starts_with('.')
    {
        return Err(open_err(
            std::io::ErrorKind::InvalidInput,
            format!(
                "`{iface}` is not an interface name (1 to {} bytes, no `/`)",
                libc::IF_NAMESIZE - 1
            ),
        ));
    }
    let dir = std::path::Path::new("/sys/class/net").join(iface);
    let read = |name: &str| std::fs::read_to_string(dir.join(name)).map(|s| s.trim().to_owned());
    let Ok(kind) = read("type") else {
        return Err(open_err(
            std::io::ErrorKind::NotFound,
            format!(
                "no such interface (`ip link show` lists them; a virtual bus: `ip link add dev {iface} type vcan && ip link set {iface} up`)"
            ),
        ));
    };
    // ARPHRD_CAN
    if kind != "280" {
        return Err(open_err(
            std::io::ErrorKind::InvalidInput,
            format!("not a CAN interface (link type {kind}, CAN is 280)"),
        ));
    }
    let flags = read("flags")
        .ok()
        .and_then(|f| u32::from_str_radix(f.trim_start_matches("0x"), 16).ok());
    match flags {
        Some(f) if f & (libc::IFF_UP as u32) == 0 => Err(BusError::InterfaceDown {
            iface: iface.to_owned(),
        }),
        _ => Ok(()),
    }
}

#[cfg(target_os = "linux")]
impl SocketCanBus {
    /// Opens `iface` (e.g. `can0`) with [`SocketCanOptions::default`].
    pub fn open(iface: &str) -> Result<Self, BusError> {
        Self::open_with(iface, &SocketCanOptions::default())
    }

    /// Opens `iface` set up as `opts` says.
    pub fn open_with(iface: &str, opts: &SocketCanOptions) -> Result<Self, BusError> {
        use socketcan::{Socket, SocketOptions};
        check_interface(iface)?;
        let what = format!("socketcan {iface}");
        let io = |op: &str, cause: std::io::Error| BusError::Io {
            what: format!("{what}: {op}"),
            cause,
        };
        let sock = socketcan::CanSocket::open(iface)
            .map_err(|e| io("open (is the interface up? `ip link show`)", e))?;
        if !opts.filters.is_empty() {
            let fs: Vec<socketcan::CanFilter> = opts
                .filters
                .iter()
                .map(|&(id, mask)| socketcan::CanFilter::new(id, mask))
                .collect();
            sock.set_filters(&fs)
                .map_err(|e| io("setting CAN_RAW_FILTER", e))?;
        }
        sock.set_error_filter_accept_all()
            .map_err(|e| io("setting CAN_RAW_ERR_FILTER", e))?;
        sock.set_recv_own_msgs(opts.echo)
            .map_err(|e| io("setting CAN_RAW_RECV_OWN_MSGS", e))?;
        sock.set_recv_timestamp(true)
            .map_err(|e| io("setting SO_TIMESTAMPNS", e))?;
        let want = libc::c_int::try_from(opts.rcvbuf_bytes).unwrap_or(libc::c_int::MAX);
        if sock
            .set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, want)
            .is_err()
        {
            sock.set_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUF, want)
                .map_err(|e| io("setting SO_RCVBUF", e))?;
        }
        let rcvbuf = sock
            .get_socket_option_int(libc::SOL_SOCKET, libc::SO_RCVBUF)
            .ok()
            .and_then(|v| usize::try_from(v).ok())
            .unwrap_or(0);
        // Bounds a blocking write (the socket's send buffer full) — reported as TxFull.
        sock.set_write_timeout(std::time::Duration::from_millis(100))
            .map_err(|e| io("setting SO_SNDTIMEO", e))?;
        tracing::info!(bus = %what, rcvbuf_bytes = rcvbuf, "bus opened");
        Ok(SocketCanBus {
            sock,
            iface: iface.to_owned(),
            what,
            clock: WallClock::start(),
            last_rx: None,
            last_echo: None,
            echo: opts.echo,
            rcvbuf,
        })
    }
}

#[cfg(not(target_os = "linux"))]
impl SocketCanBus {
    /// SocketCAN exists on Linux only.
    pub fn open(iface: &str) -> Result<Self, BusError> {
        Self::open_with(iface, &SocketCanOptions::default())
    }

    /// SocketCAN exists on Linux only.
    pub fn open_with(iface: &str, _opts: &SocketCanOptions) -> Result<Self, BusError> {
        Err(BusError::Io {
            what: format!("socketcan {iface}: open"),
            cause: std::io::Error::new(
                std::io::ErrorKind::Unsupported,
                "SocketCAN is only available on Linux",
            ),
        })
    }
}

impl SocketCanBus {
    /// The interface, e.g. `can0`.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// The kernel's receive time of the last frame `recv` returned, on the bus clock
    /// (`SO_TIMESTAMPNS`, moved onto the monotonic bus clock when the frame is read).
    pub fn last_rx_time(&self) -> Option<Instant> {
        self.last_rx
    }

    /// The last own frame the kernel echoed and when it received the echo (bus clock), with
    /// [`SocketCanOptions::echo`].
    pub fn last_echo(&self) -> Option<(Instant, CanFrame)> {
        self.last_echo
    }

    /// The receive buffer the kernel granted, bytes (`SO_RCVBUF` as read back: twice the
    /// bookkeeping-free size asked for).
    pub fn rcvbuf(&self) -> usize {
        self.rcvbuf
    }
}

#[cfg(target_os = "linux")]
fn to_socketcan(f: &CanFrame) -> Option<socketcan::CanFrame> {
    use embedded_can::Frame;
    if f.is_remote_frame() {
        socketcan::CanFrame::new_remote(f.id(), f.dlc())
    } else {
        socketcan::CanFrame::new(f.id(), f.payload())
    }
}

#[cfg(target_os = "linux")]
fn from_socketcan(f: &socketcan::CanFrame) -> Option<CanFrame> {
    use embedded_can::Frame;
    match f {
        socketcan::CanFrame::Data(_) => CanFrame::new(f.id(), f.data()),
        socketcan::CanFrame::Remote(_) => CanFrame::new_remote(f.id(), f.dlc()),
        socketcan::CanFrame::Error(_) => None,
    }
}

/// One frame as the kernel delivered it.
#[cfg(target_os = "linux")]
struct Delivered {
    frame: socketcan::CanFrame,
    /// `MSG_CONFIRM`: the echo of a frame this socket sent.
    echo: bool,
    /// `SO_TIMESTAMPNS`: when the kernel received it (wall clock).
    kernel_time: Option<std::time::SystemTime>,
}

/// Reads one frame without blocking (`recvmsg` with `MSG_DONTWAIT`), with its flags and its
/// kernel timestamp.
#[cfg(target_os = "linux")]
fn read_delivered(fd: std::os::fd::RawFd) -> std::io::Result<Delivered> {
    let mut raw = socketcan::frame::can_frame_default();
    let size = core::mem::size_of::<libc::can_frame>();
    let mut iov = libc::iovec {
        iov_base: (&mut raw as *mut libc::can_frame).cast(),
        iov_len: size,
    };
    // Aligned for cmsghdr; room for a timespec message and more.
    let mut cbuf = [0u64; 16];
    // SAFETY: an all-zero msghdr is a valid value (null pointers, zero lengths).
    let mut msg: libc::msghdr = unsafe { core::mem::zeroed() };
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = cbuf.as_mut_ptr().cast();
    msg.msg_controllen = core::mem::size_of_val(&cbuf) as _;
    // SAFETY: `msg` points at `iov` (one buffer of `size` bytes, `raw`) and at `cbuf`, all alive
    // for the call.
    let n = unsafe { libc::recvmsg(fd, &mut msg, libc::MSG_DONTWAIT) };
    if n < 0 {
        return Err(std::io::Error::last_os_error());
    }
    if usize::try_from(n).ok() != Some(size) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("read {n} bytes, a CAN frame is {size}"),
        ));
    }
    let mut kernel_time = None;
    // SAFETY: `msg` was filled by recvmsg; CMSG_FIRSTHDR/NXTHDR stay within `msg_controllen`.
    let mut c = unsafe { libc::CMSG_FIRSTHDR(&msg) };
    while !c.is_null() {
        // SAFETY: `c` points at a complete cmsghdr inside `cbuf` (checked by CMSG_*HDR).
        let h = unsafe { &*c };
        if h.cmsg_level == libc::SOL_SOCKET && h.cmsg_type == libc::SCM_TIMESTAMPNS {
            // SAFETY: an SCM_TIMESTAMPNS message carries one timespec; read unaligned.
            let ts: libc::timespec =
                unsafe { core::ptr::read_unaligned(libc::CMSG_DATA(c).cast()) };
            if let (Ok(s), Ok(ns)) = (u64::try_from(ts.tv_sec), u32::try_from(ts.tv_nsec)) {
                kernel_time = Some(
                    std::time::UNIX_EPOCH
                        + std::time::Duration::from_secs(s)
                        + std::time::Duration::from_nanos(u64::from(ns)),
                );
            }
        }
        // SAFETY: as above.
        c = unsafe { libc::CMSG_NXTHDR(&msg, c) };
    }
    Ok(Delivered {
        frame: socketcan::CanFrame::from(raw),
        echo: msg.msg_flags & libc::MSG_CONFIRM != 0,
        kernel_time,
    })
}

/// `ENETDOWN`, `ENXIO`, `ENODEV`: the interface is down or gone.
#[cfg(target_os = "linux")]
fn is_down(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENETDOWN) | Some(libc::ENXIO) | Some(libc::ENODEV)
    )
}

#[cfg(target_os = "linux")]
impl SocketCanBus {
    fn down(&self) -> BusError {
        BusError::InterfaceDown {
            iface: self.iface.clone(),
        }
    }

    /// The kernel time `t` on the bus clock: `now` minus how long ago `t` was.
    fn on_bus_clock(&self, t: std::time::SystemTime) -> Instant {
        let now = self.clock.now();
        let ago = std::time::SystemTime::now()
            .duration_since(t)
            .unwrap_or_default();
        Instant::from_micros(
            now.as_micros()
                .saturating_sub(u64::try_from(ago.as_micros()).unwrap_or(u64::MAX)),
        )
    }
}

#[cfg(target_os = "linux")]
impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        use socketcan::Socket;
        let f = to_socketcan(frame).ok_or_else(|| BusError::Protocol {
            what: self.what.clone(),
            detail: "frame not representable".into(),
        })?;
        let t0 = std::time::Instant::now();
        loop {
            match self.sock.write_frame(&f) {
                Ok(()) => return Ok(()),
                // ENOBUFS: the interface's transmit queue is full; it drains at the bus's pace.
                Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) => {
                    if t0.elapsed() >= TX_RETRY {
                        return Err(BusError::TxFull);
                    }
                    std::thread::sleep(std::time::Duration::from_micros(100));
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Err(BusError::TxFull);
                }
                Err(e) if is_down(&e) => return Err(self.down()),
                Err(e) => {
                    return Err(BusError::Io {
                        what: format!("{}: write", self.what),
                        cause: e,
                    });
                }
            }
        }
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        loop {
            match self.recv_timed(deadline)? {
                Some(r) if r.echo => {}
                Some(r) => return Ok(Some(r.frame)),
                None => return Ok(None),
            }
        }
    }

    fn echoes(&self) -> bool {
        self.echo
    }

    fn wall_clock(&self) -> bool {
        true
    }

    fn recv_timed(&mut self, deadline: Instant) -> Result<Option<super::Received>, BusError> {
        use std::os::fd::AsRawFd;
        let fd = self.sock.as_raw_fd();
        loop {
            // µs-precise wait (`poll`'s ms timeout would overshoot a sub-ms deadline), then a
            // read that finds the frame ready. Past the deadline one zero-length wait still
            // reads what the kernel already holds: a host that woke late must not take a frame
            // that arrived in time for silence.
            let left = self.clock.until(deadline);
            match super::wait_readable(fd, left) {
                Ok(true) => {}
                Ok(false) => return Ok(None),
                Err(e) => {
                    return Err(BusError::Io {
                        what: format!("{}: poll", self.what),
                        cause: e,
                    });
                }
            }
            match read_delivered(fd) {
                Ok(d) => {
                    let at = d
                        .kernel_time
                        .map_or_else(|| self.clock.now(), |t| self.on_bus_clock(t));
                    if let socketcan::CanFrame::Error(ef) = d.frame {
                        let err = ef.into_error();
                        if err.is_bus_off() {
                            return Err(BusError::BusOff);
                        }
                        return Err(BusError::ErrorFrame {
                            what: self.what.clone(),
                            detail: err.to_string(),
                        });
                    }
                    let Some(f) = from_socketcan(&d.frame) else {
                        continue;
                    };
                    if d.echo {
                        self.last_echo = Some((at, f));
                    } else {
                        self.last_rx = Some(at);
                    }
                    return Ok(Some(super::Received {
                        frame: f,
                        at,
                        echo: d.echo,
                    }));
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    if self.clock.until(deadline).is_zero() {
                        return Ok(None);
                    }
                }
                Err(e) if is_down(&e) => return Err(self.down()),
                Err(e) => {
                    return Err(BusError::Io {
                        what: format!("{}: read", self.what),
                        cause: e,
                    });
                }
            }
        }
    }

    fn now(&self) -> Instant {
        self.clock.now()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Opening an interface that does not exist must fail with an error naming it.
    #[test]
    fn opening_a_missing_interface_is_a_clear_error() {
        for iface in ["modrobnone0", "can-nonexistent"] {
            let e = SocketCanBus::open(iface)
                .err()
                .expect("no such interface")
                .to_string();
            assert!(e.starts_with(&format!("socketcan {iface}: open")), "{e}");
            #[cfg(target_os = "linux")]
            assert!(e.contains("no such interface"), "{e}");
        }
    }

    /// Names the kernel could never have (too long, a path) are refused before any system call.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_name_that_is_no_interface_name_is_refused_naming_it() {
        for iface in ["", "../../etc", "a_name_far_too_long_for_linux"] {
            let e = SocketCanBus::open(iface)
                .err()
                .expect("not a name")
                .to_string();
            assert!(e.contains("is not an interface name"), "{iface}: {e}");
        }
    }

    /// `lo` exists everywhere and is not CAN.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_non_can_interface_is_refused_naming_its_type() {
        let e = SocketCanBus::open("lo")
            .err()
            .expect("lo is no CAN")
            .to_string();
        assert!(
            e.starts_with("socketcan lo: open") && e.contains("not a CAN interface (link type 772"),
            "{e}"
        );
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn frame_conversion_round_trips() {
        use embedded_can::{ExtendedId, Frame, StandardId};
        let fs = [
            CanFrame::new_standard(0x605, &[1, 2, 3]).unwrap(),
            CanFrame::new(ExtendedId::new(0x1234_5678).unwrap(), &[9; 8]).unwrap(),
            CanFrame::new_remote(StandardId::new(0x701).unwrap(), 1).unwrap(),
        ];
        for f in fs {
            assert_eq!(from_socketcan(&to_socketcan(&f).unwrap()), Some(f));
        }
    }
}
