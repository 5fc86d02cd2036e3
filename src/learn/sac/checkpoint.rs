//! Checkpoints of a SAC run: networks, optimiser moments, replay buffer, RNG position and
//! the episode in progress, written atomically as one safetensors file in the run
//! directory and restored exactly.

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

/// What a checkpoint's `__metadata__.causil` holds (as JSON) besides the tensors.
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
const CHECKPOINT_FORMAT: &str = "causil-sac-checkpoint-v2";
/// The checkpoint file of a run directory.
const CHECKPOINT: &str = "checkpoint.safetensors";
/// The file with which a run directory of an older causil named its checkpoint (a
/// `ckpt-*` directory of torch and raw files).
const OLD_LATEST: &str = "latest.json";
/// The key of the state in the checkpoint's `__metadata__`.
const META_KEY: &str = "causil";

impl Sac {
    /// Writes the checkpoint of `run_dir`, `checkpoint.safetensors`, atomically (replacing
    /// the previous one). Its tensors: every variable as `<network>.<name>` (actor, critic,
    /// target, alpha), the optimisers' moments under `actor_adam`, `critic_adam` and
    /// `alpha_adam` ([`Adam::save`]), the replay buffer under `replay` ([`Replay::save`]);
    /// `__metadata__.causil` holds the rest of the state (step, episode, simulator, RNG),
    /// with `run`.
    pub fn save_checkpoint(&self, run_dir: &Path, run: &RunRecord) -> Result<()> {
        fs::create_dir_all(run_dir).map_err(|e| Error::io(run_dir, e))?;
        let mut out = TensorsOut::default();
        for (prefix, vs) in self.stores() {
            for (name, t) in vs.variables() {
                let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
                let values = Vec::<f32>::from(&t.detach().contiguous());
                out.add(format!("{prefix}.{name}"), &shape, values);
            }
        }
        self.actor_opt.save(&mut out, "actor_adam");
        self.critic_opt.save(&mut out, "critic_adam");
        self.alpha_opt.save(&mut out, "alpha_adam");
        self.replay.save(&mut out);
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
        let path = run_dir.join(CHECKPOINT);
        let json = serde_json::to_string(&state).map_err(|e| Error::file(&path, e.to_string()))?;
        out.meta(META_KEY, json);
        out.write(&path).map(drop)
    }

    /// Whether `run_dir` holds a checkpoint (of this build or an older one).
    pub fn has_checkpoint(run_dir: &Path) -> bool {
        run_dir.join(CHECKPOINT).is_file() || run_dir.join(OLD_LATEST).is_file()
    }

    /// Restores the learner of `run_dir`'s checkpoint on `env` (the same env and model), to
    /// continue at the same step. Returns it with the run's record.
    pub fn load(env: Box<dyn Env>, run_dir: &Path) -> Result<(Sac, RunRecord)> {
        let path = run_dir.join(CHECKPOINT);
        let old = run_dir.join(OLD_LATEST);
        if !path.exists() && old.is_file() {
            return Err(Error::file(
                old,
                "names a checkpoint written by an older causil (torch files in a ckpt-* \
                 directory), which this build cannot read: start the run again in a new run \
                 directory",
            ));
        }
        let bytes = crate::files::read_input(&path, u64::MAX, "a checkpoint")?;
        let bad = |p: String| Error::file(&path, p);
        let file = TensorFile::parse(&bytes).map_err(bad)?;
        let text =
            (file.meta(META_KEY)).ok_or_else(|| bad("no causil state: not a checkpoint".into()))?;
        let state: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| bad(format!("the causil state is not valid JSON: {e}")))?;
        if state["format"] != CHECKPOINT_FORMAT {
            return Err(bad(format!(
                "format {}, expected {CHECKPOINT_FORMAT:?}",
                state["format"]
            )));
        }
        let state: CheckpointState = serde_json::from_value(state)
            .map_err(|e| bad(format!("the causil state is malformed: {e}")))?;
        let spec = env.spec();
        if state.env != spec.name || state.model_hash != spec.model_hash {
            return Err(bad(format!(
                "a run on {} (model {}), but the env is {} (model {})",
                state.env, state.model_hash, spec.name, spec.model_hash
            )));
        }
        state.config.validate()?;
        // What the rest of the state must fit, before any of it is used.
        if state.step > state.config.steps {
            return Err(bad(format!(
                "step {} is beyond the run's {} steps",
                state.step, state.config.steps
            )));
        }
        if state.episode.t > spec.max_steps {
            return Err(bad(format!(
                "the episode is at step {}, beyond the env's {} steps",
                state.episode.t, spec.max_steps
            )));
        }
        let mut sac = Sac::build(env, state.config)?;
        for (prefix, vs) in sac.stores() {
            for (name, mut var) in vs.variables() {
                let size = var.size();
                let shape: Vec<usize> = size.iter().map(|&d| d as usize).collect();
                let values = file.values::<f32>(&format!("{prefix}.{name}"), &shape);
                let values = values.map_err(bad)?;
                if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                    return Err(bad(format!("{prefix}.{name}[{i}] is not finite")));
                }
                let values = Tensor::of_slice(&values);
                tch::no_grad(|| var.copy_(&values.view(size.as_slice())));
            }
        }
        sac.actor_opt.load(&file, "actor_adam").map_err(bad)?;
        sac.critic_opt.load(&file, "critic_adam").map_err(bad)?;
        sac.alpha_opt.load(&file, "alpha_adam").map_err(bad)?;
        let (o, a) = (sac.spec.obs_dim, sac.spec.act_dim);
        sac.replay = Replay::load(&file, o, a, sac.config.buffer).map_err(bad)?;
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
