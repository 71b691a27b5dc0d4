//! The daemon's persistent state: the extrinsic in service and an append-only history.
//!
//! `STATE_DIR/extrinsic.json` is the project's extrinsic JSON (readable by `lcec
//! eval`/`export`) plus `origin`, `accepted_unix_s` and the uncertainty. It is
//! replaced atomically: written to a temporary file in the same directory,
//! fsynced, renamed over the old one, and the directory fsynced — a crash at any
//! point leaves either the old or the new file, never a torn one.
//! `STATE_DIR/history.jsonl` gets one JSON line per decision (accepted or
//! rejected, why, old and new extrinsic, the evidence), appended and fsynced.
//!
//! At start, a state file that does not parse is moved aside to
//! `extrinsic.json.corrupt-<unix seconds>` and reported; the daemon then falls back
//! to its configured extrinsic. It is never trusted and never fatal.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::json;

use crate::geometry::Extrinsic;
use crate::io::extrinsic::{format_extrinsic_json, matrix_rows, parse_extrinsic_json};
use crate::publish::Origin;

pub const STATE_FILE: &str = "extrinsic.json";
pub const HISTORY_FILE: &str = "history.jsonl";

/// A failure to write state (disk full, read-only, permissions): the daemon reports
/// it and keeps serving the extrinsic it has.
#[derive(Debug, thiserror::Error)]
#[error("state {path}: {operation}: {source}")]
pub struct StateError {
    pub path: PathBuf,
    pub operation: &'static str,
    #[source]
    pub source: std::io::Error,
}

fn io_error<'a>(path: &'a Path, operation: &'static str) -> impl FnOnce(std::io::Error) -> StateError + 'a {
    move |source| StateError { path: path.to_path_buf(), operation, source }
}

/// The extrinsic in service as persisted.
#[derive(Debug, Clone, PartialEq)]
pub struct Persisted {
    pub extrinsic: Extrinsic,
    pub origin: Origin,
    pub accepted_unix_s: f64,
    pub rotation_sigma_deg: Option<f64>,
    pub translation_sigma_m: Option<f64>,
}

/// What the state directory held at start.
#[derive(Debug, Clone, PartialEq)]
pub enum Restore {
    Restored(Persisted),
    Missing,
    /// The file did not parse; it was moved to `moved_to`.
    Corrupt {
        reason: String,
        moved_to: PathBuf,
    },
}

/// One line of the history.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Decision {
    pub unix_s: f64,
    /// `accepted` or `rejected`.
    pub decision: &'static str,
    pub origin: Origin,
    /// Why the candidate was computed (drift detected, manual request) and why the gate decided.
    pub why: String,
    pub old: Vec<[f64; 4]>,
    pub new: Vec<[f64; 4]>,
    pub evidence: serde_json::Value,
}

impl Decision {
    pub fn new(
        accepted: bool,
        origin: Origin,
        why: String,
        old: &Extrinsic,
        new: &Extrinsic,
        evidence: serde_json::Value,
    ) -> Self {
        Self {
            unix_s: now_unix_s(),
            decision: if accepted { "accepted" } else { "rejected" },
            origin,
            why,
            old: matrix_rows(old),
            new: matrix_rows(new),
            evidence,
        }
    }
}

pub fn now_unix_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default().as_secs_f64()
}

/// The state directory.
#[derive(Debug, Clone)]
pub struct StateStore {
    dir: PathBuf,
}

impl StateStore {
    /// Opens (creating) the directory and reads what it holds.
    pub fn open(dir: &Path) -> Result<(Self, Restore), StateError> {
        std::fs::create_dir_all(dir).map_err(io_error(dir, "creating the directory"))?;
        let store = Self { dir: dir.to_path_buf() };
        let path = store.state_path();
        let reason = match std::fs::read_to_string(&path) {
            Ok(text) => match parse_persisted(&text) {
                Ok(persisted) => return Ok((store, Restore::Restored(persisted))),
                Err(reason) => reason,
            },
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => return Ok((store, Restore::Missing)),
            Err(err) => format!("unreadable: {err}"),
        };
        let moved_to = store.corrupt_path();
        std::fs::rename(&path, &moved_to).map_err(io_error(&path, "moving a corrupt state file aside"))?;
        Ok((store, Restore::Corrupt { reason, moved_to }))
    }

    fn corrupt_path(&self) -> PathBuf {
        self.dir.join(format!("{STATE_FILE}.corrupt-{}", now_unix_s() as u64))
    }

    pub fn state_path(&self) -> PathBuf {
        self.dir.join(STATE_FILE)
    }

    pub fn history_path(&self) -> PathBuf {
        self.dir.join(HISTORY_FILE)
    }

    /// Replaces the extrinsic in service, atomically.
    pub fn save(&self, persisted: &Persisted) -> Result<(), StateError> {
        let extra = json!({
            "origin": persisted.origin,
            "accepted_unix_s": persisted.accepted_unix_s,
            "rotation_sigma_deg": persisted.rotation_sigma_deg,
            "translation_sigma_m": persisted.translation_sigma_m,
        });
        let text = format_extrinsic_json(&persisted.extrinsic, Some(&extra));
        let path = self.state_path();
        let temporary = self.dir.join(format!(".{STATE_FILE}.tmp-{}", std::process::id()));
        let mut file = File::create(&temporary).map_err(io_error(&temporary, "creating"))?;
        file.write_all(text.as_bytes()).map_err(io_error(&temporary, "writing"))?;
        file.sync_all().map_err(io_error(&temporary, "fsync"))?;
        drop(file);
        std::fs::rename(&temporary, &path).map_err(|source| {
            let _ = std::fs::remove_file(&temporary);
            StateError { path: path.clone(), operation: "renaming into place", source }
        })?;
        File::open(&self.dir).and_then(|dir| dir.sync_all()).map_err(io_error(&self.dir, "fsync of the directory"))
    }

