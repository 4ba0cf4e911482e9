//! One module per subcommand.

pub mod audit;
pub mod bench;
pub mod completions;
pub mod drive_test;
pub mod eval;
pub mod export;
pub mod health;
pub mod launch;
pub mod replay;
pub mod report;
pub mod roles;
pub mod serve;
pub mod sim;
pub mod status;
pub mod traffic;
pub mod train;
