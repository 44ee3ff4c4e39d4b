//! Finding and opening model bundles: shipped bundles by name, bundle folders.
//!
//! A bundle argument (`--bundle X`, `bundle=X` from Python, `lcbc.Monitor(X)`)
//! is resolved by [`Search::locate`]: a path that exists wins (`./pendulum` or any
//! path with a separator is always a path); otherwise a bare name (`pendulum`)
//! is the shipped bundle of that name; otherwise the error ([`UnknownBundle`])
//! lists the shipped bundles. Without a bundle, the shipped bundle named after
//! the env (`models/<env>`) is used ([`Search::resolve`]).
//!
//! Shipped bundles are the folders `<root>/<name>/` holding `manifest.json`,
//! for these roots in order (the first root holding a name wins; [`Search::roots`]):
//!
//! 1. `$LCBC_MODELS` when `LCBC_MODELS` is set (and nowhere else then),
//! 2. the folders a caller adds to its [`Search`] ([`Search::with_dir`]; the
//!    Python wheel adds its package's `lcbc/models`),
//! 3. `models/` in the folder of the running executable and each of its
//!    ancestors (a source checkout's `target/<profile>/lcbc` finds the repo's
//!    `models/`),
//! 4. `models/` in the current directory and each of its ancestors.
//!
//! [`Search::shipped`] lists them (`lcbc bundles`, `lcbc.bundles()`); [`Search::find`] looks
//! one up by name. A Rust program that depends on `lcbc-core` only can call
//! `lcbc_eval::bundles::Search::new().find("pendulum")` (add `lcbc-eval` as a dependency) or
//! pass the folder itself (`models/pendulum` in a checkout,
//! `python -c 'import lcbc; print(lcbc.bundles()["pendulum"])'` for the
//! wheel's copy).
//!
//! The bundle's env must be the `--env` asked for ([`open`]). Its recorded env
//! parameters (`env.params`) never define the true system: verify and simulate
//! take lcbc-sim's defaults or `--params` and refuse a mismatch
//! ([`crate::params::true_env`]).

use anyhow::{bail, Context, Result};
use lcbc_core::Bundle;
use lcbc_sim::EnvId;
use std::collections::BTreeMap;
use std::path::{Component, Path, PathBuf};

/// Where shipped bundles are looked up by name: the folders a caller adds
/// (the Python wheel adds its package's `lcbc/models`), between
/// `$LCBC_MODELS` and the `models/` folders (see the module docs).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Search {
    extra: Vec<PathBuf>,
}

impl Search {
    /// Only the standard places (`$LCBC_MODELS`, the `models/` folders).
    pub fn new() -> Self {
        Search::default()
    }

    /// Also searches `dir`, holding bundles as `<dir>/<name>/manifest.json`
    /// (after `$LCBC_MODELS` and before the `models/` folders).
    #[must_use]
    pub fn with_dir(mut self, dir: PathBuf) -> Self {
        if !self.extra.contains(&dir) {
            self.extra.push(dir);
        }
        self
    }

    /// Why `$LCBC_MODELS`, when set, cannot hold bundles (it is not a folder):
    /// listing nothing from it would hide the mistake, since it replaces every
    /// other place searched. `None` when it is unset or a folder.
    pub fn models_var_problem() -> Option<String> {
        let root = std::env::var_os("LCBC_MODELS").filter(|v| !v.is_empty())?;
        let p = PathBuf::from(&root);
        (!p.is_dir()).then(|| {
            format!(
                "LCBC_MODELS is {}, which is not a folder; set it to a folder holding \
                 <name>/manifest.json, or unset it to search the models/ folders",
                p.display()
            )
        })
    }

    /// The folders searched for shipped bundles, in order (see the module docs).
    pub fn roots(&self) -> Vec<PathBuf> {
        if let Some(root) = std::env::var_os("LCBC_MODELS").filter(|v| !v.is_empty()) {
            return vec![PathBuf::from(root)];
        }
        let mut out: Vec<PathBuf> = self.extra.clone();
        let mut push_ancestors = |start: &Path| {
            for dir in start.ancestors() {
                let c = dir.join("models");
                if !out.contains(&c) {
                    out.push(c);
                }
            }
        };
        if let Ok(exe) = std::env::current_exe() {
            if let Some(dir) = exe.parent() {
                push_ancestors(dir);
            }
        }
        if let Ok(cwd) = std::env::current_dir() {
            push_ancestors(&cwd);
        }
        out
    }
}

