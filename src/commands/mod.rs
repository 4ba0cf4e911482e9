//! One module per subcommand.

pub mod bench;
pub mod bench_replay;
pub mod eval;
pub mod replay;
pub mod report;
pub mod serve;
pub mod sim;
pub mod train;
