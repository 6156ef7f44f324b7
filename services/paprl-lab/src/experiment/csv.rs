//! The runs' CSV files (one row per episode and object) and atomic writes of results.

use std::path::Path;

use paprl_proto::v1::EpisodeResult;

use crate::error::LabError;
use crate::preset::ExpMethod;

/// The CSV header of a run's file: one row per episode and object (one row with an empty
/// object for an episode without objects).
pub const CSV_HEADER: &str = "preset,method,seed,episode,reward,in_basket,objects,object_id,model_in_use,trust_factor";

/// The CSV rows of one run.
pub fn csv_rows(preset: &str, method: ExpMethod, seed: u64, results: &[EpisodeResult]) -> String {
    let mut out = String::with_capacity(results.len() * 80);
    for r in results {
        let n = r.objects.len();
        let head = format!("{preset},{method},{seed},{},{},{},{n}", r.episode, r.reward, r.in_basket);
        if r.objects.is_empty() {
            out.push_str(&format!("{head},,,\n"));
        }
        for o in &r.objects {
            out.push_str(&format!("{head},{},{},{}\n", o.object_id, o.model_in_use, o.trust_factor));
        }
    }
    out
}

/// Per-episode rewards read back from a run's CSV (one value per episode).
pub fn read_rewards(path: &Path) -> Result<Vec<f64>, LabError> {
    let text = std::fs::read_to_string(path).map_err(LabError::io(format!("reading {}", path.display())))?;
    let mut rewards: Vec<f64> = Vec::new();
    let mut last_episode = None;
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || LabError::Preset(format!("{}:{}: not a run CSV row", path.display(), i + 1));
        if f.len() != 10 {
            return Err(bad());
        }
        let episode: u64 = f[3].parse().map_err(|_| bad())?;
        if last_episode != Some(episode) {
            rewards.push(f[4].parse().map_err(|_| bad())?);
            last_episode = Some(episode);
        }
    }
    Ok(rewards)
}

/// Writes `text` to `path` atomically (a crash never leaves a half-written run that a later
/// invocation would take as finished).
pub fn write_atomic(path: &Path, text: &str) -> Result<(), LabError> {
    // `.tmp` after the whole name: `with_extension` would give `a.1.csv` and `a.1.json` (or
    // `a.1` and `a.2`) the same temporary file.
    let tmp = paprl_core::server::with_suffix(path, ".tmp");
    std::fs::write(&tmp, text).map_err(LabError::io(format!("writing {}", tmp.display())))?;
    std::fs::rename(&tmp, path).map_err(LabError::io(format!("renaming {}", tmp.display())))
}
