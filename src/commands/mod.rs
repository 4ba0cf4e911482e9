//! One module per subcommand.

pub mod bench;
pub mod replay;
pub mod sim;
pub mod train;
