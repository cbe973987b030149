//! # sim — a deterministic world for modrob
//!
//! Virtual time, seeded randomness, injected faults: a failing run reproduces from its seed.
//! Modules run the unchanged `firmware` library on simulated peripherals; joint modules drive an
//! independent physics plant (bodies composed directly from module transforms, no D-H table).
//!
//! `sim` does not depend on `host`: the plant cannot borrow the host's model code, so agreement
//! between the two is evidence, not a tautology.
pub mod assembly;
pub mod bus;
pub mod fault;
pub mod flash;
pub mod foreign_node;
pub mod gpio;
pub mod hostile;
pub mod hostile_node;
pub mod hw;
pub mod module;
pub mod plant;
pub mod port;
pub mod rng;
pub mod socketcand;
pub mod trace;
pub mod world;
