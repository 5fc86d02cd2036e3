//! The learners' training throughput and resimulation, beside the paper's loops.

use super::roofline::Roofline;
use super::*;

/// Training throughput of the learners and resimulation throughput, on one dataset.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    /// Demonstrations used.
    pub episodes: usize,
    /// Who acted in them.
    pub expert: String,
    /// Gradient steps per learner.
    pub steps: usize,
    /// Torch threads of ours and the peer's loops.
    pub threads: usize,
    /// Milliseconds per gradient step, the step alone (validation and the selection's
    /// scoring apart, as the peer's loops have neither): BC.
    pub bc_ms: f64,
    /// DoubIL stage 1 (BC on the same data).
    pub doubil_stage1_ms: f64,
    /// DoubIL stage 2 with its defaults: the paper's double-sample loss over K = 4 of each
    /// row's pool, the A half through the network without a gradient (as the paper's).
    pub doubil_stage2_ms: f64,
    /// DoubIL stage 2 with the conditional-variance penalty (`--variance 0.5`).
    pub doubil_stage2_penalty_ms: f64,
    /// ResiduIL (two players, OAdam).
    pub residuil_ms: f64,
    /// DeepIV stage 1, the mixture density network of the states (DML-IV's too).
    pub deepiv_stage1_ms: f64,
    /// DFIV (both feature networks' steps on one minibatch of `dfiv_batch` rows; its
    /// ladder's output-layer refits, once per budget, are selection and not counted).
    pub dfiv_ms: f64,
    /// DFIV's minibatch: its default, or the training rows where there are fewer.
    pub dfiv_batch: usize,
    /// The paper's PyTorch loops from Python (`bench/peer_train.py` on Debian's
    /// python3-torch, the libtorch causil links), when `--peer` ran them in this run.
    pub peer: Option<PeerTimes>,
    /// What the speedups divide: "peer measured in this run", or "constants measured once
    /// on this kind of machine" (BC 1.35, ResiduIL 3.9, DoubIL stage 2 2.8, DeepIV stage 1
    /// 1.3, DFIV 52 ms at its 1024 rows).
    pub baseline: String,
    /// The paper's BC loop's ms per step over ours.
    pub speedup_bc: f64,
    /// See `speedup_bc`.
    pub speedup_residuil: f64,
    /// See `speedup_bc`: the like-for-like ratio for DoubIL's stage 2.
    pub speedup_doubil_stage2: f64,
    /// See `speedup_bc`: with the variance penalty, which the paper's loop has not.
    pub speedup_doubil_stage2_penalty: f64,
    /// See `speedup_bc`: DeepIV's stage 1 against the peer's loop of the same model.
    pub speedup_deepiv_stage1: f64,
    /// See `speedup_bc`: DFIV against the peer's step of the same two regressions.
    pub speedup_dfiv: f64,
    /// Wall time of DoubIL's resimulation on all cores in seconds.
    pub resim_s: f64,
    /// Fresh states per second on all cores.
    pub resim_states_per_s: f64,
    /// Fresh states per second on one core.
    pub resim_states_per_s_one_core: f64,
    /// Bare env loop on one core, env steps per second.
    pub env_steps_per_s_one_core: f64,
    /// Resimulation per core over the bare loop (goal: at least 0.8; H = 1, so one env
    /// step per fresh state, plus a restore and a policy call).
    pub resim_ratio: f64,
    /// Wall time of each stage in seconds: record, bc, doubil (both stages and
    /// resimulation), residuil, deepiv (both stages), dfiv.
    pub stage_s: Vec<(String, f64)>,
    /// The steps of BC, DoubIL's stage 2, ResiduIL and DeepIV's stage 1 against this
    /// machine's product rate on the same torch threads, measured before and after the fits
    /// ([`step_macs`]): how much faster the same products could run here.
    pub rooflines: Vec<(String, Roofline)>,
}

