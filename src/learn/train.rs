//! From a recording to a trained policy: the instrument lag, the dataset and its split by
//! episode, the observation normaliser, the chosen learner, and the policy file's
//! metadata. `causil train`, `demo`, `sweep` and `detect` all come through here.

use std::path::PathBuf;
use std::time::Instant;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::data::{Dataset, Recording};
use crate::env::{Env, EnvName};
use crate::error::{Error, Result};
use crate::learn::deepiv::{self, DeepivConfig};
use crate::learn::dfiv::{self, DfivConfig};
use crate::learn::dmliv::{self, DmlivConfig};
use crate::learn::doubil::{self, DoubilConfig, DoubilData};
use crate::learn::residuil::{self, ResiduilConfig};
use crate::learn::resim::Anchors;
use crate::learn::tsls::{self, TslsConfig};
use crate::learn::{bc, Algo, Fit, FitConfig, FitContext, FitReport, Rows, Stop};
use crate::nn::scaling::Normalizer;
use crate::policy::file::PolicyMeta;
use crate::policy::network::NetPolicy;
use crate::seeds;

/// Everything a training run needs besides the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Which learner.
    pub algo: Algo,
    /// The instrument lag H; `None` takes the recording's noise horizon (at least 1).
    pub horizon: Option<usize>,
    /// Older (state, action) pairs in the instrument after `s_{t-H}` (0: the state alone).
    #[serde(default)]
    pub history: usize,
    /// Optimisation settings (shared by every learner and stage).
    pub fit: FitConfig,
    /// DoubIL's settings (also DeepIV's stage 2).
    pub doubil: DoubilConfig,
    /// DeepIV's model of the states.
    #[serde(default)]
    pub deepiv: DeepivConfig,
    /// ResiduIL's settings.
    pub residuil: ResiduilConfig,
    /// DFIV's settings.
    #[serde(default)]
    pub dfiv: DfivConfig,
    /// DML-IV's settings (its model of the states takes DeepIV's, stage 2 DoubIL's).
    #[serde(default)]
    pub dmliv: DmlivConfig,
    /// 2SLS's settings.
    #[serde(default)]
    pub tsls: TslsConfig,
    /// A user MJCF for DoubIL's resimulation, instead of the shipped model.
    pub model: Option<PathBuf>,
}

impl TrainConfig {
    /// `algo` with these optimisation settings and every learner's own at its defaults:
    /// the recording's lag, no older pairs in the instrument, the shipped model.
    pub fn new(algo: Algo, fit: FitConfig) -> Self {
        Self {
            algo,
            horizon: None,
            history: 0,
            fit,
            doubil: DoubilConfig::default(),
            deepiv: DeepivConfig::default(),
            residuil: ResiduilConfig::default(),
            dfiv: DfivConfig::default(),
            dmliv: DmlivConfig::default(),
            tsls: TslsConfig::default(),
            model: None,
        }
    }

    /// Checks every learner's settings (each learner's `train` takes them as checked) and
    /// that the instrument suits the learner.
    pub fn validate(&self) -> Result<()> {
        check_instrument(self.algo, self.history)?;
        self.fit.validate()?;
        self.doubil.validate()?;
        self.deepiv.validate()?;
        self.residuil.validate()?;
        self.dfiv.validate()?;
        self.dmliv.validate()?;
        self.tsls.validate()
    }
}

/// A trained policy with its metadata and what training did.
pub struct Outcome {
    /// The policy.
    pub policy: NetPolicy,
    /// What the policy file will say about it.
    pub meta: PolicyMeta,
    /// Each fit stage's report (DoubIL and DeepIV: stage 1, then stage 2; DML-IV: each
    /// fold's two first stages, then stage 2).
    pub stages: Vec<FitReport>,
    /// Wall time of DoubIL's resimulation in seconds (0 for the others).
    pub resim_s: f64,
    /// Fresh states DoubIL resimulated or DeepIV and DML-IV drew from their models (0 for
    /// the others).
    pub fresh_states: usize,
    /// Total wall time in seconds.
    pub wall_s: f64,
}

/// DoubIL's path rows at lag j: the observation followed by the one j steps earlier as
/// the input (`n x 2 obs_dim`, normalised), the action as the target.
fn path_rows(d: &Dataset, normalizer: &Normalizer) -> Rows {
    let rows = Rows::new(&d.z, &d.obs, &d.act, d.len(), normalizer, normalizer);
    Rows {
        obs: tch::Tensor::cat(&[&rows.obs, &rows.z], 1),
        ..rows
    }
}

