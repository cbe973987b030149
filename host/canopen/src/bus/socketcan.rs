//! Linux SocketCAN backend (`can0`, `vcan0`) via the `socketcan` crate. On other systems
//! [`SocketCanBus::open`] fails with a clear error.

use protocol::time::Instant;
use protocol::wire::CanFrame;

use super::{BusError, CanBus, WallClock};

/// A raw CAN socket bound to one interface.
pub struct SocketCanBus {
    #[cfg(target_os = "linux")]
    sock: socketcan::CanSocket,
    what: String,
    clock: WallClock,
}

#[cfg(target_os = "linux")]
impl SocketCanBus {
    /// Opens `iface` (e.g. `can0`).
    pub fn open(iface: &str) -> Result<Self, BusError> {
        use socketcan::Socket;
        let what = format!("socketcan {iface}");
        let sock = socketcan::CanSocket::open(iface).map_err(|e| BusError::Io {
            what: format!("{what}: open (is the interface up? `ip link show {iface}`)"),
            cause: e,
        })?;
        Ok(SocketCanBus {
            sock,
            what,
            clock: WallClock::start(),
        })
    }
}

#[cfg(not(target_os = "linux"))]
impl SocketCanBus {
    /// SocketCAN exists on Linux only.
    pub fn open(iface: &str) -> Result<Self, BusError> {
        Err(BusError::Io {
            what: format!("socketcan {iface}: open"),
            cause: std::io::Error::new(
                std::io::ErrorKind::Unsupported,
                "SocketCAN is only available on Linux",
            ),
        })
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

#[cfg(target_os = "linux")]
impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        use socketcan::Socket;
        let f = to_socketcan(frame).ok_or_else(|| BusError::Protocol {
            what: self.what.clone(),
            detail: "frame not representable".into(),
        })?;
        self.sock
            .write_frame(&f)
            .map_err(|e| match e.raw_os_error() {
                // ENOBUFS (105 on Linux): the interface's transmit queue is full.
                Some(105) => BusError::TxFull,
                _ => BusError::Io {
                    what: format!("{}: write", self.what),
                    cause: e,
                },
            })
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        use socketcan::Socket;
        loop {
            let left = self.clock.until(deadline);
            if left.is_zero() {
                return Ok(None);
            }
            // µs-precise wait (`poll`'s ms timeout would overshoot a sub-ms deadline), then a
            // read that finds the frame ready.
            match super::wait_readable(std::os::fd::AsRawFd::as_raw_fd(&self.sock), left) {
                Ok(true) => {}
                Ok(false) => return Ok(None),
                Err(e) => {
                    return Err(BusError::Io {
                        what: format!("{}: poll", self.what),
                        cause: e,
                    });
                }
            }
            match self.sock.read_frame() {
                Ok(f) => {
                    if let Some(f) = from_socketcan(&f) {
                        return Ok(Some(f));
                    }
                    // Error frames: skipped (the controller state is read elsewhere).
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None);
                }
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

    /// This machine has no kernel CAN: opening must fail with an error naming the interface.
    #[test]
    fn opening_a_missing_interface_is_a_clear_error() {
        for iface in ["vcan0", "can0"] {
            let e = SocketCanBus::open(iface)
                .err()
                .expect("no kernel CAN here")
                .to_string();
            assert!(e.starts_with(&format!("socketcan {iface}: open")), "{e}");
        }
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
