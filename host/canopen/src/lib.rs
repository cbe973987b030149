//! # modrob-canopen — the host's CANopen master and its bus backends
//!
//! * [`bus`]: the [`bus::CanBus`] trait the master talks through, and its backends SocketCAN and
//!   socketcand (the simulated bus implements the trait in `modrob-lab`);
//! * [`commission`]: power-up to validated model (LSS chain addressing, record upload,
//!   synthesis), the watch for module changes;
//! * [`cyclic`]: the cyclic synchronous torque master over SYNC/PDO;
//! * [`eds`]: EDS (CiA 306) text from a device's object description;
//! * [`records`]: module records over the bus — scan, read, atomic write (characterization state).
//!
//! Depends on `protocol`, `modrob-model` and `modrob-records` only — never on `sim` or `firmware`
//! (`modrob/tests/layers.rs` checks it).

pub mod bus;
pub mod commission;
pub mod cyclic;
pub mod eds;
pub mod records;
