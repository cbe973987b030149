//! # firmware — the module application
//!
//! `no_std`, no heap. The application is generic over its peripherals (CAN controller, daisy-chain
//! pins, record flash, actuator, encoder) and never reads a clock: the board's main loop (or the
//! simulator) calls it with the current time.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]

#[cfg(all(feature = "defmt", feature = "log"))]
compile_error!("enable at most one of `defmt` (target) and `log` (host, sim)");

#[macro_use]
mod fmt;

pub mod app;
pub mod boot;
pub mod drive;
pub mod hal;
pub mod handoff;
pub mod layout;
pub mod od;
pub mod storage;
pub mod update;
