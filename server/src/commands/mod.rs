//! One module per subcommand.

pub mod experiment;
pub mod simulate;
pub mod trajectory;
