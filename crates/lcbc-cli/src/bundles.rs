//! `lcbc bundles`: the shipped bundles, one a line (how they are found:
//! [`lcbc_eval::bundles`]).

use anyhow::{Context, Result};
use clap::Args;
use lcbc_eval::bundles::Search;
use std::io::Write;

/// Arguments of `lcbc bundles`.
#[derive(Debug, Args)]
pub struct BundlesArgs {
    /// Print one JSON object (name → folder) on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `lcbc bundles`: lists the shipped bundles (name, folder), one a line.
/// Output that cannot be written (a closed pipe) is an error, never a panic.
pub fn run(args: &BundlesArgs, search: &Search) -> Result<u8> {
    if let Some(problem) = Search::models_var_problem() {
        anyhow::bail!(problem);
    }
    let all = search.shipped();
    let text = if args.json {
        let obj: serde_json::Map<String, serde_json::Value> = all
            .iter()
            .map(|(n, p)| (n.clone(), serde_json::Value::from(p.display().to_string())))
            .collect();
        serde_json::Value::Object(obj).to_string()
    } else if all.is_empty() {
        let shown: Vec<String> = search
            .roots()
            .iter()
            .take(6)
            .map(|p| p.display().to_string())
            .collect();
        let _ = writeln!(
            std::io::stderr(),
            "no shipped bundles found (looked in {}); set LCBC_MODELS to a folder holding \
             <name>/manifest.json",
            shown.join(", ")
        );
        return Ok(crate::EXIT_OK);
    } else {
        let width = all.keys().map(String::len).max().unwrap_or(0);
        let lines: Vec<String> = all
            .iter()
            .map(|(name, path)| format!("{name:<width$}  {}", path.display()))
            .collect();
        lines.join("\n")
    };
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}")
        .and_then(|()| out.flush())
        .context("cannot write to stdout")?;
    Ok(crate::EXIT_OK)
}