fn is_bundle_dir(dir: &Path) -> bool {
    dir.join("manifest.json").is_file()
}

/// A path of one plain component (`pendulum`, not `./pendulum` or `a/b`).
fn is_bare_name(p: &Path) -> bool {
    let mut c = p.components();
    matches!((c.next(), c.next()), (Some(Component::Normal(_)), None))
}

/// A bundle argument that is neither an existing path nor a shipped bundle's name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownBundle {
    /// The argument as given.
    pub spec: PathBuf,
    /// The shipped bundles there are (name → folder).
    pub shipped: BTreeMap<String, PathBuf>,
    /// Where shipped bundles were looked for (the first few roots).
    pub searched: Vec<PathBuf>,
}

impl std::fmt::Display for UnknownBundle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let spec = self.spec.display();
        if is_bare_name(&self.spec) {
            write!(
                f,
                "no bundle `{spec}`: it is neither a folder nor the name of a shipped bundle"
            )?;
        } else {
            write!(f, "bundle folder `{spec}` does not exist")?;
        }
        if self.shipped.is_empty() {
            let shown: Vec<String> = self
                .searched
                .iter()
                .map(|p| p.display().to_string())
                .collect();
            write!(
                f,
                "; no shipped bundles were found either (looked in {}); pass a bundle folder or \
                 set LCBC_MODELS to a folder holding <name>/manifest.json",
                if shown.is_empty() {
                    "nothing".to_string()
                } else {
                    shown.join(", ")
                }
            )
        } else {
            let list: Vec<String> = self
                .shipped
                .iter()
                .map(|(n, p)| format!("{n} ({})", p.display()))
                .collect();
            write!(
                f,
                "; pass a bundle folder or the name of a shipped bundle: {}",
                list.join(", ")
            )
        }
    }
}

impl std::error::Error for UnknownBundle {}

impl Search {
    /// The shipped bundle called `name` (a folder `<root>/<name>` holding
    /// `manifest.json` in the first root that has one), if any.
    pub fn find(&self, name: &str) -> Option<PathBuf> {
        if !is_bare_name(Path::new(name)) {
            return None;
        }
        self.roots()
            .into_iter()
            .map(|r| r.join(name))
            .find(|c| is_bundle_dir(c))
    }

    /// Every shipped bundle: name → folder (for each name, the first root's).
    pub fn shipped(&self) -> BTreeMap<String, PathBuf> {
        let mut out = BTreeMap::new();
        for root in self.roots() {
            let Ok(rd) = std::fs::read_dir(&root) else {
                continue;
            };
            let mut here: Vec<(String, PathBuf)> = rd
                .filter_map(|e| e.ok())
                .filter_map(|e| {
                    let name = e.file_name().into_string().ok()?;
                    let path = root.join(&name);
                    is_bundle_dir(&path).then_some((name, path))
                })
                .collect();
            here.sort();
            for (name, path) in here {
                out.entry(name).or_insert(path);
            }
        }
        out
    }

    /// The bundle folder an argument names: the path itself when it exists, else
    /// the shipped bundle of that name (a bare name only), else [`UnknownBundle`].
    pub fn locate(&self, spec: &Path) -> Result<PathBuf, UnknownBundle> {
        if spec.exists() {
            return Ok(spec.to_path_buf());
        }
        if let Some(s) = spec.to_str() {
            if let Some(found) = self.find(s) {
                return Ok(found);
            }
        }
        Err(UnknownBundle {
            spec: spec.to_path_buf(),
            shipped: self.shipped(),
            searched: self.roots().into_iter().take(6).collect(),
        })
    }

    /// The bundle folder to use for `env`: `explicit` as [`Search::locate`] resolves it,
    /// else the shipped bundle named after the env.
    pub fn resolve(&self, explicit: Option<&Path>, env: EnvId) -> Result<PathBuf> {
        if let Some(p) = explicit {
            return Ok(self.locate(p)?);
        }
        let name = env.as_str();
        if let Some(found) = self.find(name) {
            return Ok(found);
        }
        let roots = self.roots();
        let shown: Vec<String> = roots
            .iter()
            .take(6)
            .map(|c| c.join(name).display().to_string())
            .collect();
        bail!(
            "no bundle given (--bundle DIR, or bundle= from Python) and the shipped bundle \
             models/{name} was not found (looked in {}{}); pass a bundle or set LCBC_MODELS to a \
             folder holding {name}/manifest.json",
            shown.join(", "),
            if roots.len() > shown.len() {
                ", …"
            } else {
                ""
            },
        )
    }
}

