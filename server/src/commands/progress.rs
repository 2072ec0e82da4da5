//! Progress for the long commands (`tune`, `identify`, `experiment`, `rt-check`): an indicatif
//! bar on standard error when it is a terminal — how far, and what it is doing — and nothing at
//! all when it is piped or redirected (scripts and CI read the command's output, never
//! progress). The station's jobs report the same work through `GET /api/jobs/{id}`.

use std::io::IsTerminal as _;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Steps of the bar: fractions are shown to 0.1 %.
const BAR_STEPS: u64 = 1000;

/// A live progress bar with a message, drawn in place.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
    on: bool,
}

impl Progress {
    /// Progress of `label` (the command's name), shown only on a terminal.
    pub fn new(label: &'static str) -> Self {
        Self::drawn(label, std::io::stderr().is_terminal())
    }

    /// Progress of `label`, drawn on standard error when `on`.
    fn drawn(label: &'static str, on: bool) -> Self {
        let bar = ProgressBar::with_draw_target(
            Some(BAR_STEPS),
            if on {
                ProgressDrawTarget::stderr()
            } else {
                ProgressDrawTarget::hidden()
            },
        );
        let style = ProgressStyle::with_template(&format!(
            "{label}: {{bar:30.cyan/blue}} {{percent:>3}}% {{elapsed_precise}} {{wide_msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
        bar.set_style(style);
        bar.enable_steady_tick(Duration::from_millis(250));
        Self { bar, on }
    }

    /// Whether anything is shown.
    pub fn is_on(&self) -> bool {
        self.on
    }

    /// What it is doing now.
    pub fn update(&mut self, text: &str) {
        self.bar.set_message(text.to_string());
    }

    /// How far it is, 0 to 1, and what it is doing now.
    pub fn advance(&mut self, fraction: f64, text: &str) {
        let fraction = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.bar
            .set_position((fraction * BAR_STEPS as f64).round() as u64);
        self.update(text);
    }

    /// Run `f` (which prints) with the bar hidden, then draw it again below what it printed.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        self.bar.suspend(f)
    }

    /// Clear the bar (before the command prints its result).
    pub fn finish(&mut self) {
        self.bar.finish_and_clear();
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Off a terminal nothing is drawn, and the bar still keeps its position and message.
    #[test]
    fn a_bar_off_a_terminal_draws_nothing_and_keeps_its_state() {
        let mut p = Progress::drawn("test", false);
        assert!(!p.is_on());
        p.advance(0.5, "half");
        assert_eq!(p.bar.position(), BAR_STEPS / 2);
        assert_eq!(p.bar.message(), "half");
        p.advance(f64::NAN, "nan");
        assert_eq!(p.bar.position(), 0);
        p.finish();
        assert!(p.bar.is_finished());
    }
}
