//! Finding and opening model bundles for the CLI.
//!
//! `--bundle DIR` wins. Without it, the shipped bundle `models/<env>` (a
//! folder holding `manifest.json`) is looked for, in order, in:
//!
//! 1. `$LCBC_MODELS/<env>` when `LCBC_MODELS` is set (and nowhere else then),
//! 2. folders registered with [`add_search_dir`] (the Python wheel registers
//!    its package's `lcbc/models`),
//! 3. `models/<env>` in the folder of the running executable and each of its
//!    ancestors (a source checkout's `target/<profile>/lcbc` finds the repo's
//!    `models/`),
//! 4. `models/<env>` in the current directory and each of its ancestors.
//!
//! When none exists the error lists where it looked and how to fix it. The
//! bundle's env must be the `--env` asked for, and its recorded env
//! parameters (`env.params`) define the simulated env.

use anyhow::{bail, Context, Result};
use lcbc_core::Bundle;
use lcbc_sim::{Env, EnvId};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

static SEARCH_DIRS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Adds a folder that holds shipped bundles as `<dir>/<env>/manifest.json`.
pub fn add_search_dir(dir: PathBuf) {
    let mut g = SEARCH_DIRS.lock().unwrap_or_else(|e| e.into_inner());
    if !g.contains(&dir) {
        g.push(dir);
    }
}

fn candidates(env: EnvId) -> Vec<PathBuf> {
    let name = env.as_str();
    if let Some(root) = std::env::var_os("LCBC_MODELS").filter(|v| !v.is_empty()) {
        return vec![PathBuf::from(root).join(name)];
    }
    let mut out: Vec<PathBuf> = SEARCH_DIRS
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .iter()
        .map(|d| d.join(name))
        .collect();
    let mut push_ancestors = |start: &Path| {
        for dir in start.ancestors() {
            let c = dir.join("models").join(name);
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

/// The bundle folder to use for `env`: `explicit`, else the shipped one.
pub fn resolve(explicit: Option<&Path>, env: EnvId) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let cands = candidates(env);
    if let Some(found) = cands.iter().find(|c| c.join("manifest.json").is_file()) {
        return Ok(found.clone());
    }
    let shown: Vec<String> = cands
        .iter()
        .take(6)
        .map(|c| c.display().to_string())
        .collect();
    bail!(
        "no bundle given (--bundle DIR, or bundle= from Python) and the shipped bundle \
         models/{} was not found (looked in {}{}); pass a bundle or set LCBC_MODELS to a \
         folder holding {}/manifest.json",
        env.as_str(),
        shown.join(", "),
        if cands.len() > shown.len() {
            ", …"
        } else {
            ""
        },
        env.as_str()
    )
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

/// The env with the parameters the bundle recorded (`env.params`, keys as in
/// the env's Rust names or their short forms m/l/g/v), validated.
pub fn env_of(bundle: &Bundle, id: EnvId) -> Result<Env> {
    let mut env = Env::new(id);
    let params = bundle.manifest.env_params.as_object();
    let num = |k: &str| params.and_then(|p| p.get(k)).and_then(|v| v.as_f64());
    match &mut env {
        Env::Pendulum(p) => {
            for (keys, field) in [
                (&["mass", "m"][..], &mut p.mass),
                (&["length", "l"][..], &mut p.length),
                (&["gravity", "g"][..], &mut p.gravity),
                (&["dt"][..], &mut p.dt),
                (&["max_torque"][..], &mut p.max_torque),
            ] {
                if let Some(v) = keys.iter().find_map(|k| num(k)) {
                    *field = v;
                }
            }
        }
        Env::Dubins(p) => {
            for (keys, field) in [
                (&["speed", "v"][..], &mut p.speed),
                (&["dt"][..], &mut p.dt),
                (&["max_turn_rate"][..], &mut p.max_turn_rate),
                (&["arena_half"][..], &mut p.arena_half),
                (&["obstacle_radius"][..], &mut p.obstacle_radius),
                (&["goal_radius"][..], &mut p.goal_radius),
            ] {
                if let Some(v) = keys.iter().find_map(|k| num(k)) {
                    *field = v;
                }
            }
            if let Some(g) = params
                .and_then(|p| p.get("goal"))
                .and_then(|g| g.as_array())
            {
                if let [Some(x), Some(y)] =
                    [g.first(), g.get(1)].map(|v| v.and_then(|v| v.as_f64()))
                {
                    p.goal = [x, y];
                }
            }
        }
    }
    env.validate()
        .with_context(|| format!("bundle {}: env.params", bundle.dir.display()))?;
    Ok(env)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn explicit_bundle_wins_and_missing_is_a_clear_error() {
        let p = Path::new("/some/where");
        assert_eq!(resolve(Some(p), EnvId::Dubins).unwrap(), p);
        // (a shipped bundle may exist later; only check the message when none does)
        if let Err(e) = resolve(None, EnvId::Dubins) {
            let msg = format!("{e:#}");
            assert!(
                msg.contains("models/dubins") && msg.contains("--bundle"),
                "{msg}"
            );
        }
    }
}
