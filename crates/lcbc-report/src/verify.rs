//! The files of `verify --out`: `cells.csv` (and `samples.csv` with
//! `--samples`), the heatmaps and `report.json`, written last; a shard's
//! `partial.json` ([`run_shard`]), and the merge of the partials ([`merge`]).

use crate::heatmap::{self, Panel};
use crate::image::png_bytes;
use crate::plot::Field;
use anyhow::Result;
use lcbc_eval::files::{remove_report, remove_stale, remove_stale_temporaries, write_atomic};
use lcbc_eval::progress::Progress;
use lcbc_eval::report::{to_pretty, Heatmap, VerifyFiles};
use lcbc_eval::shard::{self, Partial, Shard};
use lcbc_eval::verify::{verify, Cells, Options, Outcome};
use lcbc_sim::Env;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// Runs verify ([`lcbc_eval::verify::verify`]) and writes the files of
/// `opts.out` ([`write`]), recording them in `files`.
pub fn run(opts: &Options, progress: &dyn Progress) -> Result<Outcome> {
    let mut o = verify(opts, progress)?;
    if let Some(out) = &opts.out {
        let t = Instant::now();
        o.files = Some(write(out, &o)?);
        o.timing.seconds += t.elapsed().as_secs_f64();
    }
    Ok(o)
}

/// Sweeps shard `shard` of the run `opts` describes and writes its
/// `partial.json` into `opts.out` (required: the partials are merged from
/// their folders, [`merge`]).
pub fn run_shard(opts: &Options, shard: Shard, progress: &dyn Progress) -> Result<Partial> {
    let Some(out) = &opts.out else {
        anyhow::bail!(
            "a shard (--shard, shard=) writes its partial.json into --out DIR (out=): give one"
        );
    };
    let p = shard::verify_shard(opts, shard, progress)?;
    remove_stale_temporaries(out, &["partial.json"]);
    let text = serde_json::to_string(&p).map_err(anyhow::Error::from)?;
    write_atomic(&out.join("partial.json"), text.as_bytes())?;
    Ok(p)
}

/// Merges the partials in `dirs` (each a shard's folder or its
/// `partial.json`) into the run's outcome, and writes its files into `out`
/// as a single run would.
pub fn merge(
    dirs: &[std::path::PathBuf],
    out: Option<&Path>,
    search: &lcbc_eval::bundles::Search,
) -> Result<Outcome> {
    let parts = dirs
        .iter()
        .map(|d| shard::read(d))
        .collect::<Result<Vec<Partial>>>()?;
    if let Some(out) = out {
        lcbc_eval::files::ensure_dir(out)?;
    }
    let mut o = shard::merge(parts, out.map(Path::to_path_buf), search)?;
    if let Some(out) = out {
        o.files = Some(write(out, &o)?);
    }
    Ok(o)
}

/// The files `verify --out` writes.
const OUTPUT_FILES: [&str; 6] = [
    "report.json",
    "cells.csv",
    "samples.csv",
    "b.png",
    "margin_model.png",
    "margin_true.png",
];

/// One CSV float: shortest round-trip form, `NaN` for NaN.
fn csv_float(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else {
        format!("{v:?}")
    }
}

/// The per-point CSV: one row per cell (with its grid index) or per sample
/// (`shape` = None); the candidate columns only when `cells` has candidates.
fn points_csv(env: &Env, cells: &Cells, shape: Option<&[usize]>) -> String {
    let dim = cells.dim;
    let m_model = cells.margin(&cells.b_next_model);
    let m_true = cells.margin(&cells.b_next_true);
    let with_cands = cells.n_candidates() > 0;
    let mut csv = String::from(if shape.is_some() { "cell," } else { "sample," });
    for k in 0..shape.map_or(0, <[usize]>::len) {
        let _ = write!(csv, "i{k},");
    }
    csv.push_str(&env.state_names().join(","));
    csv.push_str(
        ",in_c,in_u,history_ok,b_now,action,b_next_model,b_next_true,margin_model,margin_true,\
         status_model,status_true,certified,leaves_model,leaves_true",
    );
    if with_cands {
        csv.push_str(",viable,candidates_robust_pass,candidates_true_pass,sound_violations");
    }
    csv.push('\n');
    for i in 0..cells.len() {
        let _ = write!(csv, "{i}");
        if let Some(shape) = shape {
            for v in lcbc_eval::grid::grid_index(i, shape) {
                let _ = write!(csv, ",{v}");
            }
        }
        for v in &cells.states[i * dim..(i + 1) * dim] {
            let _ = write!(csv, ",{}", csv_float(*v));
        }
        let b = cells.b_now[i];
        let cert = cells.certified(i);
        let leaves = |x: f32| cert && x.is_finite() && x > 0.0;
        let _ = write!(
            csv,
            ",{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            u8::from(cells.in_c[i]),
            u8::from(cells.in_u[i]),
            u8::from(cells.history_ok[i]),
            csv_float(f64::from(b)),
            csv_float(f64::from(cells.action[i])),
            csv_float(f64::from(cells.b_next_model[i])),
            csv_float(f64::from(cells.b_next_true[i])),
            csv_float(m_model[i]),
            csv_float(m_true[i]),
            cells.status_model[i].as_str(),
            cells.status_true[i].as_str(),
            u8::from(cert),
            u8::from(leaves(cells.b_next_model[i])),
            u8::from(leaves(cells.b_next_true[i])),
        );
        if with_cands {
            let (r, t, bad) = cells.candidate_counts(i);
            let _ = write!(csv, ",{},{r},{t},{bad}", u8::from(cells.viable[i]));
        }
        csv.push('\n');
    }
    csv
}