/// The instruments' normaliser: the observations' for each state in it, the recorded
/// actions' mean and spread on `train` for each action (the observations' alone for an
/// instrument without history).
fn instrument_normalizer(normalizer: &Normalizer, train: &Dataset) -> Result<Normalizer> {
    let act = Normalizer::fit(&train.act, train.len(), train.act_dim)?;
    let (mut mean, mut std) = (normalizer.mean.clone(), normalizer.std.clone());
    for _ in 0..train.history {
        mean.extend(normalizer.mean.iter().chain(&act.mean));
        std.extend(normalizer.std.iter().chain(&act.std));
    }
    Ok(Normalizer { mean, std })
}

/// Refuses an instrument history for DoubIL, which resimulates from the state H steps
/// back alone.
fn check_instrument(algo: Algo, history: usize) -> Result<()> {
    if history > 0 && algo == Algo::Doubil {
        return Err(Error::Invalid(format!(
            "DoubIL resimulates from the state H steps back alone, drawing from P(s_t | s_{{t-H}}), \
             not from P(s_t | history): --instrument-history {history} is for deepiv, dmliv, \
             residuil, dfiv and 2sls"
        )));
    }
    Ok(())
}

/// The unconfounded reference's targets (rows x act_dim): each row's clean expert action
/// plus the noise `a - a*` of another row, by a permutation seeded `seed`.
fn unconfounded_actions(d: &Dataset, seed: u64) -> Vec<f64> {
    let mut order: Vec<usize> = (0..d.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let k = d.act_dim;
    let mut act = d.expert_act.clone();
    for (i, &j) in order.iter().enumerate() {
        for c in 0..k {
            act[i * k + c] += d.act[j * k + c] - d.expert_act[j * k + c];
        }
    }
    act
}

/// The instrument lag for a recording: `requested`, or its noise horizon, at least 1.
pub fn horizon_for(recording: &Recording, requested: Option<usize>) -> Result<usize> {
    let h = requested.unwrap_or(recording.info.noise.horizon.max(1));
    if h == 0 {
        return Err(Error::Invalid(
            "the instrument lag H must be at least 1".into(),
        ));
    }
    let longest = recording
        .episodes
        .iter()
        .map(|e| e.steps.len())
        .max()
        .unwrap_or(0);
    if h >= longest {
        return Err(Error::file(
            &recording.path,
            format!("the instrument lag H = {h} is not shorter than the longest episode ({longest} steps)"),
        ));
    }
    Ok(h)
}

/// The environment a recording was made in, checked against its model hash.
pub fn recorded_env(
    recording: &Recording,
    model: Option<&std::path::Path>,
) -> Result<Box<dyn Env>> {
    if recording.info.env == EnvName::External {
        return Err(Error::file(
            &recording.path,
            format!(
                "recorded outside causil ({}), without MuJoCo states of a model causil \
                 loads: DoubIL resimulates recorded states in causil's simulator, so it cannot \
                 train on this file; bc, deepiv, dmliv, residuil, dfiv and 2sls need no simulator (a MuJoCo robot \
                 causil knows is recorded from Python as that env, with its model file, and \
                 then DoubIL trains on it with --model)",
                recording
                    .info
                    .source
                    .as_deref()
                    .unwrap_or("source not stated")
            ),
        ));
    }
    let env = recording.info.env.make(model)?;
    recording.check_env(env.spec())?;
    Ok(env)
}

/// Trains `config.algo` on `recording` (whose file hash is `data_hash`).
pub fn train(
    recording: &Recording,
    data_hash: &str,
    config: &TrainConfig,
    ctx: &mut FitContext<'_>,
) -> Result<Outcome> {
    let start = Instant::now();
    config.validate()?;
    if recording.episodes.is_empty() {
        return Err(Error::file(
            &recording.path,
            "the recording holds no episodes",
        ));
    }
    let horizon = horizon_for(recording, config.horizon)?;
    // DoubIL needs the simulator before any work; fail early on a model mismatch.
    let env = match config.algo {
        Algo::Doubil => Some(recorded_env(recording, config.model.as_deref())?),
        _ => None,
    };
    let dataset = Dataset::new(recording, horizon, config.history)?;
    let (train, val) = dataset.split(config.fit.val_fraction, config.fit.seed)?;
    if train.is_empty() || val.is_empty() {
        return Err(Error::file(
            &recording.path,
            format!(
                "{} episode(s) cannot be split into training and validation: record at least 2",
                dataset.episodes().len()
            ),
        ));
    }
    // Its rows live on in the two halves.
    drop(dataset);
    let normalizer = Normalizer::fit(&train.obs, train.len(), train.obs_dim)?;
    let z_normalizer = instrument_normalizer(&normalizer, &train)?;
    let rows = |d: &Dataset, act: &[f64]| {
        Rows::new(&d.z, &d.obs, act, d.len(), &normalizer, &z_normalizer)
    };
    let (train_rows, val_rows) = (
        rows(&train, &train.act).with_expert(&train.expert_act),
        rows(&val, &val.act).with_expert(&val.expert_act),
    );

    let on = |train, val| Fit {
        train,
        val,
        config: &config.fit,
    };
    let data = on(&train_rows, &val_rows);
    let (pi, stages, resim_s, fresh_states) = match config.algo {
        Algo::Bc => {
            let t = bc::train(data, "bc", ctx)?;
            (t.pi, vec![t.report], 0.0, 0)
        }
        Algo::Deepiv => {
            let d = deepiv::train(data, &config.doubil, &config.deepiv, ctx)?;
            let mut stages = d.stage1;
            stages.push(d.trained.report);
            (d.trained.pi, stages, 0.0, d.fresh_states)
        }
        Algo::Dmliv => {
            let d = dmliv::train(data, &config.doubil, &config.deepiv, &config.dmliv, ctx)?;
            let mut stages = d.nuisances;
            stages.push(d.trained.report);
            (d.trained.pi, stages, 0.0, d.fresh_states)
        }
        Algo::Residuil => {
            let t = residuil::train(data, &config.residuil, ctx)?;
            (t.pi, vec![t.report], 0.0, 0)
        }
        Algo::Dfiv => {
            let t = dfiv::train(data, &config.dfiv, ctx)?;
            (t.pi, vec![t.report], 0.0, 0)
        }
        Algo::Tsls => {
            let t = tsls::train(data, &config.tsls)?;
            (t.pi, vec![t.report], 0.0, 0)
        }
        Algo::Oracle => {
            // The clean expert actions as targets, for training and validation alike.
            let clean = |d: &Dataset| rows(d, &d.expert_act);
            let t = bc::train(on(&clean(&train), &clean(&val)), "oracle", ctx)?;
            (t.pi, vec![t.report], 0.0, 0)
        }
        Algo::Unconfounded => {
            let shuffled = |d: &Dataset, stream: u64| {
                let act =
                    unconfounded_actions(d, seeds::derive(config.fit.seed, "unconfounded", stream));
                rows(d, &act)
            };
            let t = bc::train(
                on(&shuffled(&train, 0), &shuffled(&val, 1)),
                "unconfounded",
                ctx,
            )?;
            (t.pi, vec![t.report], 0.0, 0)
        }
        Algo::Doubil => {
            let env = env.expect("built above for DoubIL");
            let history = (1..horizon)
                .map(|j| {
                    let (t, v) = Dataset::new(recording, j, 0)?
                        .split(config.fit.val_fraction, config.fit.seed)?;
                    Ok((path_rows(&t, &normalizer), path_rows(&v, &normalizer)))
                })
                .collect::<Result<Vec<_>>>()?;
            let doubil_data = DoubilData {
                train: &train_rows,
                train_anchors: Anchors {
                    z_obs: &train.z,
                    z_states: &train.z_state,
                },
                val: &val_rows,
                val_anchors: Anchors {
                    z_obs: &val.z,
                    z_states: &val.z_state,
                },
                dims: recording.info.noise.dims,
                normalizer: &normalizer,
                history: &history,
            };
            let d = doubil::train(env.as_ref(), &doubil_data, &config.fit, &config.doubil, ctx)?;
            let mut stages = d.stage1;
            stages.push(d.trained.report);
            (d.trained.pi, stages, d.resim_s, d.fresh_states)
        }
    };
    // A stage before the last one interrupted, or the last one before its first step,
    // leaves no policy of this algorithm (DoubIL's stage 1 is BC): nothing to return.
    let (last, earlier) = stages.split_last().expect("every learner reports a stage");
    if earlier.iter().any(|s| s.stop == Stop::Interrupted)
        || (last.stop == Stop::Interrupted && last.steps == 0)
    {
        return Err(Error::Interrupted);
    }
    let policy = NetPolicy::from_mlp(&pi, normalizer, None)?;
    let mut stored = config.clone();
    stored.horizon = Some(horizon);
    let info = &recording.info;
    // The environment and model the demonstrations came from, whichever model DoubIL
    // resimulated with (recorded_env has checked that the two agree).
    let mut meta = PolicyMeta::of(
        info.env,
        &info.model_hash,
        (info.obs_dim, info.act_dim),
        pi.config(),
        config.algo.as_str(),
        serde_json::to_value(&stored).map_err(|e| Error::Invalid(e.to_string()))?,
    );
    meta.data_hash = Some(data_hash.to_string());
    meta.data_episodes = recording.recorded_episodes();
    meta.noise = Some(recording.info.noise);
    meta.selection = last
        .path
        .as_ref()
        .map(|p| serde_json::to_value(p).map_err(|e| Error::Invalid(e.to_string())))
        .transpose()?;
    if last.stop == Stop::Interrupted {
        meta.interrupted = Some(format!("{} at step {}", last.stage, last.steps));
    }
    Ok(Outcome {
        policy,
        meta,
        stages,
        resim_s,
        fresh_states,
        wall_s: start.elapsed().as_secs_f64(),
    })
}
