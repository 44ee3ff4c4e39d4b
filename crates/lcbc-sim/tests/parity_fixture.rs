//! Cross-language parity: this test computes step, set membership, reference
//! actions, proprioception and frame hashes for a fixed table of inputs and
//! checks them against `tests/fixtures/sim_parity.json`; the Python tests
//! compare `lcbc`'s results with the same file, to the bit. Set
//! `LCBC_BLESS=1` to rewrite it after an intended change.

#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::approx_constant
)]

use lcbc_sim::{Env, EnvId, SetKind};
use serde_json::{json, Value};
use sha2::{Digest, Sha256};
use std::path::PathBuf;

fn inputs(id: EnvId) -> (Vec<f64>, Vec<f64>) {
    let env = Env::new(id);
    // A mix of sampled states and hand-picked edge cases.
    let mut states = env.sample(SetKind::D, 24, 2026).unwrap();
    let edges: &[f64] = match id {
        EnvId::Pendulum => &[
            std::f64::consts::PI - 1e-3,
            3.0,
            -std::f64::consts::PI,
            -3.5,
            0.0,
            0.0,
            std::f64::consts::FRAC_PI_2,
            1.5,
            0.2617993877991494,
            0.25,
        ],
        EnvId::Dubins => &[
            1.5, 1.5, 3.1, -0.7, 0.7, -3.14159, 0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 1.2, 1.2, 1.0,
        ],
    };
    states.extend_from_slice(edges);
    let n = states.len() / env.state_dim();
    let actions = (0..n).map(|k| ((k as f64) * 0.731).sin() * 9.0).collect();
    (states, actions)
}

fn compute(id: EnvId) -> Value {
    let env = Env::new(id);
    let (states, actions) = inputs(id);
    let dim = env.state_dim();
    let n = states.len() / dim;
    let mut next = vec![0.0; states.len()];
    env.step_batch(&states, &actions, &mut next).unwrap();
    let mut sets = serde_json::Map::new();
    for kind in SetKind::ALL {
        let mut flags = vec![false; n];
        env.contains_batch(kind, &states, &mut flags).unwrap();
        sets.insert(kind.to_string(), json!(flags));
    }
    let mut reference = vec![0.0; n];
    env.reference_batch(&states, &mut reference).unwrap();
    let proprio: Vec<f64> = states.chunks(dim).map(|s| env.proprio_one(s)).collect();
    let mut frames = vec![0u8; n * lcbc_sim::render::frame_len(48)];
    env.render_batch(&states, 48, &mut frames).unwrap();
    let hashes: Vec<String> = frames
        .chunks(lcbc_sim::render::frame_len(48))
        .map(|f| format!("{:x}", Sha256::digest(f)))
        .collect();
    let samples = env.sample(SetKind::U, 5, 7).unwrap();
    json!({
        "states": states, "actions": actions, "next": next, "sets": sets,
        "reference": reference, "proprio": proprio, "frame_size": 48,
        "frame_sha256": hashes, "sample_u_seed7": samples,
    })
}

#[test]
fn matches_committed_fixture() {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/sim_parity.json");
    let now = json!({
        "pendulum": compute(EnvId::Pendulum),
        "dubins": compute(EnvId::Dubins),
    });
    if std::env::var_os("LCBC_BLESS").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&now).unwrap()).unwrap();
    }
    let text = std::fs::read_to_string(&path).unwrap();
    let committed: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        committed, now,
        "results changed: rerun with LCBC_BLESS=1 only if intended"
    );
}