/// Writes the files of `o` into `dir` (which exists): the old report is
/// removed first, `report.json` written last; returns the files written.
pub fn write(dir: &Path, o: &Outcome) -> Result<VerifyFiles> {
    let (env, axes, cells, samples, report) =
        (&o.env, &o.axes, &o.cells, o.samples.as_ref(), &o.report);
    let shape: Vec<usize> = axes.iter().map(|a| a.1.len()).collect();
    let m_model = cells.margin(&cells.b_next_model);
    let m_true = cells.margin(&cells.b_next_true);

    // the old report goes before any new file replaces one it describes
    // (and stale files of earlier runs with it); the new one comes last
    remove_stale_temporaries(dir, &OUTPUT_FILES);
    remove_report(dir, "report.json")?;
    if samples.is_none() {
        remove_stale(dir, "samples.csv")?;
    }
    write_atomic(
        &dir.join("cells.csv"),
        points_csv(env, cells, Some(&shape)).as_bytes(),
    )?;
    if let Some(sc) = samples {
        write_atomic(
            &dir.join("samples.csv"),
            points_csv(env, sc, None).as_bytes(),
        )?;
    }

    // heatmaps
    let b: Vec<f64> = cells.b_now.iter().map(|&v| f64::from(v)).collect();
    let (nx, ny) = (shape[0], shape[1]);
    let heads = shape.get(2).copied().unwrap_or(1);
    let range = |k: usize| {
        let v = &axes[k].1;
        let (lo, hi) = (v[0], v[v.len() - 1]);
        if hi > lo {
            (lo, hi)
        } else {
            (lo - 0.5, lo + 0.5)
        }
    };
    // per heading, the (x, y) plane with x slowest
    let plane = |values: &[f64], k: usize| -> Vec<f64> {
        (0..nx * ny).map(|c| values[c * heads + k]).collect()
    };
    // side of each panel's plot area, pixels
    let side = if heads > 1 { 296 } else { 592 };
    let draw = |name: &str, title: &str, values: &[f64], scale: f64| -> Result<Heatmap> {
        let planes: Vec<(Vec<f64>, Vec<f64>)> = (0..heads)
            .map(|k| (plane(values, k), plane(&b, k)))
            .collect();
        let panels: Vec<Panel> = planes
            .iter()
            .enumerate()
            .map(|(k, (v, bb))| Panel {
                values: Field {
                    values: v,
                    nx,
                    ny,
                    x: range(0),
                    y: range(1),
                },
                b: Field {
                    values: bb,
                    nx,
                    ny,
                    x: range(0),
                    y: range(1),
                },
                heading: (heads > 1 || matches!(env, Env::Dubins(_))).then(|| axes[2].1[k]),
            })
            .collect();
        let (w, h, rgb) = heatmap::render(env, &panels, side, scale, title)?;
        let path = dir.join(format!("{name}.png"));
        write_atomic(&path, &png_bytes(w as u32, h as u32, rgb)?)?;
        Ok(Heatmap {
            path,
            colour_scale_abs_max: scale,
        })
    };
    let margin_scale = heatmap::abs_max(&m_model).max(heatmap::abs_max(&m_true));
    let files = VerifyFiles {
        b_png: draw("b", heatmap::TITLE_B, &b, heatmap::abs_max(&b))?,
        cells_csv: dir.join("cells.csv"),
        margin_model_png: draw(
            "margin_model",
            heatmap::TITLE_MARGIN_MODEL,
            &m_model,
            margin_scale,
        )?,
        margin_true_png: draw(
            "margin_true",
            heatmap::TITLE_MARGIN_TRUE,
            &m_true,
            margin_scale,
        )?,
        report_json: dir.join("report.json"),
        samples_csv: samples.map(|_| dir.join("samples.csv")),
    };
    // the report last: its presence means the run completed
    write_atomic(&files.report_json, to_pretty(report)?.as_bytes())?;
    Ok(files)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use lcbc_eval::report::VerifyReport;
    use lcbc_eval::verify::ActionsMode;

    #[test]
    fn report_json_reads_back_as_the_typed_report() {
        let dir = std::env::temp_dir().join(format!("lcbc-report-verify-{}", std::process::id()));
        let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join("../lcbc-core/tests/fixtures/tiny");
        let opts = Options {
            env: lcbc_sim::EnvId::Pendulum,
            bundle: Some(bundle),
            grid: Some(vec![5, 4]),
            seed: 1,
            prev_action: 0.0,
            batch: 8,
            threads: 1,
            out: Some(dir.clone()),
            search: lcbc_eval::bundles::Search::new(),
            provider: lcbc_eval::Provider::Cpu,
            actions: ActionsMode::Grid,
            grid_points: 3,
            samples: 4,
            params: None,
            allow_params_mismatch: false,
        };
        let o = run(&opts, &lcbc_eval::progress::Silent).unwrap();
        let text = std::fs::read_to_string(dir.join("report.json")).unwrap();
        let back: VerifyReport = serde_json::from_str(&text).unwrap();
        assert_eq!(back, o.report);
        assert_eq!(to_pretty(&back).unwrap(), text);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
