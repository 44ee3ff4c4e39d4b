//! Golden frames: the rasteriser's bytes are pinned by PNGs committed under
//! `tests/golden/` at the repository root (also read by the Python tests).
//! Set `LCBC_BLESS=1` to rewrite them after an intended change of the scenes.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lcbc_sim::{Env, EnvId};
use std::path::PathBuf;

/// The states drawn in the golden frames.
fn golden_state(id: EnvId) -> Vec<f64> {
    match id {
        EnvId::Pendulum => vec![0.7, -1.3],
        EnvId::Dubins => vec![-0.9, 0.6, 0.8],
    }
}

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden")
}

fn render(id: EnvId, size: usize) -> Vec<u8> {
    let env = Env::new(id);
    let mut frame = vec![0u8; lcbc_sim::render::frame_len(size)];
    env.render_batch(&golden_state(id), size, &mut frame)
        .unwrap();
    frame
}

#[test]
fn frames_match_golden_pngs() {
    let bless = std::env::var_os("LCBC_BLESS").is_some();
    for id in EnvId::ALL {
        for size in [64u32, 224] {
            let frame = render(id, size as usize);
            let path = golden_dir().join(format!("{id}_{size}.png"));
            if bless {
                std::fs::create_dir_all(golden_dir()).unwrap();
                image::RgbImage::from_raw(size, size, frame.clone())
                    .unwrap()
                    .save(&path)
                    .unwrap();
            }
            let golden = image::open(&path)
                .unwrap_or_else(|e| {
                    panic!("{}: {e} (run with LCBC_BLESS=1 to create)", path.display())
                })
                .to_rgb8();
            assert_eq!(golden.dimensions(), (size, size));
            let differing = golden
                .as_raw()
                .iter()
                .zip(&frame)
                .filter(|(a, b)| a != b)
                .count();
            assert_eq!(differing, 0, "{}: {differing} bytes differ", path.display());
        }
    }
}

#[test]
fn rendering_is_repeatable() {
    for id in EnvId::ALL {
        assert_eq!(render(id, 224), render(id, 224));
    }
}
