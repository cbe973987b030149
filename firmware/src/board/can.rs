//! `embedded_can::nb::Can` for embassy-stm32's FDCAN driver (classic frames).
//!
//! embassy's FDCAN API is async only; each `nb` call polls the driver's future exactly once with a
//! no-op waker (`embassy_futures::poll_once`): `Pending` becomes `nb::Error::WouldBlock`. The
//! futures are cancel-safe (a pending read or write has taken nothing from, or put nothing into,
//! the hardware FIFOs), so dropping them is correct.

use core::task::Poll;

use embassy_futures::poll_once;
use embassy_stm32::can::{self as fdcan, enums::BusError};
use embedded_can::ErrorKind;
use protocol::wire::CanFrame;

/// The board's CAN controller.
pub struct BoardCan {
    can: fdcan::Can<'static>,
}

impl BoardCan {
    pub fn new(can: fdcan::Can<'static>) -> Self {
        BoardCan { can }
    }
}

/// A bus error seen by the controller (already classified), or a frame the driver cannot carry
/// (`ErrorKind::Other`).
#[derive(Clone, Copy, Debug)]
pub struct BoardCanError(ErrorKind);

impl BoardCanError {
    fn bus(e: BusError) -> Self {
        BoardCanError(match e {
            BusError::Stuff => ErrorKind::Stuff,
            BusError::Form => ErrorKind::Form,
            BusError::Acknowledge => ErrorKind::Acknowledge,
            BusError::BitRecessive | BusError::BitDominant => ErrorKind::Bit,
            BusError::Crc => ErrorKind::Crc,
            _ => ErrorKind::Other,
        })
    }
}

const FRAME_ERROR: BoardCanError = BoardCanError(ErrorKind::Other);

impl embedded_can::Error for BoardCanError {
    fn kind(&self) -> ErrorKind {
        self.0
    }
}

fn to_hw(f: &CanFrame) -> Option<fdcan::Frame> {
    use embedded_can::Frame as F;
    if f.is_remote_frame() {
        <fdcan::Frame as F>::new_remote(f.id(), f.dlc())
    } else {
        <fdcan::Frame as F>::new(f.id(), f.data())
    }
}

fn from_hw(f: &fdcan::Frame) -> Option<CanFrame> {
    use embedded_can::Frame as F;
    if F::is_remote_frame(f) {
        <CanFrame as F>::new_remote(*f.id(), F::dlc(f))
    } else {
        <CanFrame as F>::new(*f.id(), f.data())
    }
}

impl embedded_can::nb::Can for BoardCan {
    type Frame = CanFrame;
    type Error = BoardCanError;

    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, BoardCanError> {
        let hw = to_hw(frame).ok_or(nb::Error::Other(FRAME_ERROR))?;
        match poll_once(self.can.write(&hw)) {
            Poll::Ready(None) => Ok(None),
            // The driver evicted a lower-priority pending frame to make room: hand it back.
            Poll::Ready(Some(evicted)) => Ok(from_hw(&evicted)),
            Poll::Pending => Err(nb::Error::WouldBlock),
        }
    }

    fn receive(&mut self) -> nb::Result<CanFrame, BoardCanError> {
        match poll_once(self.can.read()) {
            Poll::Ready(Ok(env)) => from_hw(&env.frame).ok_or(nb::Error::Other(FRAME_ERROR)),
            Poll::Ready(Err(e)) => Err(nb::Error::Other(BoardCanError::bus(e))),
            Poll::Pending => Err(nb::Error::WouldBlock),
        }
    }
}
