//! Finding, loading and configuring ONNX Runtime.
//!
//! lcbc uses `ort` with `load-dynamic`: the shared library is the one shipped in
//! the PyPI `onnxruntime` wheel. [`find_library`] looks, in order, at
//!
//! 1. `ORT_DYLIB_PATH` (if set and non-empty, no further search): the library
//!    file, or a folder holding it (the folder itself, then its `capi/`, so
//!    both `.../onnxruntime/capi` and the `onnxruntime` package folder work);
//!    a path that does not exist, or a folder without the library, is an error,
//! 2. the installed `onnxruntime` Python package: first the folders given as
//!    hints ([`Runtime::get_with_hints`], [`register_hints`]; from Python, the
//!    package the running interpreter would import), then by asking
//!    `$VIRTUAL_ENV/bin/python3` and then `python3` on `PATH` for
//!    `os.path.dirname(onnxruntime.__file__)`, and its `capi/` folder,
//! 3. a `.venv/lib/python3*/site-packages/onnxruntime/capi` in the current
//!    directory or one of its ancestors (a project virtual environment),
//! 4. otherwise a [`RuntimeError::NotFound`] that says how to fix it.
//!
//! The library is loaded once per process ([`Runtime::get`]); a failed attempt
//! is not cached, so fixing the environment and retrying works. Nothing here
//! panics: `ort`'s own environment-variable path (which panics on failure) is
//! never used; sessions are only built after [`ort::init_from`] succeeded.
//!
//! ONNX Runtime's own log never reaches the process's stderr (a caller's output
//! is theirs; every failure already comes back as a typed error carrying ONNX
//! Runtime's message). Its messages of level warning and above are kept in a
//! bounded in-process buffer instead, read with [`onnx_runtime_log`]; the
//! `ORT_LOG` variable does not change that.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ort::environment::Environment;
use ort::logging::LogLevel;
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};
use ort::session::Session;

use crate::error::RuntimeError;

/// Where the models run: ONNX Runtime's execution provider.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Provider {
    /// The CPU provider (every ONNX Runtime library has it; the batch-invariant,
    /// bit-reproducible path).
    #[default]
    Cpu,
    /// NVIDIA's CUDA provider: needs the `onnxruntime-gpu` library and a GPU.
    /// Requested explicitly, never a silent fallback; results may differ from
    /// the CPU's in the last bits.
    Cuda,
}

impl Provider {
    /// The name in flags and reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Provider::Cpu => "cpu",
            Provider::Cuda => "cuda",
        }
    }
}

impl std::str::FromStr for Provider {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Provider::Cpu),
            "cuda" => Ok(Provider::Cuda),
            _ => Err(format!("unknown provider {s:?}: expected cpu or cuda")),
        }
    }
}

/// Session settings for low, steady latency.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionOptions {
    /// Threads inside one operator (1 = run on the caller's thread, the steadiest).
    pub intra_threads: usize,
    /// Threads across operators (graphs are executed sequentially).
    pub inter_threads: usize,
    /// Let intra-op worker threads spin before sleeping (lower latency, more CPU).
    pub spinning: bool,
    /// Use ONNX Runtime's deterministic kernels where they differ.
    pub deterministic: bool,
    /// The execution provider.
    pub provider: Provider,
}

impl Default for SessionOptions {
    fn default() -> Self {
        SessionOptions {
            intra_threads: 1,
            inter_threads: 1,
            spinning: false,
            deterministic: true,
            provider: Provider::Cpu,
        }
    }
}

/// A loaded ONNX Runtime: the library path and the process-wide environment.
#[derive(Clone)]
pub struct Runtime {
    env: Environment,
    library: PathBuf,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime")
            .field("library", &self.library)
            .finish()
    }
}

