//! Checkpoints of a SAC run: networks, optimiser moments, replay buffer, RNG position and the episode in progress, written atomically into a run directory and restored exactly.

use super::*;

/// The position of a [`ChaCha8Rng`]: seed, stream and word position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RngState {
    seed: [u8; 32],
    stream: u64,
    /// The word position (a u128, as decimal text).
    word_pos: String,
}

impl RngState {
    fn of(rng: &ChaCha8Rng) -> RngState {
        RngState {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    fn restore(&self) -> std::result::Result<ChaCha8Rng, String> {
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|_| format!("bad RNG word position {:?}", self.word_pos))?;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// What a checkpoint's `state.json` holds besides the tensor files.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CheckpointState {
    format: String,
    env: EnvName,
    model_hash: String,
    config: SacConfig,
    step: usize,
    updates: usize,
    episode: Episode,
    /// The simulator state of the episode, to continue it exactly.
    sim: SimState,
    rng: RngState,
    run: RunRecord,
}

/// What [`train`] keeps about a run across resumes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// Bytes of the JSON-lines log written up to the checkpoint (a resumed run truncates
    /// the log here, so no line is repeated).
    pub log_bytes: u64,
    /// Mean return and step of the best evaluation so far.
    pub best_eval: Option<(f64, usize)>,
    /// Episodes finished.
    pub episodes: u64,
}

/// The `format` field of a checkpoint's state.
const CHECKPOINT_FORMAT: &str = "causil-sac-checkpoint-v1";
/// The files of a checkpoint directory besides `state.json`.
const CHECKPOINT_FILES: [&str; 8] = [
    "actor.ot",
    "critic.ot",
    "target.ot",
    "alpha.ot",
    "actor.adam",
    "critic.adam",
    "alpha.adam",
    "replay.bin",
];

/// libtorch's message without the C++ backtrace it appends.
fn torch_message(e: &tch::TchError) -> String {
    let text = e.to_string();
    let first = text.lines().next().unwrap_or_default();
    first
        .split(" (Exception raised from")
        .next()
        .unwrap_or(first)
        .to_string()
}

/// The file in a run directory that names its latest checkpoint.
const LATEST: &str = "latest.json";

/// Writes a value as JSON to `path`, flushed to disk.
fn write_json_synced(path: &Path, value: &impl Serialize) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| Error::file(path, e.to_string()))?;
    let write = || -> std::io::Result<()> {
        let mut file = fs::File::create(path)?;
        file.write_all(&bytes)?;
        file.sync_all()
    };
    write().map_err(|e| Error::io(path, e))
}

/// Reads a JSON file.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = fs::read(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_slice(&bytes).map_err(|e| Error::file(path, e.to_string()))
}

