//! SDO (service data objects, CiA 301 §7.2.4): confirmed access to one object-dictionary entry.
//!
//! * [`server::SdoServer`] answers one client (the host) from an [`crate::od::ObjectDictionary`].
//! * [`client::SdoClient`] runs transfers against one node's server.
//!
//! Both do expedited (≤ 4 bytes), segmented (7 bytes per frame, toggle bit) and block (up to 127
//! segments per acknowledged sub-block, CRC-16/XMODEM over the payload) transfers in both directions.
//! Frame layouts are in [`crate::wire::sdo`]. Neither side allocates, reads a clock or does I/O.

mod abort;
pub mod client;
pub mod server;

pub use abort::AbortCode;

/// Segments needed to carry `len` bytes of a segmented or block transfer (7 bytes each; a zero-length
/// transfer still sends one empty segment).
pub const fn segments_for(len: usize) -> usize {
    if len == 0 { 1 } else { len.div_ceil(7) }
}
