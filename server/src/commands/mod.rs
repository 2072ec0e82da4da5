//! One module per subcommand.

pub mod experiment;
pub mod identify;
pub mod rt_check;
pub mod serve;
pub mod simulate;
pub mod snapshot;
pub mod trajectory;
pub mod tune;