static RUNTIME: Mutex<Option<Runtime>> = Mutex::new(None);
static HINTS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Add folders that every later [`Runtime::get`] of this process searches, after
/// `ORT_DYLIB_PATH` and before asking Python (library folders or `onnxruntime`
/// package folders). The Python binding registers the `onnxruntime` package of
/// the interpreter that imports it, so `lcbc.simulate`, `lcbc.verify` and the
/// console script find the same library as `lcbc.Monitor`, even when the venv
/// is not activated.
pub fn register_hints(hints: &[PathBuf]) {
    let mut g = HINTS.lock().unwrap_or_else(|e| e.into_inner());
    for h in hints {
        if !g.contains(h) {
            g.push(h.clone());
        }
    }
}

impl Runtime {
    /// The process-wide runtime, loading the library found by [`find_library`] on first use.
    pub fn get() -> Result<Runtime, RuntimeError> {
        Self::get_with_hints(&[])
    }

    /// Like [`Runtime::get`], but also searches `hints` (folders holding the
    /// library, or the `onnxruntime` package folder) before asking Python;
    /// the Python binding passes the package its interpreter imports.
    pub fn get_with_hints(hints: &[PathBuf]) -> Result<Runtime, RuntimeError> {
        let mut guard = RUNTIME.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(rt) = guard.as_ref() {
            return Ok(rt.clone());
        }
        let mut all = hints.to_vec();
        all.extend(
            HINTS
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .iter()
                .filter(|h| !hints.contains(h))
                .cloned(),
        );
        let path = find_library_with(&Search::from_process(&all))?;
        let rt = load(&path)?;
        *guard = Some(rt.clone());
        Ok(rt)
    }

    /// The process-wide runtime, loading exactly `path`: the library file, or
    /// a folder holding it (the folder, then its `capi/`). Error if another
    /// library is already loaded.
    pub fn from_path(path: &Path) -> Result<Runtime, RuntimeError> {
        let mut guard = RUNTIME.lock().unwrap_or_else(|e| e.into_inner());
        let lib = if path.is_dir() {
            library_in_folder(path).ok_or_else(|| RuntimeError::NoLibraryInDir {
                path: path.to_path_buf(),
                env_var: false,
            })?
        } else {
            path.to_path_buf()
        };
        if let Some(rt) = guard.as_ref() {
            if same_file(&rt.library, &lib) {
                return Ok(rt.clone());
            }
            return Err(RuntimeError::AlreadyLoaded {
                loaded: rt.library.clone(),
                requested: lib,
            });
        }
        if !lib.is_file() {
            return Err(RuntimeError::PathMissing { path: lib });
        }
        let rt = load(&lib)?;
        *guard = Some(rt.clone());
        Ok(rt)
    }

    /// The path of the loaded library.
    pub fn library(&self) -> &Path {
        &self.library
    }

    /// Whether `provider` is in the loaded library (CPU always is).
    pub fn has_provider(&self, provider: Provider) -> bool {
        use ort::ep::ExecutionProvider as _;
        match provider {
            Provider::Cpu => true,
            Provider::Cuda => ort::ep::CUDA::is_available().unwrap_or(false),
        }
    }

    /// A session builder configured with `opts`.
    pub(crate) fn builder(&self, opts: &SessionOptions) -> Result<SessionBuilder, crate::Error> {
        let b = self
            .base_builder(opts)
            .map_err(|reason| crate::Error::Config {
                field: "session_options",
                reason,
            })?;
        match opts.provider {
            Provider::Cpu => Ok(b),
            Provider::Cuda => {
                let fail = |reason: String| RuntimeError::Provider {
                    provider: "cuda",
                    library: self.library.clone(),
                    reason,
                };
                if !self.has_provider(Provider::Cuda) {
                    return Err(fail(
                        "the library was built without it (CPUExecutionProvider only)".into(),
                    )
                    .into());
                }
                let ep = ort::ep::CUDA::default().build().error_on_failure();
                b.with_execution_providers([ep])
                    .map_err(|e| fail(e.to_string()).into())
            }
        }
    }

