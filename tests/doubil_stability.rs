//! DoubIL's stage 2 on MuJoCo half-cheetah under heavy noise (sigma 3): the paper's pure
//! double-sample loss runs away, the anchored loss does not.
//!
//! The run-away is overfitting of the finite set of fresh samples along directions the
//! projected error cannot see: the training loss keeps falling while the held-out BC error
//! grows without bound (the reference implementation's 1e7 action error). Measured with
//! the settings below: the pure loss grew the held-out BC error 14x (until the fit's guard
//! stopped it), the anchored one 1.10x; with the SAC expert's demonstrations instead of a
//! random policy's, 99 -> 1006 in 3000 steps against 97..119 over 4000.

use std::sync::atomic::AtomicBool;

use causil::algos::doubil::DoubilConfig;
use causil::algos::{Algo, FitConfig, FitContext, Stop};
use causil::data::{Recorder, Recording, RecordingInfo};
use causil::env::EnvName;
use causil::net_policy::NetPolicy;
use causil::nets::NetConfig;
use causil::noise::{NoiseConfig, NoiseDims};
use causil::record::{record, RecordConfig};
use causil::train::{train, TrainConfig};

/// Six half-cheetah episodes of a fixed random 2x256 MLP "expert" under sigma-3 TCN.
fn noisy_cheetah(dir: &std::path::Path) -> Recording {
    let mut env = EnvName::HalfCheetah.make(None).unwrap();
    let spec = env.spec().clone();
    let net = NetConfig::default();
    let expert = NetPolicy::random(spec.obs_dim, spec.act_dim, &net, 11).unwrap();
    let noise = NoiseConfig {
        sigma: 3.0,
        horizon: 1,
        dims: NoiseDims::Shared,
    };
    let path = dir.join("cheetah.mcap");
    let mut recorder = Recorder::create(
        &path,
        RecordingInfo::new(&spec, noise, "random", "-", 0),
        true,
    )
    .unwrap();
    let config = RecordConfig {
        episodes: 6,
        noise,
        seed: 0,
    };
    record(
        env.as_mut(),
        &expert,
        &config,
        &mut recorder,
        &AtomicBool::new(false),
        &|_, _| {},
    )
    .unwrap();
    recorder.finish().unwrap();
    Recording::open(&path).unwrap()
}

/// Held-out BC errors of stage 2 at every validation, and how the fit stopped.
fn stage2(data: &Recording, anchor: f64) -> (Vec<f64>, Stop) {
    let config = TrainConfig {
        algo: Algo::Doubil,
        horizon: None,
        fit: FitConfig {
            steps: 4000,
            val_every: 250,
            patience: 0,
            hidden: vec![64, 64],
            lr: 1e-3,
            val_fraction: 0.2,
            ..FitConfig::default()
        },
        doubil: DoubilConfig {
            anchor,
            ..DoubilConfig::default()
        },
        residuil: Default::default(),
        tsls: Default::default(),
        model: None,
    };
    let mut log = Vec::new();
    let never = AtomicBool::new(false);
    let mut ctx = FitContext {
        log: Some(&mut log),
        progress: &|_, _, _, _| {},
        interrupted: &never,
    };
    let outcome = train(data, "test", &config, &mut ctx).unwrap();
    let errors = String::from_utf8(log)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|row| row["stage"] == "doubil-stage2")
        .map(|row| row["val_bc_mse"].as_f64().unwrap())
        .collect();
    (errors, outcome.stages.last().unwrap().stop)
}

#[test]
fn the_anchored_double_sample_loss_does_not_run_away() {
    let dir = tempfile::tempdir().unwrap();
    let data = noisy_cheetah(dir.path());
    let (paper, _) = stage2(&data, 0.0);
    let (ours, ours_stop) = stage2(&data, 0.1);
    let growth = |e: &[f64]| e.iter().copied().fold(0.0, f64::max) / e[0];
    // The paper's loss: the held-out BC error at least triples (measured: 14x).
    assert!(
        growth(&paper) > 3.0,
        "pure double-sample loss stayed bounded: {paper:?}"
    );
    // The anchored loss: within half again of where it started, and never stopped as
    // diverged (measured: 1.10x).
    assert!(growth(&ours) < 1.5, "anchored loss grew: {ours:?}");
    assert_ne!(ours_stop, Stop::Diverged);
    println!(
        "held-out BC error growth: pure {:.2}x, anchored {:.2}x",
        growth(&paper),
        growth(&ours)
    );
}
