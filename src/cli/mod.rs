//! One file per subcommand. Each holds only flag parsing and printing; the work is done by
//! library functions that tests call directly.

pub mod bench;
pub mod common;
pub mod data;
// TEMP pub mod eval;
pub mod generate;
pub mod index;
pub mod models;
// TEMP pub mod report;
pub mod transfer;
