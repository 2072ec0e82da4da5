//! The `trident` binary: a thin shell over [`trident::cli`].

use std::process::ExitCode;

fn main() -> ExitCode {
    trident::cli::main()
}