impl Sac {
    /// Writes a checkpoint into `run_dir`, atomically: everything goes into a fresh
    /// directory `ckpt-<step>`, flushed, then `latest.json` is replaced (temp + rename)
    /// to name it, and older checkpoints are removed. `run` is stored with it.
    pub fn save_checkpoint(&self, run_dir: &Path, run: &RunRecord) -> Result<()> {
        fs::create_dir_all(run_dir).map_err(|e| Error::io(run_dir, e))?;
        let name = format!("ckpt-{:010}", self.step);
        let tmp = run_dir.join(format!(".{name}.tmp-{}", std::process::id()));
        if tmp.exists() {
            fs::remove_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
        }
        fs::create_dir(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let torch_err = |path: &Path, e: tch::TchError| Error::file(path, e.to_string());
        for (file, vs) in [
            ("actor.ot", &self.actor_vs),
            ("critic.ot", &self.critic_vs),
            ("target.ot", &self.target_vs),
            ("alpha.ot", &self.alpha_vs),
        ] {
            let path = tmp.join(file);
            vs.save(&path).map_err(|e| torch_err(&path, e))?;
        }
        for (file, opt) in [
            ("actor.adam", &self.actor_opt),
            ("critic.adam", &self.critic_opt),
            ("alpha.adam", &self.alpha_opt),
        ] {
            opt.save(&tmp.join(file))?;
        }
        self.replay.save(&tmp.join("replay.bin"))?;
        let state = CheckpointState {
            format: CHECKPOINT_FORMAT.into(),
            env: self.spec.name,
            model_hash: self.spec.model_hash.clone(),
            config: self.config.clone(),
            step: self.step,
            updates: self.updates,
            episode: self.episode.clone(),
            sim: self.env.state(),
            rng: RngState::of(&self.rng),
            run: run.clone(),
        };
        write_json_synced(&tmp.join("state.json"), &state)?;
        let dir = run_dir.join(&name);
        if dir.exists() {
            fs::remove_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        }
        fs::rename(&tmp, &dir).map_err(|e| Error::io(&dir, e))?;
        let latest = run_dir.join(LATEST);
        let pointer = serde_json::json!({ "checkpoint": name, "step": self.step });
        crate::files::write_atomic(&latest, pointer.to_string().as_bytes())?;
        // Older checkpoints are no longer named by latest.json.
        for entry in fs::read_dir(run_dir).map_err(|e| Error::io(run_dir, e))? {
            let entry = entry.map_err(|e| Error::io(run_dir, e))?;
            let file = entry.file_name();
            let file = file.to_string_lossy();
            if file.starts_with("ckpt-") && file != name {
                fs::remove_dir_all(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            }
        }
        Ok(())
    }

    /// Whether `run_dir` holds a checkpoint.
    pub fn has_checkpoint(run_dir: &Path) -> bool {
        run_dir.join(LATEST).is_file()
    }

    /// Restores the learner of `run_dir`'s latest checkpoint on `env` (the same env and
    /// model), to continue at the same step. Returns it with the run's record.
    pub fn load(env: Box<dyn Env>, run_dir: &Path) -> Result<(Sac, RunRecord)> {
        let latest_path = run_dir.join(LATEST);
        let latest: serde_json::Value = read_json(&latest_path)?;
        let name = latest["checkpoint"]
            .as_str()
            .filter(|n| n.starts_with("ckpt-") && !n.contains('/'))
            .ok_or_else(|| Error::file(&latest_path, "names no checkpoint"))?;
        let dir = run_dir.join(name);
        let state_path = dir.join("state.json");
        let state: CheckpointState = read_json(&state_path)?;
        let bad = |p: String| Error::file(&state_path, p);
        if state.format != CHECKPOINT_FORMAT {
            return Err(bad(format!(
                "format {:?}, expected {CHECKPOINT_FORMAT:?}",
                state.format
            )));
        }
        let spec = env.spec();
        if state.env != spec.name || state.model_hash != spec.model_hash {
            return Err(bad(format!(
                "a run on {} (model {}), but the env is {} (model {})",
                state.env, state.model_hash, spec.name, spec.model_hash
            )));
        }
        state.config.validate()?;
        for file in CHECKPOINT_FILES {
            if !dir.join(file).is_file() {
                return Err(Error::file(
                    &dir,
                    format!("the checkpoint lacks {file} (an incomplete or damaged run directory)"),
                ));
            }
        }
        let mut sac = Sac::build(env, state.config)?;
        let torch_err = |path: &Path, e: tch::TchError| Error::file(path, torch_message(&e));
        for (file, vs) in [
            ("actor.ot", &mut sac.actor_vs),
            ("critic.ot", &mut sac.critic_vs),
            ("target.ot", &mut sac.target_vs),
            ("alpha.ot", &mut sac.alpha_vs),
        ] {
            let path = dir.join(file);
            vs.load(&path).map_err(|e| torch_err(&path, e))?;
        }
        for (file, opt) in [
            ("actor.adam", &mut sac.actor_opt),
            ("critic.adam", &mut sac.critic_opt),
            ("alpha.adam", &mut sac.alpha_opt),
        ] {
            opt.load(&dir.join(file))?;
        }
        let (o, a) = (sac.spec.obs_dim, sac.spec.act_dim);
        sac.replay = Replay::load(&dir.join("replay.bin"), o, a, sac.config.buffer)?;
        sac.rng = state.rng.restore().map_err(bad)?;
        if state.episode.obs.len() != o {
            return Err(bad(format!(
                "the episode's observation has {} numbers, expected {o}",
                state.episode.obs.len()
            )));
        }
        let (reset_seed, noise_seed) = episode_seeds(sac.config.seed, state.episode.index);
        sac.env.reset(reset_seed)?;
        sac.env.restore(&state.sim)?;
        // The noise process is a function of the episode's seed and step: replaying its
        // first t draws puts it where the checkpoint left it.
        let start = (state.step.checked_sub(state.episode.t))
            .ok_or_else(|| bad("the episode is longer than the run".into()))?;
        sac.tcn = Tcn::new(sac.config.episode_noise(start), sac.spec.act_dim);
        sac.tcn.reset(noise_seed);
        for _ in 0..state.episode.t {
            sac.tcn.sample();
        }
        sac.episode = state.episode;
        sac.step = state.step;
        sac.updates = state.updates;
        Ok((sac, state.run))
    }
}
