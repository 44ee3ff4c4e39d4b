//! Writing result files (std only; the encoders are in lcbc-report): every file is written to a temporary sibling and
//! renamed into place, so an interrupted run never leaves a half-written file.
//!
//! The temporary is created exclusively (`O_CREAT | O_EXCL`: an existing
//! file or symlink of that name, planted or stale, is never opened, let alone
//! followed) under a name no other process picks (`.NAME.lcbc-tmp.PID.SEQ`),
//! and it is removed on every error path (a failed write, sync or rename).
//! Temporaries a killed run left behind are removed by the next run in the
//! folder ([`remove_stale_temporaries`]).
//!
//! A run's report (`report.json`, `summary.json`) describes the files
//! beside it, so it is removed before the first file of a new run is
//! written and written last ([`remove_report`]): a folder holds either no
//! report or one that describes its files.

use anyhow::{Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The marker in temporary file names.
const TMP_MARK: &str = ".lcbc-tmp.";

static SEQ: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path` atomically (exclusive temporary file + rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let (tmp, mut f) = create_temporary(path)?;
    let written = f
        .write_all(bytes)
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write {}", tmp.display()));
    drop(f);
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    if let Err(e) = std::fs::rename(&tmp, path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(
            anyhow::Error::new(e).context(format!("cannot move into place {}", path.display()))
        );
    }
    Ok(())
}

/// A new temporary sibling of `path`, created exclusively.
fn create_temporary(path: &Path) -> Result<(PathBuf, std::fs::File)> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let mut last = None;
    for _ in 0..64 {
        let seq = SEQ.fetch_add(1, Ordering::Relaxed);
        let tmp = path.with_file_name(format!(".{name}{TMP_MARK}{}.{seq}", std::process::id()));
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => return Ok((tmp, f)),
            // a name in use (a planted file or link, a stale temporary): the next one
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => {
                return Err(
                    anyhow::Error::new(e).context(format!("cannot create {}", tmp.display()))
                )
            }
        }
    }
    let e = last.map_or_else(|| anyhow::anyhow!("no free name"), anyhow::Error::new);
    Err(e.context(format!(
        "cannot create a temporary file next to {}",
        path.display()
    )))
}

/// Whether the process `pid` may still be running (Linux: its `/proc`
/// entry; elsewhere assumed running, so nothing of it is removed).
fn may_be_running(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

/// Removes the temporaries that runs no longer alive left in `dir` (killed
/// mid-write): files named `.NAME.lcbc-tmp.PID.SEQ`, and the older
/// `NAME.tmpPID` of the `names` this command writes. Links are removed as
/// links; nothing else is touched.
pub fn remove_stale_temporaries(dir: &Path, names: &[&str]) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(file) = file.to_str() else { continue };
        let pid = if let Some((_, rest)) = file.split_once(TMP_MARK) {
            rest.split('.').next().and_then(|p| p.parse::<u32>().ok())
        } else {
            names.iter().find_map(|n| {
                file.strip_prefix(n)
                    .and_then(|r| r.strip_prefix(".tmp"))
                    .and_then(|p| p.parse::<u32>().ok())
            })
        };
        let Some(pid) = pid else { continue };
        if may_be_running(pid) {
            continue;
        }
        let is_file_or_link = e
            .file_type()
            .map(|t| t.is_file() || t.is_symlink())
            .unwrap_or(false);
        if is_file_or_link {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Removes a previous run's report `name` from `dir` (before any file of
/// the new run is written); a missing one is fine.
pub fn remove_report(dir: &Path, name: &str) -> Result<()> {
    let path = dir.join(name);
    match std::fs::remove_file(&path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(anyhow::Error::new(e).context(format!(
            "cannot remove the previous report {} (a new run must not leave it beside its files)",
            path.display()
        ))),
    }
}

/// Removes the file `name` of an earlier run from `dir` when this run does
/// not write it (it would be stale beside the new report); missing is fine.
pub fn remove_stale(dir: &Path, name: &str) -> Result<()> {
    let path = dir.join(name);
    match std::fs::remove_file(&path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(anyhow::Error::new(e).context(format!(
            "cannot remove {}, an earlier run's file this run does not write",
            path.display()
        ))),
    }
}

/// Creates the output directory (and parents).
pub fn ensure_dir(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        anyhow::bail!(
            "cannot create output directory {}: it is a file, not a folder",
            dir.display()
        );
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("lcbc-output-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A planted link at the temporary's name (the old predictable
    /// `NAME.tmpPID`, or the next names of the new scheme) is never followed.
    #[cfg(unix)]
    #[test]
    fn planted_links_at_temporary_names_are_not_followed() {
        let d = scratch("planted");
        let victim = d.join("victim.txt");
        std::fs::write(&victim, b"untouched").unwrap();
        let pid = std::process::id();
        std::os::unix::fs::symlink(&victim, d.join(format!("report.json.tmp{pid}"))).unwrap();
        let next = SEQ.load(Ordering::Relaxed);
        for k in next..next + 8 {
            std::os::unix::fs::symlink(&victim, d.join(format!(".report.json{TMP_MARK}{pid}.{k}")))
                .unwrap();
        }
        write_atomic(&d.join("report.json"), b"{}").unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"untouched");
        assert_eq!(std::fs::read(d.join("report.json")).unwrap(), b"{}");
        let _ = std::fs::remove_dir_all(&d);
    }

    /// A failed rename leaves no temporary behind.
    #[test]
    fn a_failed_write_leaves_no_temporary() {
        let d = scratch("failed");
        // the target is a non-empty folder: the rename fails
        std::fs::create_dir_all(d.join("cells.csv").join("x")).unwrap();
        assert!(write_atomic(&d.join("cells.csv"), b"a,b\n").is_err());
        let names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["cells.csv".to_string()], "{names:?}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn stale_temporaries_of_dead_runs_only_are_removed() {
        let d = scratch("stale");
        let me = std::process::id();
        let files = [
            format!(".a.csv{TMP_MARK}4194305.0"),
            "report.json.tmp4194305".to_string(),
            format!(".a.csv{TMP_MARK}{me}.0"),
            "report.json.tmpx".to_string(),
            "other.tmp4194305".to_string(),
        ];
        for f in &files {
            std::fs::write(d.join(f), b"").unwrap();
        }
        remove_stale_temporaries(&d, &["report.json"]);
        let exists: Vec<bool> = files.iter().map(|f| d.join(f).exists()).collect();
        assert_eq!(exists, vec![false, false, true, true, true]);
        let _ = std::fs::remove_dir_all(&d);
    }
}