/// Milliseconds per step of the paper's loops, measured by `bench/peer_train.py`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PeerTimes {
    /// BC.
    pub bc_ms: f64,
    /// ResiduIL (one move of each player).
    pub residuil_ms: f64,
    /// DoubIL stage 2, the paper's loss (half of the K samples without gradient).
    pub doubil_stage2_ms: f64,
    /// DeepIV stage 1 (the same mixture density network as ours, in plain torch).
    pub deepiv_stage1_ms: f64,
    /// A DFIV step (the same two regressions and updates as ours, in plain torch).
    pub dfiv_ms: f64,
    /// The torch version that ran them.
    pub torch: String,
    /// Its torch threads (the same as ours).
    pub threads: usize,
}

/// The project's peer script, compiled in (as the shipped experts are), so that it runs
/// from any directory.
const PEER_SCRIPT: &str = include_str!("../../../bench/peer_train.py");

/// The peer's constants, measured once on this kind of machine (the fallback baseline;
/// DeepIV's later than the others with one other process on the second core, DFIV's in
/// the run of results/README.md's benchmarks table).
const PAPER_MS: PeerTimes = PeerTimes {
    bc_ms: 1.35,
    residuil_ms: 3.9,
    doubil_stage2_ms: 2.8,
    deepiv_stage1_ms: 1.3,
    dfiv_ms: 52.0,
    torch: String::new(),
    threads: 1,
};

/// Writes the peer's data (normalised `z`, `obs`, `act` and `samples` fresh states per row,
/// little-endian f32) and settings into `dir`, runs it for `steps` timed steps and reads
/// its times.
fn run_peer(
    peer: &Peer,
    dir: &Path,
    data: (&[f64], &[f64], &[f64], &[f64]),
    dims: (usize, usize, usize),
    dfiv: &crate::learn::dfiv::DfivConfig,
    steps: usize,
    threads: usize,
) -> Result<PeerTimes> {
    let (z, obs, act, fresh) = data;
    let (n, obs_dim, act_dim) = dims;
    let samples = fresh.len() / (n * obs_dim);
    let write = |name: &str, values: &[f64]| -> Result<()> {
        let bytes: Vec<u8> = values
            .iter()
            .flat_map(|&v| (v as f32).to_le_bytes())
            .collect();
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(|e| crate::Error::io(&path, e))
    };
    write("z.f32", z)?;
    write("obs.f32", obs)?;
    write("act.f32", act)?;
    write("fresh.f32", fresh)?;
    let fit = crate::learn::FitConfig::default();
    let residuil = crate::learn::residuil::ResiduilConfig::default();
    let deepiv = crate::learn::deepiv::DeepivConfig::default();
    let settings = serde_json::json!({
        "rows": n, "obs_dim": obs_dim, "act_dim": act_dim, "z_dim": obs_dim,
        "samples": samples, "batch": fit.batch, "hidden": [256, 256],
        // The paper's optimisers: Adam with L2 weight decay 1e-3, OAdam for the game.
        "bc": {"lr": 3e-4, "weight_decay": 1e-3},
        "residuil": {"lr": residuil.game_lr, "betas": [0.0, 0.01],
                     "adversary_penalty": 1e-3, "bc_reg": 0.0},
        "doubil": {"lr": 3e-4, "weight_decay": 1e-3},
        // DeepIV and DFIV have no paper loop: our settings.
        "deepiv": {"components": deepiv.components, "lr": fit.lr,
                   "weight_decay": fit.weight_decay},
        "dfiv": {"batch": dfiv.batch, "ridge": dfiv.ridge, "lr": dfiv.lr,
                 "instrument_hidden": dfiv.instrument_hidden},
    });
    let path = dir.join("peer.json");
    std::fs::write(&path, settings.to_string()).map_err(|e| crate::Error::io(&path, e))?;
    peer.run(
        ("peer_train.py", PEER_SCRIPT),
        dir,
        &[
            dir.as_os_str(),
            "--steps".as_ref(),
            steps.to_string().as_ref(),
            "--threads".as_ref(),
            threads.to_string().as_ref(),
        ],
    )
}

