//! Recording to a file against the bare env loop.

use super::*;

/// Recording throughput against the bare env loop.
#[derive(Debug, Clone, Serialize)]
pub struct RecordBench {
    /// Which robot.
    pub env: EnvName,
    /// Bare env loop: env steps per second with fixed actions.
    pub env_steps_per_s: f64,
    /// `record` with a 2x256 MLP policy, TCN noise, state capture and MCAP writing.
    pub record_steps_per_s: f64,
    /// record / env (goal: at least 0.7).
    pub ratio: f64,
    /// File size per 1000 recorded steps (one full episode) in bytes, zstd-compressed MCAP.
    pub bytes_per_1000_steps: f64,
}

/// Measures recording `episodes` episodes of `name` against the same number of bare steps.
pub fn record(name: EnvName, episodes: usize) -> Result<RecordBench> {
    use crate::data::{Recorder, RecordingInfo};
    use crate::env::noise::NoiseConfig;
    let dir = std::env::temp_dir().join(format!("causil-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| crate::Error::io(&dir, e))?;
    let mut env = name.make(None)?;
    let spec = env.spec().clone();
    let policy = NetPolicy::random(spec.obs_dim, spec.act_dim, &Default::default(), 7)?;
    let noise = NoiseConfig::new(
        name.default_sigma(),
        1,
        crate::env::noise::NoiseDims::Shared,
    );
    let path = dir.join("bench.mcap");
    let never = std::sync::atomic::AtomicBool::new(false);
    let mut bytes = 0u64;
    let mut steps_recorded = 0;
    let mut record_round = || -> Result<(usize, Duration)> {
        let start = Instant::now();
        let info = RecordingInfo::new(&spec, noise, "random 2x256 MLP", "none", 0);
        let mut recorder = Recorder::create(&path, info, true)?;
        let config = crate::data::record::RecordConfig {
            episodes,
            noise,
            seed: 0,
        };
        let steps = std::cell::Cell::new(0);
        crate::data::record::record(
            env.as_mut(),
            &policy,
            &config,
            &mut recorder,
            &[&never],
            &|_, s| steps.set(steps.get() + s.steps),
        )?;
        let written = recorder.finish()?;
        bytes = std::fs::metadata(&written)
            .map_err(|e| crate::Error::io(&written, e))?
            .len();
        steps_recorded = steps.get();
        Ok((steps.get(), start.elapsed()))
    };
    let mut bare = name.make(None)?;
    let actions = action_table(spec.max_steps, spec.act_dim);
    let bare_round = || bare_env_loop(bare.as_mut(), episodes, &actions);
    let (record_steps_per_s, env_steps_per_s) = interleaved(&mut record_round, bare_round)?;
    let _ = std::fs::remove_dir_all(&dir);
    Ok(RecordBench {
        env: name,
        env_steps_per_s,
        record_steps_per_s,
        ratio: record_steps_per_s / env_steps_per_s,
        bytes_per_1000_steps: 1000.0 * bytes as f64 / steps_recorded.max(1) as f64,
    })
}
