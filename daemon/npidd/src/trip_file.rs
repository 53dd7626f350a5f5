//! Trips persist across restarts until cleared (DECISIONS.md): a small JSON file written when a
//! joint trips and removed by an explicit clear.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PersistedTrip {
    pub joint: String,
    pub reason: String,
    pub value: Option<f64>,
    pub limit: Option<f64>,
    pub run_id: u64,
    /// Seconds since the Unix epoch.
    pub at_unix_s: f64,
}

pub struct TripFile {
    path: Option<PathBuf>,
}

impl TripFile {
    pub fn new(path: Option<PathBuf>) -> Self {
        TripFile { path }
    }

    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// The trip left by an earlier run, if any. A file that cannot be parsed counts as a trip
    /// (it was written for a reason); its text is the reason.
    pub fn load(&self) -> Option<PersistedTrip> {
        let p = self.path.as_ref()?;
        let text = std::fs::read_to_string(p).ok()?;
        Some(serde_json::from_str(&text).unwrap_or(PersistedTrip {
            joint: String::new(),
            reason: format!(
                "unreadable trip file {}: {}",
                p.display(),
                text.chars().take(60).collect::<String>()
            ),
            value: None,
            limit: None,
            run_id: 0,
            at_unix_s: 0.0,
        }))
    }

    pub fn store(&self, trip: &PersistedTrip) -> std::io::Result<()> {
        let Some(p) = &self.path else { return Ok(()) };
        if let Some(dir) = p.parent() {
            std::fs::create_dir_all(dir)?;
        }
        let tmp = p.with_extension("tmp");
        std::fs::write(&tmp, serde_json::to_string_pretty(trip).expect("serialises") + "\n")?;
        std::fs::rename(tmp, p)
    }

    pub fn clear(&self) -> std::io::Result<()> {
        match &self.path {
            Some(p) => match std::fs::remove_file(p) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
                _ => Ok(()),
            },
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn store_load_clear() {
        let p = std::env::temp_dir().join(format!("npidd-trip-test-{}.json", std::process::id()));
        let f = TripFile::new(Some(p.clone()));
        assert!(f.load().is_none());
        let t = PersistedTrip {
            joint: "wrist".into(),
            reason: "PositionGuard".into(),
            value: Some(35.3),
            limit: Some(35.0),
            run_id: 2,
            at_unix_s: 1.0,
        };
        f.store(&t).unwrap();
        assert_eq!(f.load(), Some(t));
        std::fs::write(&p, "garbage").unwrap();
        assert!(f.load().unwrap().reason.contains("unreadable"));
        f.clear().unwrap();
        assert!(f.load().is_none());
        f.clear().unwrap();
    }
}