/// Multiply-adds per step of BC, DoubIL's stage 2 (its default loss: the A half of the K
/// samples forward, the B half forward and back to the weights), ResiduIL (the policy's move:
/// policy forward and back, adversary forward; the adversary's: policy forward, adversary
/// forward and back) and DeepIV's stage 1 (its mixture network forward and back), in that
/// order, for `obs_dim` observations (the instrument as long) and `act_dim` actions.
fn step_macs(obs_dim: usize, act_dim: usize) -> [f64; 4] {
    use super::roofline::{backward_macs, forward_macs};
    let fit = crate::learn::FitConfig::default();
    let pi = fit.net().widths(obs_dim, act_dim);
    let f = crate::nn::nets::NetConfig {
        hidden: crate::learn::residuil::ResiduilConfig::default().adversary_hidden,
        ..Default::default()
    }
    .widths(obs_dim, act_dim);
    let m = crate::learn::deepiv::DeepivConfig::default().components;
    let g = fit.net().widths(obs_dim, m * (1 + 2 * obs_dim));
    let trained = |w: &[usize]| forward_macs(w) + backward_macs(w, true, false);
    let half = (fit.batch * crate::learn::doubil::DoubilConfig::default().samples / 2) as f64;
    let b = fit.batch as f64;
    [
        b * trained(&pi),
        half * (forward_macs(&pi) + trained(&pi)),
        b * (trained(&pi) + forward_macs(&f) + forward_macs(&pi) + trained(&f)),
        b * trained(&g),
    ]
}

