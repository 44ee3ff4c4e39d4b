//! The files of `simulate --out`: `trajectories.csv`, `trajectories.png`,
//! `episode0.gif` and `summary.json`, written last.

use crate::image::{gif_bytes, png_bytes};
use crate::plot;
use anyhow::Result;
use lcbc_eval::files::{ensure_dir, remove_report, remove_stale_temporaries, write_atomic};
use lcbc_eval::progress::Progress;
use lcbc_eval::report::{to_pretty, SimulateFiles};
use lcbc_eval::simulate::{simulate_with, Options, Outcome, Scenario, LEVEL_GRID, MAX_GIF_FRAMES};
use lcbc_sim::{Env, SetKind};
use std::fmt::Write as _;
use std::path::Path;

/// Runs the episodes ([`lcbc_eval::simulate::simulate_with`]) and writes the
/// files of `opts.out` ([`write`]), `summary.json` last.
pub fn run(opts: &Options, sc: &Scenario, progress: &dyn Progress) -> Result<Outcome> {
    let mut o = simulate_with(opts, sc, progress)?;
    if let Some(dir) = &opts.out {
        o.report.files = Some(write(dir, opts, &o)?);
        write_atomic(&dir.join("summary.json"), to_pretty(&o.report)?.as_bytes())?;
    }
    Ok(o)
}

/// Writes the CSV, the plot and the GIF of `o` into `dir`; returns their
/// paths (the report's `files`). The summary is removed first; the
/// caller writes it last ([`run`]).
pub fn write(dir: &Path, opts: &Options, o: &Outcome) -> Result<SimulateFiles> {
    let (env, runs, level) = (&o.env, o.episodes.as_slice(), o.level.as_ref());
    ensure_dir(dir)?;
    // the old summary goes before any new file replaces one it describes;
    // the new one is written last (see `output`)
    remove_stale_temporaries(
        dir,
        &[
            "summary.json",
            "trajectories.csv",
            "trajectories.png",
            "episode0.gif",
        ],
    );
    remove_report(dir, "summary.json")?;
    let dim = env.state_dim();

    let mut csv = String::from("episode,step,");
    csv.push_str(&env.state_names().join(","));
    csv.push_str(",action,in_c,in_u,b,overridden,reason\n");
    for (e, r) in runs.iter().enumerate() {
        for (t, s) in r.states.chunks_exact(dim).enumerate() {
            let _ = write!(csv, "{e},{t}");
            for v in s {
                let _ = write!(csv, ",{v:?}");
            }
            match r.actions.get(t) {
                Some(a) => {
                    let _ = write!(csv, ",{a:?}");
                }
                None => csv.push(','),
            }
            let _ = write!(
                csv,
                ",{},{},",
                u8::from(env.contains(SetKind::C, s)),
                u8::from(env.contains(SetKind::U, s))
            );
            match r.b.get(t) {
                Some(b) if b.is_finite() => {
                    let _ = write!(csv, "{b:?}");
                }
                _ => {}
            }
            match (r.overridden.get(t), r.reasons.get(t)) {
                (Some(o), Some(reason)) => {
                    let _ = writeln!(csv, ",{},{reason}", u8::from(*o));
                }
                _ => csv.push_str(",,\n"),
            }
        }
    }
    write_atomic(&dir.join("trajectories.csv"), csv.as_bytes())?;

    let traces: Vec<&[f64]> = runs.iter().map(|r| r.states.as_slice()).collect();
    let field = level.map(|(v, x, y)| plot::Field {
        values: v,
        nx: LEVEL_GRID,
        ny: LEVEL_GRID,
        x: *x,
        y: *y,
    });
    let (w, h, plot) = plot::state_plane(env, &traces, field.as_ref())?;
    write_atomic(
        &dir.join("trajectories.png"),
        &png_bytes(w as u32, h as u32, plot)?,
    )?;

    if let Some(first) = runs.first() {
        let size = opts.gif_size;
        let scene = env.scene(size)?;
        let states: Vec<&[f64]> = first
            .states
            .chunks_exact(dim)
            .take(MAX_GIF_FRAMES)
            .collect();
        let dt = match env {
            Env::Pendulum(p) => p.dt,
            Env::Dubins(p) => p.dt,
        };
        let delay = (dt * 1000.0).round().clamp(0.0, 65_535.0) as u32;
        let gif = gif_bytes(size as u32, states.len(), delay, |i, f| {
            f.resize(lcbc_sim::render::frame_len(size), 0);
            Ok(scene.render_into(states[i], f)?)
        })?;
        write_atomic(&dir.join("episode0.gif"), &gif)?;
    }
    Ok(SimulateFiles {
        episode0_gif: dir.join("episode0.gif"),
        summary_json: dir.join("summary.json"),
        trajectories_csv: dir.join("trajectories.csv"),
        trajectories_png: dir.join("trajectories.png"),
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use lcbc_eval::report::SimulateReport;
    use lcbc_eval::simulate::ControllerKind;

    #[test]
    fn summary_json_reads_back_as_the_typed_report() {
        let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("../lcbc-core/tests/fixtures/tiny");
        // with a bundle (the monitor's fields) and without (none of them)
        for (controller, bundle) in [
            (ControllerKind::Filtered, Some(tiny)),
            (ControllerKind::Reference, None),
        ] {
            let dir = std::env::temp_dir().join(format!(
                "lcbc-report-simulate-{}-{controller:?}",
                std::process::id()
            ));
            let opts = Options {
                env: lcbc_sim::EnvId::Pendulum,
                controller,
                init: SetKind::D,
                episodes: 2,
                steps: 5,
                seed: 1,
                bundle,
                out: Some(dir.clone()),
                gif_size: 16,
                search: lcbc_eval::bundles::Search::new(),
                provider: lcbc_eval::Provider::Cpu,
            };
            let o = run(&opts, &Scenario::default(), &lcbc_eval::progress::Silent).unwrap();
            let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
            let back: SimulateReport = serde_json::from_str(&text).unwrap();
            assert_eq!(back, o.report);
            assert_eq!(back.monitor.is_some(), opts.bundle.is_some());
            assert_eq!(to_pretty(&back).unwrap(), text);
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }
}
