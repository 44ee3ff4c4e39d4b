//! `progress=True`: a one-line counter on stderr (no progress-bar library:
//! the binding stays free of the command line's dependencies).

use lcbc_eval::progress::Progress;
use std::io::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Prints `command done/total unit` on stderr, at most every 0.2 s, when shown.
#[derive(Debug)]
pub struct Stderr {
    shown: bool,
    total: AtomicU64,
    done: AtomicU64,
    state: Mutex<(Option<Instant>, String)>,
}

impl Stderr {
    /// A counter printed when `shown`.
    pub fn new(shown: bool) -> Self {
        Stderr {
            shown,
            total: AtomicU64::new(0),
            done: AtomicU64::new(0),
            state: Mutex::new((None, String::new())),
        }
    }

    fn print(&self, force: bool) {
        let mut g = self
            .state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if !force
            && g.0
                .is_some_and(|t| t.elapsed() < Duration::from_millis(200))
        {
            return;
        }
        g.0 = Some(Instant::now());
        let (done, total) = (
            self.done.load(Ordering::Relaxed),
            self.total.load(Ordering::Relaxed),
        );
        // a closed stderr only loses the counter
        let _ = write!(std::io::stderr(), "\r{} {done}/{total}", g.1);
    }
}

impl Progress for Stderr {
    fn start(&self, command: &str, total: u64) {
        if !self.shown {
            return;
        }
        self.total.store(total, Ordering::Relaxed);
        self.state
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .1 = command.to_string();
        self.print(true);
    }
    fn advance(&self, n: u64) {
        if self.shown {
            self.done.fetch_add(n, Ordering::Relaxed);
            self.print(false);
        }
    }
    fn finish(&self) {
        if self.shown {
            self.print(true);
            let _ = writeln!(std::io::stderr());
        }
    }
}