/// Runs the training benchmark on half-cheetah with `episodes` demonstrations of the
/// shipped expert (a random 2x256 MLP if there is none yet) at the default noise, on
/// `threads` torch threads; with `peer`, the paper's loops run on the same data in the same
/// run on as many threads and the speedups are against them, else against the constants
/// (measured on one thread).
pub fn train(
    episodes: usize,
    steps: usize,
    threads: usize,
    peer: Option<&Peer>,
) -> Result<TrainBench> {
    use crate::data::{Recorder, Recording, RecordingInfo};
    use crate::learn::resim::{self, Anchors};
    use crate::learn::train::TrainConfig;
    use crate::learn::{FitConfig, FitContext};
    let name = EnvName::HalfCheetah;
    if let Some(peer) = peer {
        peer.check()?;
    }
    crate::nn::nets::init_torch(threads)?;
    let peak_before = super::roofline::peak_gflops();
    let mut stage_s = Vec::new();
    let t = Instant::now();
    let mut env = name.make(None)?;
    let spec = env.spec().clone();
    let (policy, expert): (Box<dyn Policy>, String) =
        match crate::policy::experts::load(&spec, None) {
            Ok(e) => (e.policy, e.description),
            Err(_) => (
                Box::new(NetPolicy::random(
                    spec.obs_dim,
                    spec.act_dim,
                    &Default::default(),
                    7,
                )?),
                "random 2x256 MLP".into(),
            ),
        };
    let noise = crate::env::noise::NoiseConfig::new(
        name.default_sigma(),
        1,
        crate::env::noise::NoiseDims::Shared,
    );
    let dir = std::env::temp_dir().join(format!("causil-bench-train-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| crate::Error::io(&dir, e))?;
    let path = dir.join("demos.mcap");
    let mut recorder = Recorder::create(
        &path,
        RecordingInfo::new(&spec, noise, &expert, "-", 0),
        true,
    )?;
    let never = std::sync::atomic::AtomicBool::new(false);
    let config = crate::data::record::RecordConfig {
        episodes,
        noise,
        seed: 0,
    };
    crate::data::record::record(
        env.as_mut(),
        policy.as_ref(),
        &config,
        &mut recorder,
        &[&never],
        &|_, _| {},
    )?;
    recorder.finish()?;
    let recording = Recording::open(&path)?;
    let _ = std::fs::remove_dir_all(&dir);
    stage_s.push(("record".to_string(), t.elapsed().as_secs_f64()));

    let fit = FitConfig {
        steps,
        val_every: steps,
        patience: 0,
        ..FitConfig::default()
    };
    // The IV learners' budgets are passes over the training rows: as many as make `steps`,
    // all of them run (the whole budget averaged, not the ladder, which may stop early).
    let dataset = crate::data::Dataset::new(&recording, 1, 0)?;
    let rows = dataset.len() as f64 * (1.0 - fit.val_fraction);
    let epochs = ((steps * fit.batch) as f64 / rows).ceil().max(1.0) as usize;
    // DFIV's minibatch is its default unless there are fewer training rows, its budget as
    // many passes as make `steps` of them (its ladder may stop early: it has no other).
    let (train_part, _) = dataset.split(fit.val_fraction, fit.seed)?;
    let dfiv_batch = DfivConfig::default().batch.min(train_part.len());
    let dfiv = DfivConfig {
        batch: dfiv_batch,
        epochs: (steps * dfiv_batch).div_ceil(train_part.len()).max(1),
        ..DfivConfig::default()
    };
    let run = |algo, doubil: DoubilConfig| -> Result<crate::learn::train::Outcome> {
        let config = TrainConfig {
            algo,
            horizon: None,
            history: 0,
            fit: fit.clone(),
            doubil: DoubilConfig {
                stage2_epochs: epochs,
                select: Select::Average,
                ..doubil
            },
            deepiv: Default::default(),
            residuil: crate::learn::residuil::ResiduilConfig {
                game_epochs: epochs,
                select: Select::Average,
                ..Default::default()
            },
            dfiv: dfiv.clone(),
            dmliv: Default::default(),
            tsls: Default::default(),
            model: None,
        };
        crate::learn::train::train(&recording, "bench", &config, &mut FitContext::quiet())
    };
    use crate::learn::{dfiv::DfivConfig, doubil::DoubilConfig, Algo, Select};
    let bc = run(Algo::Bc, DoubilConfig::default())?;
    stage_s.push(("bc".to_string(), bc.wall_s));
    let doubil = run(Algo::Doubil, DoubilConfig::default())?;
    stage_s.push(("doubil".to_string(), doubil.wall_s));
    let penalty = DoubilConfig {
        variance: 0.5,
        ..DoubilConfig::default()
    };
    let doubil_penalty = run(Algo::Doubil, penalty)?;
    stage_s.push(("doubil --variance 0.5".to_string(), doubil_penalty.wall_s));
    let residuil = run(Algo::Residuil, DoubilConfig::default())?;
    stage_s.push(("residuil".to_string(), residuil.wall_s));
    let deepiv = run(Algo::Deepiv, DoubilConfig::default())?;
    stage_s.push(("deepiv".to_string(), deepiv.wall_s));
    let dfiv_fit = run(Algo::Dfiv, DoubilConfig::default())?;
    stage_s.push(("dfiv".to_string(), dfiv_fit.wall_s));

    // Resimulation on one core against the bare env loop on one core.
    let n = dataset.len().min(10_000);
    let anchors = Anchors {
        z_obs: &dataset.z[..n * spec.obs_dim],
        z_states: &dataset.z_state[..n],
    };
    let fresh = resim::FreshNoise {
        dims: noise.dims,
        scale: vec![vec![1.0; spec.act_dim]],
    };
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| crate::Error::Invalid(e.to_string()))?;
    let samples = 4;
    let mut bare = name.make(None)?;
    let actions = action_table(spec.max_steps, spec.act_dim);
    let (resim_one, bare_one) = interleaved(
        || {
            let start = Instant::now();
            let _pool = one.install(|| {
                resim::resimulate(
                    env.as_ref(),
                    &[policy.as_ref()],
                    &anchors,
                    &fresh,
                    samples,
                    0,
                )
            })?;
            Ok((n * samples, start.elapsed()))
        },
        || {
            let start = Instant::now();
            bare.reset(0)?;
            for i in 0..n * samples {
                bare.step(&actions[i % spec.max_steps])?;
            }
            Ok((n * samples, start.elapsed()))
        },
    )?;
    let peer_times = match peer {
        Some(peer) => {
            let normalizer =
                crate::nn::scaling::Normalizer::fit(&dataset.obs, dataset.len(), spec.obs_dim)?;
            let norm = |rows: &[f64]| {
                let mut rows = rows.to_vec();
                normalizer.apply(&mut rows);
                rows
            };
            let fresh = Vec::<f64>::from(
                &resim::resimulate(
                    env.as_ref(),
                    &[policy.as_ref()],
                    &anchors,
                    &fresh,
                    samples,
                    0,
                )?
                .to_kind(tch::Kind::Double)
                .view([-1]),
            );
            let peer_dir = dir.join("peer");
            std::fs::create_dir_all(&peer_dir).map_err(|e| crate::Error::io(&peer_dir, e))?;
            let o = spec.obs_dim;
            let times = run_peer(
                peer,
                &peer_dir,
                (
                    &norm(&dataset.z[..n * o]),
                    &norm(&dataset.obs[..n * o]),
                    &dataset.act[..n * spec.act_dim],
                    &norm(&fresh),
                ),
                (n, o, spec.act_dim),
                &dfiv,
                steps,
                threads,
            );
            let _ = std::fs::remove_dir_all(&dir);
            Some(times?)
        }
        None => None,
    };
    let base = peer_times.clone().unwrap_or(PAPER_MS);
    let ms = |o: &crate::learn::train::Outcome, i: usize| o.stages[i].ms_per_step;
    let peak = peak_before.max(super::roofline::peak_gflops());
    let [bc_macs, doubil_macs, residuil_macs, deepiv_macs] = step_macs(spec.obs_dim, spec.act_dim);
    let rooflines = [
        ("bc", bc_macs, ms(&bc, 0)),
        ("doubil stage 2", doubil_macs, ms(&doubil, 1)),
        ("residuil", residuil_macs, ms(&residuil, 0)),
        ("deepiv stage 1", deepiv_macs, ms(&deepiv, 0)),
    ]
    .into_iter()
    .map(|(name, macs, ms)| (name.to_string(), Roofline::new(peak, macs, ms)))
    .collect();
    Ok(TrainBench {
        baseline: if peer_times.is_some() {
            "peer measured in this run".into()
        } else {
            "constants measured once on this kind of machine".into()
        },
        peer: peer_times,
        episodes,
        expert,
        steps,
        threads,
        bc_ms: ms(&bc, 0),
        doubil_stage1_ms: ms(&doubil, 0),
        doubil_stage2_ms: ms(&doubil, 1),
        doubil_stage2_penalty_ms: ms(&doubil_penalty, 1),
        residuil_ms: ms(&residuil, 0),
        deepiv_stage1_ms: ms(&deepiv, 0),
        dfiv_ms: ms(&dfiv_fit, 0),
        dfiv_batch,
        speedup_bc: base.bc_ms / ms(&bc, 0),
        speedup_residuil: base.residuil_ms / ms(&residuil, 0),
        speedup_doubil_stage2: base.doubil_stage2_ms / ms(&doubil, 1),
        speedup_doubil_stage2_penalty: base.doubil_stage2_ms / ms(&doubil_penalty, 1),
        speedup_deepiv_stage1: base.deepiv_stage1_ms / ms(&deepiv, 0),
        speedup_dfiv: base.dfiv_ms / ms(&dfiv_fit, 0),
        resim_s: doubil.resim_s,
        resim_states_per_s: doubil.fresh_states as f64 / doubil.resim_s,
        resim_states_per_s_one_core: resim_one,
        env_steps_per_s_one_core: bare_one,
        resim_ratio: resim_one / bare_one,
        stage_s,
        rooflines,
    })
}
