//! # host — the central control unit of a modular arm
//!
//! Reads characterization files, collects module records, synthesizes the centralized model
//! (extended D-H kinematics and link dynamics, paper §III), evaluates it (Newton-Euler and friends),
//! and hosts the command-line tool `modrob`.
//!
//! Layout: [`characterization`] (TOML files → records), [`model`] (synthesis, `Model` + `Workspace`,
//! algorithms, URDF), [`cli`] (one file per subcommand).

pub mod bus;
pub mod characterization;
pub mod cli;
pub mod commission;
pub mod control;
pub mod cyclic;
pub mod eds;
pub mod experiment;
pub mod image;
pub mod input;
pub mod model;
pub mod rt;
pub mod swarm;
pub mod update;