    /// Appends one decision to the history.
    pub fn record(&self, decision: &Decision) -> Result<(), StateError> {
        let path = self.history_path();
        let mut line = serde_json::to_string(decision).unwrap_or_default();
        line.push('\n');
        let mut file =
            OpenOptions::new().create(true).append(true).open(&path).map_err(io_error(&path, "opening for append"))?;
        file.write_all(line.as_bytes()).map_err(io_error(&path, "appending"))?;
        file.sync_data().map_err(io_error(&path, "fsync"))
    }
}

fn parse_persisted(text: &str) -> Result<Persisted, String> {
    let extrinsic = parse_extrinsic_json(text).map_err(|e| e.to_string())?;
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let origin = serde_json::from_value(value.get("origin").cloned().unwrap_or(serde_json::Value::Null))
        .map_err(|e| format!("origin: {e}"))?;
    let accepted_unix_s =
        value.get("accepted_unix_s").and_then(|v| v.as_f64()).ok_or("accepted_unix_s: missing or not a number")?;
    Ok(Persisted {
        extrinsic,
        origin,
        accepted_unix_s,
        rotation_sigma_deg: value.get("rotation_sigma_deg").and_then(|v| v.as_f64()),
        translation_sigma_m: value.get("translation_sigma_m").and_then(|v| v.as_f64()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::canonical_extrinsic;
    use crate::metrics::perturb_in_lidar_frame;

    fn persisted(yaw: f64) -> Persisted {
        Persisted {
            extrinsic: perturb_in_lidar_frame(&canonical_extrinsic(), [yaw, 0.0, 0.0], [0.1, 0.0, 0.0]),
            origin: Origin::Auto,
            accepted_unix_s: 1_700_000_000.5,
            rotation_sigma_deg: Some(0.05),
            translation_sigma_m: None,
        }
    }

    #[test]
    fn a_write_killed_before_its_rename_leaves_the_last_accepted_extrinsic() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = StateStore::open(dir.path()).unwrap();
        store.save(&persisted(1.0)).unwrap();
        // What SIGKILL between write and rename leaves: a partial temporary file.
        std::fs::write(dir.path().join(format!(".{STATE_FILE}.tmp-4242")), "{\"T_camera_lidar\": [[0.1, ").unwrap();
        let (_, restore) = StateStore::open(dir.path()).unwrap();
        let Restore::Restored(back) = restore else { panic!("{restore:?}") };
        assert!((back.extrinsic.to_homogeneous() - persisted(1.0).extrinsic.to_homogeneous()).abs().max() < 1e-9);
    }

    #[test]
    fn saves_restores_and_keeps_a_history() {
        let dir = tempfile::tempdir().unwrap();
        let (store, restore) = StateStore::open(dir.path()).unwrap();
        assert_eq!(restore, Restore::Missing);
        store.save(&persisted(1.0)).unwrap();
        store.save(&persisted(2.0)).unwrap();
        let (_, restore) = StateStore::open(dir.path()).unwrap();
        let Restore::Restored(back) = restore else { panic!("{restore:?}") };
        assert!((back.extrinsic.to_homogeneous() - persisted(2.0).extrinsic.to_homogeneous()).abs().max() < 1e-9);
        assert_eq!((back.origin, back.rotation_sigma_deg, back.translation_sigma_m), (Origin::Auto, Some(0.05), None));
        // Readable by the other tools.
        crate::io::extrinsic::read_extrinsic_json(&store.state_path()).unwrap();
        let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().filter_map(|e| e.ok()).collect();
        assert_eq!(leftovers.len(), 1, "no temporary files left");

        let old = persisted(1.0).extrinsic;
        let new = persisted(2.0).extrinsic;
        store.record(&Decision::new(true, Origin::Auto, "drift".into(), &old, &new, json!({"margin": 0.01}))).unwrap();
        store.record(&Decision::new(false, Origin::Manual, "worse".into(), &new, &old, json!(null))).unwrap();
        let lines: Vec<serde_json::Value> = std::fs::read_to_string(store.history_path())
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        assert_eq!((lines[0]["decision"].as_str(), lines[1]["origin"].as_str()), (Some("accepted"), Some("manual")));
        assert_eq!(lines[0]["evidence"]["margin"], 0.01);
    }

    #[test]
    fn a_corrupt_state_file_is_set_aside_not_trusted() {
        let dir = tempfile::tempdir().unwrap();
        for junk in ["{\"T_camera_lidar\": [[1, 0", "{\"T_camera_lidar\": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"] {
            std::fs::write(dir.path().join(STATE_FILE), junk).unwrap();
            let (store, restore) = StateStore::open(dir.path()).unwrap();
            let Restore::Corrupt { reason, moved_to } = restore else { panic!("{restore:?}") };
            assert!(!reason.is_empty());
            assert!(moved_to.exists() && !store.state_path().exists());
            std::fs::remove_file(moved_to).unwrap();
        }
    }

    #[test]
    fn write_failures_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = StateStore::open(dir.path()).unwrap();
        // A directory where the state file should be: the rename cannot replace it.
        std::fs::create_dir(store.state_path()).unwrap();
        let err = store.save(&persisted(1.0)).unwrap_err();
        assert!(err.to_string().contains("extrinsic.json: renaming into place"), "{err}");
        let leftovers = std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(leftovers, 1, "the temporary file is removed");
    }
}
