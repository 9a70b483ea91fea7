//! The `robocal` command line and the nightly pipeline: subcommands over the library crates.
//! `main.rs` only parses arguments and maps errors to exit codes; everything else is here so
//! that tests drive the same code in-process.
//!
//! - `config`: the YAML configuration (`robocal-pipeline/1`), loaded with every problem at once;
//! - `dag`: the stage graph resolved against the stage registry, checked, explained;
//! - `exec`: the executor, one session through a planned graph; `calibrate`: one session
//!   through the nightly graph, for `robocal calibrate` and `robocal evaluate`;
//! - `run`: the runner — archive discovery, sharding, incremental state, the lock, sessions in
//!   parallel through the graph;
//! - `tables`: the Parquet tables, hive-partitioned, written atomically;
//! - `report`, `evaluate`: the JSON document of one calibration, and scoring against truth;
//! - `robustness`: the robustness matrix, the simulator's variations × seeds scored.
//! - `memory`: the allocator settings of the process (freed image buffers kept for reuse).

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

pub mod calibrate;
pub mod cli;
pub mod config;
pub mod dag;
pub mod error;
pub mod evaluate;
pub mod exec;
pub mod memory;
pub mod report;
pub mod robustness;
pub mod run;
pub mod tables;
