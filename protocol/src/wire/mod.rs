//! Wire formats: bytes to meaning and back, no state.
//!
//! [`CanFrame`] is the one frame type every crate exchanges (firmware, host, simulator, transports).
//! It implements [`embedded_can::Frame`], so any HAL or SocketCAN frame converts through that trait.

pub mod bit_time;
pub mod frame;
pub mod lss;
pub mod sdo;

pub use embedded_can::{ExtendedId, Id, StandardId};
pub use frame::CanFrame;
