//! Progress display for long operations: an indicatif bar with throughput and ETA on a terminal,
//! nothing when stderr is not a terminal or `-q` was given.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// Implements the store's progress trait on top of an indicatif bar (its units are bytes, or
/// what a [`Bar::counting`] counts).
pub struct Bar {
    bar: ProgressBar,
}

impl Bar {
    pub fn new(quiet: bool) -> Bar {
        let bar = ProgressBar::hidden();
        if !quiet && std::io::stderr().is_terminal() {
            bar.set_draw_target(ProgressDrawTarget::stderr());
        }
        bar.set_style(
            ProgressStyle::with_template(
                "{msg:>12} [{bar:32}] {bytes}/{total_bytes} {binary_bytes_per_sec} eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        Bar { bar }
    }

    /// A bar counting things (`unit`: "frames") rather than bytes: position, rate, ETA.
    pub fn counting(quiet: bool, unit: &str) -> Bar {
        let b = Bar::new(quiet);
        b.bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{msg:>12}} [{{bar:32}}] {{pos}}/{{len}} {unit} {{per_sec}} eta {{eta}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b
    }
}

impl voltile_store::Progress for Bar {
    fn start(&self, total_bytes: u64, what: &str) {
        self.bar.set_length(total_bytes);
        self.bar.set_position(0);
        self.bar.set_message(what.to_string());
    }
    fn advance(&self, bytes: u64) {
        self.bar.inc(bytes);
    }
    fn finish(&self) {
        self.bar.finish_and_clear();
    }
    fn describe(&self, what: &str) {
        self.bar.set_message(what.to_string());
    }
}