    fn base_builder(&self, opts: &SessionOptions) -> Result<SessionBuilder, String> {
        let b = Session::builder(&self.env).map_err(|e| e.to_string())?;
        let b = b
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| e.to_string())?
            .with_intra_threads(opts.intra_threads.max(1))
            .map_err(|e| e.to_string())?
            .with_inter_threads(opts.inter_threads.max(1))
            .map_err(|e| e.to_string())?
            .with_parallel_execution(false)
            .map_err(|e| e.to_string())?
            .with_intra_op_spinning(opts.spinning)
            .map_err(|e| e.to_string())?
            .with_inter_op_spinning(false)
            .map_err(|e| e.to_string())?
            .with_deterministic_compute(opts.deterministic)
            .map_err(|e| e.to_string())?
            .with_memory_pattern(true)
            .map_err(|e| e.to_string())?;
        Ok(b)
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

fn load(path: &Path) -> Result<Runtime, RuntimeError> {
    let abs = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    // `ort` asserts on a few impossible-in-practice states of a foreign
    // library; keep them from unwinding into the caller.
    let res = std::panic::catch_unwind(|| -> Result<Environment, RuntimeError> {
        let builder = ort::init_from(&abs).map_err(|e| RuntimeError::Load {
            path: abs.clone(),
            message: e.to_string(),
        })?;
        let env = builder
            .with_name("lcbc")
            .with_telemetry(false)
            .with_logger(std::sync::Arc::new(capture_log))
            .build()
            .map_err(|e| RuntimeError::Environment(e.to_string()))?;
        // a custom logger starts at verbose: only warnings and above are formatted
        env.set_log_level(LogLevel::Warning);
        Ok(env)
    });
    match res {
        Ok(Ok(env)) => Ok(Runtime { env, library: abs }),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(RuntimeError::Load {
            path: abs,
            message: "the ONNX Runtime loader panicked".into(),
        }),
    }
}

/// How many of ONNX Runtime's log lines [`onnx_runtime_log`] keeps (the latest).
pub const LOG_CAPACITY: usize = 64;
/// The longest log line kept, in bytes (longer ones are cut at a char boundary).
const LOG_LINE_BYTES: usize = 1024;

static LOG: Mutex<std::collections::VecDeque<String>> =
    Mutex::new(std::collections::VecDeque::new());

/// ONNX Runtime's logger callback: keep the line, print nothing.
fn capture_log(level: LogLevel, _category: &str, _id: &str, location: &str, message: &str) {
    if matches!(level, LogLevel::Verbose | LogLevel::Info) {
        return;
    }
    let tag = match level {
        LogLevel::Warning => "warning",
        LogLevel::Error => "error",
        _ => "fatal",
    };
    let mut line = format!("{tag} [{location}] {message}");
    if line.len() > LOG_LINE_BYTES {
        let mut cut = LOG_LINE_BYTES;
        while !line.is_char_boundary(cut) {
            cut -= 1;
        }
        line.truncate(cut);
    }
    let mut log = LOG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if log.len() == LOG_CAPACITY {
        log.pop_front();
    }
    log.push_back(line);
}

/// The latest [`LOG_CAPACITY`] lines ONNX Runtime logged in this process
/// (warnings and above, oldest first), for diagnostics: lcbc never prints them.
pub fn onnx_runtime_log() -> Vec<String> {
    LOG.lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .iter()
        .cloned()
        .collect()
}

/// Where [`find_library_with`] looks; [`Search::from_process`] fills it from the environment.
#[derive(Debug, Clone, Default)]
pub struct Search {
    /// Value of `ORT_DYLIB_PATH`, if set.
    pub env_path: Option<PathBuf>,
    /// Extra folders to look in first (library folders or `onnxruntime` package folders).
    pub hints: Vec<PathBuf>,
    /// Python interpreters to ask for the `onnxruntime` package, in order.
    pub pythons: Vec<PathBuf>,
    /// Folders whose `.venv/lib/python3*/site-packages/onnxruntime` is scanned last
    /// (the current directory and its ancestors).
    pub venv_roots: Vec<PathBuf>,
}

impl Search {
    /// The search of this process: `ORT_DYLIB_PATH`, `hints`, `$VIRTUAL_ENV/bin/python3`, `python3`.
    pub fn from_process(hints: &[PathBuf]) -> Search {
        let env_path = std::env::var_os("ORT_DYLIB_PATH")
            .filter(|v| !v.is_empty())
            .map(PathBuf::from);
        let mut pythons = Vec::new();
        if let Some(venv) = std::env::var_os("VIRTUAL_ENV").filter(|v| !v.is_empty()) {
            let bin = if cfg!(windows) { "Scripts" } else { "bin" };
            let exe = if cfg!(windows) {
                "python.exe"
            } else {
                "python3"
            };
            pythons.push(PathBuf::from(venv).join(bin).join(exe));
        }
        pythons.push(PathBuf::from(if cfg!(windows) {
            "python"
        } else {
            "python3"
        }));
        let venv_roots = std::env::current_dir()
            .map(|d| d.ancestors().map(Path::to_path_buf).collect())
            .unwrap_or_default();
        Search {
            env_path,
            hints: hints.to_vec(),
            pythons,
            venv_roots,
        }
    }
}

/// Find the ONNX Runtime shared library of this process (see the module docs).
pub fn find_library() -> Result<PathBuf, RuntimeError> {
    find_library_with(&Search::from_process(&[]))
}

/// Find the ONNX Runtime shared library following `search`.
pub fn find_library_with(search: &Search) -> Result<PathBuf, RuntimeError> {
    if let Some(p) = &search.env_path {
        if p.is_file() {
            return Ok(p.clone());
        }
        if p.is_dir() {
            return library_in_folder(p).ok_or_else(|| RuntimeError::NoLibraryInDir {
                path: p.clone(),
                env_var: true,
            });
        }
        return Err(RuntimeError::EnvPathMissing { path: p.clone() });
    }
    let mut searched = Vec::new();
    for h in &search.hints {
        searched.push(h.display().to_string());
        if let Some(lib) = library_in(h).or_else(|| library_in(&h.join("capi"))) {
            return Ok(lib);
        }
    }
    for py in &search.pythons {
        searched.push(format!("`{} -c import onnxruntime`", py.display()));
        if let Some(dir) = python_package_dir(py) {
            if let Some(lib) = library_in(&dir.join("capi")).or_else(|| library_in(&dir)) {
                return Ok(lib);
            }
            searched.push(dir.join("capi").display().to_string());
        }
    }
    for dir in venv_packages(&search.venv_roots) {
        searched.push(dir.display().to_string());
        if let Some(lib) = library_in(&dir.join("capi")) {
            return Ok(lib);
        }
    }
    Err(RuntimeError::NotFound {
        searched: if searched.is_empty() {
            "nothing".into()
        } else {
            searched.join(", ")
        },
    })
}

/// `onnxruntime` package folders inside `<root>/.venv/lib/python3*/site-packages`.
fn venv_packages(roots: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for r in roots {
        let lib = r.join(".venv").join("lib");
        let Ok(rd) = std::fs::read_dir(&lib) else {
            continue;
        };
        let mut pys: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("python3"))
            })
            .collect();
        pys.sort();
        for py in pys {
            let d = py.join("site-packages").join("onnxruntime");
            if d.is_dir() {
                out.push(d);
            }
        }
    }
    out
}

