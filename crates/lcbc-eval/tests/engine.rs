//! The engine called as a library (no binary spawned): verify's results do
//! not depend on threads or batch size, its progress adds up, bad options
//! are refused before any work, and simulate is deterministic.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lcbc_eval::bundles::Search;
use lcbc_eval::progress::{Progress, Silent};
use lcbc_eval::simulate::{self, ControllerKind, Scenario};
use lcbc_eval::verify::{self, ActionsMode, Options};
use lcbc_sim::{EnvId, SetKind};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../lcbc-core/tests/fixtures")
        .join(name)
}

fn opts() -> Options {
    Options {
        env: EnvId::Pendulum,
        bundle: Some(fixture("tiny")),
        grid: Some(vec![7, 5]),
        seed: 3,
        prev_action: 0.0,
        batch: 8,
        threads: 2,
        out: None,
        search: Search::new(),
        provider: lcbc_core::Provider::Cpu,
        actions: ActionsMode::Grid,
        grid_points: 3,
        samples: 6,
        params: None,
        allow_params_mismatch: false,
    }
}

#[derive(Default)]
struct Count {
    started: Mutex<Vec<(String, u64)>>,
    done: AtomicU64,
    finished: AtomicU64,
}

impl Progress for Count {
    fn start(&self, command: &str, total: u64) {
        self.started.lock().unwrap().push((command.into(), total));
    }
    fn advance(&self, n: u64) {
        self.done.fetch_add(n, Ordering::SeqCst);
    }
    fn finish(&self) {
        self.finished.fetch_add(1, Ordering::SeqCst);
    }
}

#[test]
fn verify_reports_the_same_whatever_the_threads_and_batch() {
    let count = Count::default();
    let a = verify::verify(&opts(), &count).unwrap();
    assert_eq!(
        *count.started.lock().unwrap(),
        vec![("verify".to_string(), 35 + 6)]
    );
    assert_eq!(count.done.load(Ordering::SeqCst), 41);
    assert_eq!(count.finished.load(Ordering::SeqCst), 1);
    assert_eq!(a.cells.len(), 35);
    assert_eq!(a.samples.as_ref().map(|s| s.len()), Some(6));
    assert_eq!(a.report.verdict.fields.holds, a.holds);
    for (threads, batch) in [(1, 1), (2, 3), (1, 64)] {
        let b = verify::verify(
            &Options {
                threads,
                batch,
                ..opts()
            },
            &Silent,
        )
        .unwrap();
        assert_eq!(a.report, b.report, "threads {threads}, batch {batch}");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.cells.cand_b_model), bits(&b.cells.cand_b_model));
    }
}

#[test]
fn bad_options_are_refused_before_any_work() {
    for (o, want) in [
        (
            Options {
                grid: Some(vec![0, 5]),
                ..opts()
            },
            "grid",
        ),
        (
            Options {
                threads: 0,
                ..opts()
            },
            "threads",
        ),
        (
            Options {
                samples: usize::MAX,
                ..opts()
            },
            "samples",
        ),
        (
            Options {
                prev_action: f64::NAN,
                ..opts()
            },
            "previous action",
        ),
        (
            Options {
                grid_points: 0,
                ..opts()
            },
            "grid-points",
        ),
        (
            Options {
                params: Some("{\"dt\": -1}".into()),
                ..opts()
            },
            "dt",
        ),
    ] {
        let count = Count::default();
        let e = verify::verify(&o, &count).unwrap_err();
        assert!(format!("{e:#}").contains(want), "{want}: {e:#}");
        assert!(
            count.started.lock().unwrap().is_empty(),
            "{want}: the sweep started"
        );
    }
    let e = verify::verify(
        &Options {
            bundle: Some("no-such-bundle".into()),
            ..opts()
        },
        &Silent,
    )
    .unwrap_err();
    assert!(
        e.downcast_ref::<lcbc_eval::bundles::UnknownBundle>()
            .is_some(),
        "{e:#}"
    );
}

#[test]
fn simulate_is_deterministic_and_counts_its_episodes() {
    let o = simulate::Options {
        env: EnvId::Pendulum,
        controller: ControllerKind::Reference,
        init: SetKind::D,
        episodes: 3,
        steps: 25,
        seed: 11,
        bundle: None,
        out: None,
        gif_size: 64,
        search: Search::new(),
        provider: lcbc_core::Provider::Cpu,
    };
    let count = Count::default();
    let a = simulate::simulate_with(&o, &Scenario::default(), &count).unwrap();
    assert_eq!(
        *count.started.lock().unwrap(),
        vec![("simulate".to_string(), 3)]
    );
    assert_eq!(count.done.load(Ordering::SeqCst), 3);
    assert_eq!(a.episodes.len(), 3);
    assert!(a
        .episodes
        .iter()
        .all(|e| e.states.len() == 26 * 2 && e.actions.len() == 25));
    assert!(a.level.is_none(), "no out, no level field");
    let b = simulate::simulate(&o, &Silent).unwrap();
    assert_eq!(a.report, b.report);
    let other = simulate::simulate(
        &simulate::Options {
            seed: 12,
            ..o.clone()
        },
        &Silent,
    )
    .unwrap();
    assert_ne!(a.episodes[0].states, other.episodes[0].states);
}

#[test]
fn merged_shards_are_the_single_run_bit_for_bit() {
    use lcbc_eval::shard::{merge, verify_shard, Shard};
    let single = verify::verify(&opts(), &Silent).unwrap();
    for n in [1usize, 2, 7, 64] {
        let mut parts: Vec<_> = (0..n)
            .map(|k| verify_shard(&opts(), Shard::new(k, n).unwrap(), &Silent).unwrap())
            .collect();
        parts.reverse(); // the order they are given in does not matter
        let merged = merge(parts, None, &Search::new()).unwrap();
        assert_eq!(merged.report, single.report, "{n} shards");
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&merged.cells.cand_b_true),
            bits(&single.cells.cand_b_true)
        );
        assert_eq!(merged.holds, single.holds);
    }
    // refusals: a missing shard, a repeated one, another run's
    let part = |k, n, o: &Options| verify_shard(o, Shard::new(k, n).unwrap(), &Silent).unwrap();
    let e = merge(vec![part(0, 2, &opts())], None, &Search::new()).unwrap_err();
    assert!(e.to_string().contains("missing"), "{e}");
    let e = merge(
        vec![part(0, 2, &opts()), part(0, 2, &opts())],
        None,
        &Search::new(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("more than once"), "{e}");
    let other = Options { seed: 4, ..opts() };
    let e = merge(
        vec![part(0, 2, &opts()), part(1, 2, &other)],
        None,
        &Search::new(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("seed"), "{e}");
    let e = merge(
        vec![part(0, 2, &opts()), part(1, 3, &opts())],
        None,
        &Search::new(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("shards"), "{e}");
}

#[test]
fn a_tampered_shard_count_is_an_error_not_a_panic() {
    use lcbc_eval::shard::{merge, verify_shard, Shard};
    let p = verify_shard(&opts(), Shard::new(0, 2).unwrap(), &Silent).unwrap();
    for (k, n) in [(0, usize::MAX), (0, 0), (5, 2), (usize::MAX, 3)] {
        let mut q = p.clone();
        q.shard = Shard { k, n };
        assert!(merge(vec![q], None, &Search::new()).is_err(), "{k}/{n}");
    }
}
