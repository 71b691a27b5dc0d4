//! Helpers shared by the integration tests.
#![allow(dead_code)] // each test binary uses a different subset

use std::path::PathBuf;

/// The shared data folder (`../shared` beside the checkout, as in CI), or
/// `$LCEC_SHARED`. Panics with instructions when neither exists: the real-data
/// tests must not pass by silently skipping.
pub fn shared_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("LCEC_SHARED") {
        return PathBuf::from(dir);
    }
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let candidate = manifest.join("..").join("shared");
    assert!(
        candidate.join("data/real").is_dir(),
        "shared data not found at {} — check out the project beside `shared/` or set LCEC_SHARED",
        candidate.display()
    );
    candidate
}

/// `shared/data/real/<rel>`.
pub fn real(rel: &str) -> PathBuf {
    shared_dir().join("data/real").join(rel)
}

/// The `pts_in_image_with_ref_extrinsic` figure of a `FRAMES.txt` line,
/// selected by its source and frame columns.
pub fn expected_points_in_image(source: &str, frame: &str) -> usize {
    let text = std::fs::read_to_string(shared_dir().join("data/real/FRAMES.txt")).expect("FRAMES.txt readable");
    let line = text
        .lines()
        .find(|l| {
            let cols: Vec<&str> = l.split(" | ").collect();
            cols.len() > 2 && cols[0] == source && cols[1] == frame
        })
        .unwrap_or_else(|| panic!("FRAMES.txt has no line for {source} | {frame}"));
    let field = line
        .split(" | ")
        .find_map(|c| c.strip_prefix("pts_in_image_with_ref_extrinsic="))
        .expect("line has pts_in_image_with_ref_extrinsic");
    field.parse().expect("a count")
}
