//! Progress of a long run, reported to whoever drives it (the command line
//! draws a bar; the Python binding and tests stay silent).

/// Receives a run's progress; every method may be called from worker threads.
pub trait Progress: Sync {
    /// The run `command` (`"verify"`, `"simulate"`) starts `total` units
    /// (cells and samples, or episodes).
    fn start(&self, command: &str, total: u64) {
        let _ = (command, total);
    }
    /// `n` more units are done.
    fn advance(&self, n: u64) {
        let _ = n;
    }
    /// The run is over (also after an error).
    fn finish(&self) {}
}

/// Reports nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {}
