//! The progress bar on stderr (indicatif), for lcbc-eval's runs.

use indicatif::{ProgressBar, ProgressStyle};
use lcbc_eval::progress::Progress;

/// A progress bar on stderr, or nothing (`--json`: stderr stays quiet
/// unless there is an error).
#[derive(Debug)]
pub struct Bar(ProgressBar);

impl Bar {
    /// A bar drawn on stderr when `shown`.
    pub fn new(shown: bool) -> Self {
        Bar(if shown {
            ProgressBar::new(0)
        } else {
            ProgressBar::hidden()
        })
    }
}

impl Progress for Bar {
    fn start(&self, command: &str, total: u64) {
        let unit = if command == "simulate" {
            "episodes ({elapsed})"
        } else {
            "cells ({elapsed}, eta {eta})"
        };
        self.0.set_length(total);
        self.0.set_style(
            ProgressStyle::with_template(&format!(
                "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        self.0.set_prefix(command.to_string());
    }
    fn advance(&self, n: u64) {
        self.0.inc(n);
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}
