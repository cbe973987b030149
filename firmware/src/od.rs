//! The module's object dictionary. The numbers — indices, status bits, the object table
//! [`OBJECTS`] the SDO server checks every access against — are the device profile
//! [`protocol::profile`], re-exported here; this module serves them.

pub use protocol::profile::*;