/// Opens (and hash-checks) the bundle at `dir` and checks it is for `env`.
pub fn open(dir: &Path, env: EnvId) -> Result<Bundle> {
    let b = Bundle::open(dir).with_context(|| format!("cannot use bundle {}", dir.display()))?;
    let got = b.manifest.env.as_str();
    if got != env.as_str() {
        bail!(
            "bundle {} is for the {got} env, not {} (check the env and the bundle you passed)",
            dir.display(),
            env.as_str()
        );
    }
    let m = &b.manifest;
    if m.action_dim != lcbc_sim::env::ACTION_DIM || m.proprio_dim != lcbc_sim::env::PROPRIO_DIM {
        bail!(
            "bundle {}: action_dim {} and proprio_dim {} must both be 1 for the {} env",
            dir.display(),
            m.action_dim,
            m.proprio_dim,
            env.as_str()
        );
    }
    Ok(b)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A search with a root holding one bundle-like folder `name`.
    fn registered_root(tag: &str, name: &str) -> (Search, PathBuf) {
        let root = std::env::temp_dir().join(format!("lcbc-bundles-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(root.join(name)).unwrap();
        std::fs::write(root.join(name).join("manifest.json"), b"{}").unwrap();
        (Search::new().with_dir(root.clone()), root)
    }

    #[test]
    fn a_name_resolves_to_the_shipped_bundle_and_is_listed() {
        if std::env::var_os("LCBC_MODELS").is_some() {
            return; // LCBC_MODELS replaces every other root
        }
        let (search, root) = registered_root("name", "lcbc-test-named");
        let want = root.join("lcbc-test-named");
        assert_eq!(search.locate(Path::new("lcbc-test-named")).unwrap(), want);
        assert_eq!(search.find("lcbc-test-named").unwrap(), want);
        assert_eq!(search.shipped().get("lcbc-test-named"), Some(&want));
        // a path with a separator is a path, never a name
        let e = search
            .locate(Path::new("no/such/dir/lcbc-test-named"))
            .unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        assert!(search.find("./lcbc-test-named").is_none());
    }

    #[test]
    fn an_existing_path_wins_over_a_name() {
        // `src` exists in the crate folder (cargo runs tests there); a shipped
        // bundle of the same name must not shadow it
        let (search, _root) = registered_root("wins", "src");
        if Path::new("src").exists() {
            assert_eq!(search.locate(Path::new("src")).unwrap(), Path::new("src"));
        }
        let abs = std::env::temp_dir();
        assert_eq!(search.locate(&abs).unwrap(), abs);
        assert_eq!(search.resolve(Some(&abs), EnvId::Dubins).unwrap(), abs);
    }

    #[test]
    fn an_unknown_name_lists_the_shipped_bundles() {
        if std::env::var_os("LCBC_MODELS").is_some() {
            return;
        }
        let (search, _root) = registered_root("unknown", "lcbc-test-listed");
        let e = search.locate(Path::new("no-such-bundle-name")).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("neither a folder nor the name of a shipped bundle"),
            "{msg}"
        );
        assert!(msg.contains("lcbc-test-listed"), "{msg}");
        // through resolve it stays a typed cause of the error chain
        let e = search
            .resolve(Some(Path::new("no-such-bundle-name")), EnvId::Pendulum)
            .unwrap_err();
        assert!(e.downcast_ref::<UnknownBundle>().is_some(), "{e:#}");
    }

    #[test]
    fn no_shipped_bundle_for_the_env_is_a_clear_error() {
        // (a shipped bundle may exist; only check the message when none does)
        if let Err(e) = Search::new().resolve(None, EnvId::Dubins) {
            let msg = format!("{e:#}");
            assert!(
                msg.contains("models/dubins") && msg.contains("--bundle"),
                "{msg}"
            );
        }
    }

    #[test]
    fn bare_names() {
        assert!(is_bare_name(Path::new("pendulum")));
        for p in ["./pendulum", "models/pendulum", "/pendulum", "..", ""] {
            assert!(!is_bare_name(Path::new(p)), "{p}");
        }
    }
}
