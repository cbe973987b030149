//! # protocol — what every module and the host agree on
//!
//! `no_std`, no allocation, no I/O, no clock of its own. Two halves:
//!
//! * [`record`]: the module parameter record (the paper's Tables I and II, identity, limits), its
//!   versioned postcard encoding with CRC-32, and the validation rules shared by firmware and host.
//! * The CANopen core: wire types ([`wire`]), time ([`time`]) and sans-IO state machines fed with frames
//!   and the current time that return frames to send and events (quinn-proto / smoltcp style).
//!
//! Every state machine takes `now: Instant` as an argument; nothing here reads a clock.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(unsafe_code)]

pub mod cia402;
pub mod cob;
pub mod crc16;
pub mod emcy;
pub mod heartbeat;
pub mod image;
pub mod lss;
pub mod master;
pub mod nmt;
pub mod od;
pub mod pdo;
pub mod profile;
pub mod record;
pub mod sdo;
pub mod socketcand;
pub mod sync;
pub mod time;
pub mod wire;