/// Ask `python` where the `onnxruntime` package lives.
fn python_package_dir(python: &Path) -> Option<PathBuf> {
    let out = std::process::Command::new(python)
        .args([
            "-c",
            "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))",
        ])
        .stdin(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let s = String::from_utf8(out.stdout).ok()?;
    let p = PathBuf::from(s.trim());
    p.is_dir().then_some(p)
}

/// The library in `dir` or, failing that, in `dir/capi` (the `onnxruntime`
/// package folder): what a folder in `ORT_DYLIB_PATH` or [`Runtime::from_path`] names.
fn library_in_folder(dir: &Path) -> Option<PathBuf> {
    library_in(dir).or_else(|| library_in(&dir.join("capi")))
}

/// The ONNX Runtime library inside `dir`, if any (the versioned name is preferred).
fn library_in(dir: &Path) -> Option<PathBuf> {
    let rd = std::fs::read_dir(dir).ok()?;
    let mut found: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let Some(name) = p.file_name().and_then(|n| n.to_str()) else {
                return false;
            };
            let linux = name.starts_with("libonnxruntime.so");
            let mac = name.starts_with("libonnxruntime.") && name.ends_with(".dylib");
            let win = name == "onnxruntime.dll";
            (linux || mac || win) && p.is_file()
        })
        .collect();
    // prefer the longest (most versioned) name, deterministically
    found.sort_by(|a, b| {
        let la = a.as_os_str().len();
        let lb = b.as_os_str().len();
        lb.cmp(&la).then_with(|| a.cmp(b))
    });
    found.into_iter().next()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn env_path_missing_is_typed_error() {
        let s = Search {
            env_path: Some("/nonexistent/libonnxruntime.so".into()),
            ..Default::default()
        };
        let e = find_library_with(&s).unwrap_err();
        assert!(matches!(e, RuntimeError::EnvPathMissing { .. }));
        assert!(e.to_string().contains("ORT_DYLIB_PATH"));
    }

    #[test]
    fn env_path_folder_is_searched_or_is_a_typed_error() {
        let dir = std::env::temp_dir().join(format!("lcbc-envdir-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("capi")).unwrap();
        let s = Search {
            env_path: Some(dir.clone()),
            ..Default::default()
        };
        // a folder without the library: says so, not "does not exist"
        let e = find_library_with(&s).unwrap_err();
        assert!(
            matches!(e, RuntimeError::NoLibraryInDir { env_var: true, .. }),
            "{e}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("ORT_DYLIB_PATH") && msg.contains("holds no"),
            "{msg}"
        );
        assert!(!msg.contains("does not exist"), "{msg}");
        // the package folder (library in capi/) and the capi folder itself
        std::fs::write(dir.join("capi").join("libonnxruntime.so.1.31.1"), b"x").unwrap();
        assert!(find_library_with(&s)
            .unwrap()
            .ends_with("capi/libonnxruntime.so.1.31.1"));
        let s = Search {
            env_path: Some(dir.join("capi")),
            ..Default::default()
        };
        assert!(find_library_with(&s)
            .unwrap()
            .ends_with("capi/libonnxruntime.so.1.31.1"));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_wheel_declares_a_runtime_this_build_accepts() {
        // pyproject.toml's `onnxruntime>=1.M` must be a version `ort` loads
        // (it refuses a library whose minor version is below ort::MINOR_VERSION)
        let py =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../pyproject.toml"))
                .unwrap();
        let want = format!("\"onnxruntime>={}.{},<2\"", 1, ort::MINOR_VERSION);
        assert!(py.contains(&want), "pyproject.toml must list {want}");
    }

    #[test]
    fn nothing_found_says_how_to_fix() {
        let s = Search {
            env_path: None,
            hints: vec!["/nonexistent".into()],
            pythons: vec!["/nonexistent/python3".into()],
            venv_roots: vec![],
        };
        let e = find_library_with(&s).unwrap_err();
        assert!(matches!(e, RuntimeError::NotFound { .. }));
        let msg = e.to_string();
        assert!(msg.contains("pip install onnxruntime==1.31.1"), "{msg}");
        assert!(msg.contains("ORT_DYLIB_PATH"), "{msg}");
    }

    #[test]
    fn hint_folder_is_searched() {
        let dir = std::env::temp_dir().join(format!("lcbc-hint-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("capi")).unwrap();
        std::fs::write(dir.join("capi").join("libonnxruntime.so.1.2.3"), b"x").unwrap();
        let s = Search {
            env_path: None,
            hints: vec![dir.clone()],
            pythons: vec![],
            venv_roots: vec![],
        };
        let p = find_library_with(&s).unwrap();
        assert!(p.ends_with("capi/libonnxruntime.so.1.2.3"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
