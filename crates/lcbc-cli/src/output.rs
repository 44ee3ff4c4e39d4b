//! Writing to stdout.

use anyhow::Result;
use std::io::Write;

/// Prints `text` and a newline on stdout. Any failure, a closed pipe
/// (`| head -0`) included, is an error (exit 2): the output did not arrive,
/// so the run cannot claim success (nor, for `verify`, a verdict).
pub fn print_line(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}")
        .and_then(|()| out.flush())
        .map_err(|e| anyhow::Error::new(e).context("cannot write to stdout"))
}
