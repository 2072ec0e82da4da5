//! Progress for the long commands (`tune`, `identify`, `experiment`, `rt-check`): a live line on
//! standard error when it is a terminal, nothing at all when it is piped or redirected (scripts
//! and CI read the command's output, never progress).

use std::io::{IsTerminal as _, Write as _};

/// A live status line, rewritten in place.
#[derive(Debug)]
pub struct Progress {
    label: &'static str,
    on: bool,
    shown: bool,
}

impl Progress {
    /// Progress of `label` (the command's name), shown only on a terminal.
    pub fn new(label: &'static str) -> Self {
        Self {
            label,
            on: std::io::stderr().is_terminal(),
            shown: false,
        }
    }

    /// Whether anything is shown.
    pub fn is_on(&self) -> bool {
        self.on
    }

    /// Replace the line with `text`.
    pub fn update(&mut self, text: &str) {
        if self.on {
            // \r and "erase to end of line": the line is rewritten, not appended.
            let _ = write!(std::io::stderr(), "\r\x1b[K{}: {text}", self.label);
            let _ = std::io::stderr().flush();
            self.shown = true;
        }
    }

    /// Clear the line (before the command prints its result).
    pub fn finish(&mut self) {
        if self.on && self.shown {
            let _ = write!(std::io::stderr(), "\r\x1b[K");
            let _ = std::io::stderr().flush();
            self.shown = false;
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}
