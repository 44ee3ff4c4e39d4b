//! The true system's parameters: lcbc-sim's defaults or a JSON object the
//! caller gives (`--params`, `params=`), never a bundle's recorded
//! `env.params`; a mismatch with those is refused unless allowed
//! (ARCHITECTURE.md, "The true system").

use anyhow::{bail, Context, Result};
use lcbc_core::Bundle;
use lcbc_sim::{Env, EnvId};
use serde_json::{json, Value};

/// Where the true system's parameters came from.
const DEFAULT_PARAMS: &str = "lcbc-sim defaults";
/// The true system's parameters were given (`--params` / `params=`).
const GIVEN_PARAMS: &str = "--params";

/// The true system verify checks against: `id`'s lcbc-sim defaults,
/// overridden by `params` (a JSON object keyed as [`params_json`]
/// writes them, e.g. `{"dt": 0.05}`), validated. Returns the env and where
/// its parameters came from. The bundle's `env.params` are never used for
/// the truth: no hash covers them, and the true system is the user's to state.
pub fn true_env(id: EnvId, params: Option<&str>) -> Result<(Env, &'static str)> {
    match params {
        None => Ok((Env::new(id), DEFAULT_PARAMS)),
        Some(text) => {
            let env = Env::from_params_str(id, text)
                .context("the true system's parameters (--params)")?;
            Ok((env, GIVEN_PARAMS))
        }
    }
}

/// The canonical name of a parameter key a manifest may use (its short forms m/l/g/v).
fn canonical_param(env: &Env, key: &str) -> String {
    match (env, key) {
        (Env::Pendulum(_), "m") => "mass".into(),
        (Env::Pendulum(_), "l") => "length".into(),
        (Env::Pendulum(_), "g") => "gravity".into(),
        (Env::Dubins(_), "v") => "speed".into(),
        _ => key.to_string(),
    }
}

/// Compares the true system's parameters with the bundle's `env.params` (the
/// parameters it was trained with, as recorded): every parameter the bundle
/// records must equal the true one (a key the env does not have is a
/// mismatch too). A mismatch is an error unless `allow`; the returned block
/// goes into the report as `params_check` either way.
pub fn check_params(env: &Env, source: &str, bundle: &Bundle, allow: bool) -> Result<Value> {
    let truth = params_json(env);
    let recorded = &bundle.manifest.env_params;
    let mut mismatches = Vec::new();
    if let Some(obj) = recorded.as_object() {
        for (k, v) in obj {
            let key = canonical_param(env, k);
            let t = &truth[&key];
            let same = match (t, v) {
                (Value::Null, _) => false,
                (Value::Array(a), Value::Array(b)) => {
                    a.len() == b.len()
                        && a.iter()
                            .zip(b)
                            .all(|(x, y)| x.as_f64().is_some() && x.as_f64() == y.as_f64())
                }
                _ => t.as_f64().is_some() && t.as_f64() == v.as_f64(),
            };
            if !same {
                mismatches.push(json!({"key": k, "true": t, "bundle": v}));
            }
        }
    }
    let matches = mismatches.is_empty();
    if !matches && !allow {
        let what: Vec<String> = mismatches
            .iter()
            .map(|m| {
                format!(
                    "{} = {} (true) vs {} (bundle)",
                    m["key"].as_str().unwrap_or("?"),
                    m["true"],
                    m["bundle"]
                )
            })
            .collect();
        bail!(
            "the true system's parameters ({source}) differ from the bundle's training parameters (env.params in {}): {}; state the true system with --params (params= from Python) or pass --allow-params-mismatch (allow_params_mismatch=True) to verify against it anyway",
            bundle.dir.join("manifest.json").display(),
            what.join(", ")
        );
    }
    Ok(json!({
        "source": source,
        "true": truth,
        "bundle": recorded,
        "matches": matches,
        "mismatches": mismatches,
        "mismatch_allowed": allow,
    }))
}

/// An f32 as the shortest decimal that reads back as it (what a manifest wrote).
pub fn decimal(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::from(x))
}

/// An env's parameters as JSON (the report's `params`; lcbc-sim's one mapping).
pub fn params_json(env: &Env) -> Value {
    env.params_json()
}
