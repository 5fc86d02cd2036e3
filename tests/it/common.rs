//! Helpers shared by the integration tests.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use causil::data::record::{record, RecordConfig};
use causil::data::{Recorder, Recording, RecordingInfo};
use causil::env::noise::NoiseConfig;
use causil::env::EnvName;

/// Records `episodes` LQG episodes (200 steps each) of the optimal controller under
/// `noise` into `dir/lqg.mcap` and reads them back.
pub fn lqg_recording(dir: &Path, episodes: usize, noise: NoiseConfig, seed: u64) -> Recording {
    let mut env = EnvName::Lqg.make(None).unwrap();
    let expert = causil::policy::experts::load(env.spec(), None).unwrap();
    let path = dir.join("lqg.mcap");
    let info = RecordingInfo::new(env.spec(), noise, &expert.description, &expert.hash, seed);
    let mut recorder = Recorder::create(&path, info, true).unwrap();
    let config = RecordConfig {
        episodes,
        noise,
        seed,
    };
    let never = AtomicBool::new(false);
    record(
        env.as_mut(),
        expert.policy.as_ref(),
        &config,
        &mut recorder,
        &[&never],
        &|_, _| {},
    )
    .unwrap();
    recorder.finish().unwrap();
    Recording::open(&path).unwrap()
}

/// The temporary files of outputs being written to `target` (`.tmp-<pid>-<n>-<name>` next
/// to it).
pub fn temp_files(target: &Path) -> Vec<PathBuf> {
    let suffix = format!("-{}", target.file_name().unwrap().to_string_lossy());
    let Ok(entries) = std::fs::read_dir(target.parent().unwrap()) else {
        return Vec::new();
    };
    entries
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(".tmp-") && name.ends_with(&suffix)
        })
        .collect()
}
