//! DoubIL's stage 2 on MuJoCo half-cheetah under heavy noise (sigma 3): the paper's pure
//! double-sample loss runs away from the BC weights; the default (the same loss from a
//! fresh network, a ladder of budgets chosen on the held-out projected error) keeps
//! weights from before any run-away.
//!
//! The run-away is overfitting of the finite set of fresh samples along directions the
//! projected error cannot see: the training loss keeps falling while the held-out BC error
//! grows without bound (the reference implementation's 1e7 action error). The default pool
//! of fresh states per row removes most of it: with it the paper's loss and start stayed
//! within 1.3x of their low here, so the paper's stage 2 below keeps the paper's P = K.

use std::sync::atomic::AtomicBool;

use causil::data::record::{record, RecordConfig};
use causil::data::{Recorder, Recording, RecordingInfo};
use causil::env::noise::{NoiseConfig, NoiseDims};
use causil::env::EnvName;
use causil::learn::doubil::{DoubilConfig, Stage2Init};
use causil::learn::train::{train, TrainConfig};
use causil::learn::{Algo, FitConfig, FitContext, Select, Stop};
use causil::nn::nets::NetConfig;
use causil::policy::network::NetPolicy;

/// Six half-cheetah episodes of a fixed random 2x256 MLP "expert" under sigma-3 TCN.
fn noisy_cheetah(dir: &std::path::Path) -> Recording {
    let mut env = EnvName::HalfCheetah.make(None).unwrap();
    let spec = env.spec().clone();
    let net = NetConfig::default();
    let expert = NetPolicy::random(spec.obs_dim, spec.act_dim, &net, 11).unwrap();
    let noise = NoiseConfig::new(3.0, 1, NoiseDims::Shared);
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
        &[&AtomicBool::new(false)],
        &|_, _| {},
    )
    .unwrap();
    recorder.finish().unwrap();
    Recording::open(&path).unwrap()
}

/// Held-out BC errors of stage 2 at every validation (of the current weights, not the
/// ladder's averages), the kept weights' one, and how the fit stopped.
fn stage2(data: &Recording, doubil: DoubilConfig) -> (Vec<f64>, f64, Stop) {
    let fit = FitConfig {
        steps: 2000,
        val_every: 250,
        patience: 0,
        hidden: vec![64, 64],
        lr: 1e-3,
        val_fraction: 0.2,
        ..FitConfig::default()
    };
    let config = TrainConfig {
        doubil,
        ..TrainConfig::new(Algo::Doubil, fit)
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
        .filter(|row| row["stage"] == "doubil-stage2" && row.get("candidate_epochs").is_none())
        .map(|row| row["val_bc_mse"].as_f64().unwrap())
        .collect();
    let last = outcome.stages.last().unwrap();
    (errors, last.best.bc_mse, last.stop)
}

/// How far the held-out BC error rose above its lowest value before.
fn growth(errors: &[f64]) -> f64 {
    let mut low = f64::INFINITY;
    let mut worst: f64 = 1.0;
    for &e in errors {
        low = low.min(e);
        worst = worst.max(e / low);
    }
    worst
}

#[test]
fn the_default_stage_2_keeps_weights_from_before_a_run_away() {
    let dir = tempfile::tempdir().unwrap();
    let data = noisy_cheetah(dir.path());
    // The paper's stage 2: the pure double-sample loss from the BC weights, all steps, the
    // same K fresh states at every step.
    let paper = DoubilConfig {
        pool: Some(4),
        variance: 0.0,
        stage2_init: Stage2Init::Bc,
        select: Select::Best,
        stage2_epochs: 100,
        ..DoubilConfig::default()
    };
    let (paper, _, _) = stage2(&data, paper);
    // The default with a ladder shortened to 100 passes (for time).
    let ours = DoubilConfig {
        stage2_epochs: 100,
        ..DoubilConfig::default()
    };
    let (ours, kept, ours_stop) = stage2(&data, ours);
    let low = ours.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "held-out BC error growth: paper {:.2}x {paper:?}; default {:.2}x {ours:?}, kept {kept:.3}",
        growth(&paper),
        growth(&ours)
    );
    // The paper's loss: the held-out BC error at least triples over its low (measured:
    // 14x, until the fit loop's guard stopped it).
    assert!(
        growth(&paper) > 3.0,
        "pure double-sample loss stayed bounded: {paper:?}"
    );
    // The default: the kept weights within half again of the lowest held-out BC error of
    // the run, and the fit not stopped as diverged.
    assert!(
        kept < 1.5 * low,
        "kept {kept} against a low of {low}: {ours:?}"
    );
    assert_ne!(ours_stop, Stop::Diverged);
}
