//! One file per subcommand. Each holds only flag parsing and printing; the work is done by
//! library functions that tests call directly.

pub mod bench;
pub mod common;
pub mod data;
pub mod decompose;
pub mod eval;
pub mod generate;
pub mod index;
pub mod models;
pub mod transfer;
