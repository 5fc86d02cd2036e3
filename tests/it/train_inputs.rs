//! Bad inputs to training and evaluation are clear errors, not panics or nonsense.

use crate::common;

use causil::data::Recording;
use causil::env::noise::{NoiseConfig, NoiseDims};
use causil::env::EnvName;
use causil::learn::train::{train, TrainConfig};
use causil::learn::{Algo, FitConfig, FitContext};

/// An LQG recording at sigma 1, H 1, shared draws, seed 0.
fn sigma1_recording(dir: &std::path::Path, episodes: usize) -> Recording {
    let noise = NoiseConfig::new(1.0, 1, NoiseDims::Shared);
    common::lqg_recording(dir, episodes, noise, 0)
}

fn config(algo: Algo) -> TrainConfig {
    let fit = FitConfig {
        steps: 50,
        val_every: 25,
        linear: true,
        ..FitConfig::default()
    };
    TrainConfig::new(algo, fit)
}

fn error(recording: &Recording, config: &TrainConfig) -> String {
    match train(recording, "test", config, &mut FitContext::quiet()) {
        Ok(_) => panic!("training {:?} succeeded", config.algo),
        Err(e) => e.to_string(),
    }
}

#[test]
fn an_empty_recording_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut data = sigma1_recording(dir.path(), 3);
    data.episodes.clear();
    for algo in [Algo::Bc, Algo::Doubil, Algo::Residuil] {
        let e = error(&data, &config(algo));
        assert!(e.contains("no episodes") && e.contains("lqg.mcap"), "{e}");
    }
}

#[test]
fn a_single_episode_cannot_be_split_for_validation() {
    let dir = tempfile::tempdir().unwrap();
    let data = sigma1_recording(dir.path(), 1);
    let e = error(&data, &config(Algo::Bc));
    assert!(e.contains("record at least 2"), "{e}");
}

#[test]
fn an_instrument_lag_longer_than_the_episodes_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = sigma1_recording(dir.path(), 3);
    let mut c = config(Algo::Residuil);
    c.horizon = Some(200);
    let e = error(&data, &c);
    assert!(e.contains("H = 200") && e.contains("200 steps"), "{e}");
    c.horizon = Some(0);
    assert!(error(&data, &c).contains("at least 1"));
}

#[test]
fn doubil_needs_the_simulator_states() {
    let dir = tempfile::tempdir().unwrap();
    let mut data = sigma1_recording(dir.path(), 3);
    for step in data.episodes.iter_mut().flat_map(|e| e.steps.iter_mut()) {
        step.state = None;
    }
    let e = error(&data, &config(Algo::Doubil));
    assert!(e.contains("no simulator state"), "{e}");
}

#[test]
fn doubil_refuses_a_recording_of_another_model() {
    let dir = tempfile::tempdir().unwrap();
    let mut data = sigma1_recording(dir.path(), 3);
    data.info.model_hash = "0123456789abcdef".into();
    let e = error(&data, &config(Algo::Doubil));
    assert!(e.contains("0123456789abcdef"), "{e}");
    // The offline learners do not need the simulator and still train.
    train(
        &data,
        "test",
        &config(Algo::Residuil),
        &mut FitContext::quiet(),
    )
    .unwrap();
}

#[test]
fn a_policy_for_another_env_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let data = sigma1_recording(dir.path(), 3);
    let outcome = train(&data, "test", &config(Algo::Bc), &mut FitContext::quiet()).unwrap();
    let path = dir.path().join("lqg.policy");
    causil::policy::file::save(&path, &outcome.policy, &outcome.meta).unwrap();
    let e =
        causil::policy::experts::load(EnvName::HalfCheetah.make(None).unwrap().spec(), Some(&path))
            .err()
            .unwrap()
            .to_string();
    assert!(
        e.contains("trained for lqg") && e.contains("half-cheetah"),
        "{e}"
    );
    // And its metadata names what it was trained on.
    let (_, meta) = causil::policy::file::load(&path).unwrap();
    assert_eq!(meta.algo, "bc");
    assert_eq!(meta.data_hash.as_deref(), Some("test"));
    assert_eq!(meta.config["horizon"], 1);
}

#[test]
fn doubil_refuses_an_instrument_with_history() {
    // DoubIL draws s_t from P(s_t | s_{t-H}) by resimulation: conditioning on older states
    // and actions would need another sampler, so it says so instead of ignoring them.
    let dir = tempfile::tempdir().unwrap();
    let data = sigma1_recording(dir.path(), 3);
    let e = error(
        &data,
        &TrainConfig {
            history: 1,
            ..config(Algo::Doubil)
        },
    );
    assert!(
        e.contains("--instrument-history 1") && e.contains("P(s_t | s_{t-H})"),
        "{e}"
    );
}

#[test]
fn dmliv_refuses_the_settings_it_cannot_honour() {
    // Its stage 2 starts fresh and regresses E[a | z], not the recorded actions, so BC's
    // start and DoubIL's anchor to the actions have no meaning for it; one fold is no
    // cross-fit. Each is named, not ignored.
    use causil::learn::dmliv::DmlivConfig;
    use causil::learn::doubil::{DoubilConfig, Stage2Init};
    let dir = tempfile::tempdir().unwrap();
    let data = sigma1_recording(dir.path(), 3);
    let with = |doubil: DoubilConfig, folds: usize| TrainConfig {
        doubil,
        dmliv: DmlivConfig { folds },
        ..config(Algo::Dmliv)
    };
    let bc_start = DoubilConfig {
        stage2_init: Stage2Init::Bc,
        ..DoubilConfig::default()
    };
    let anchored = DoubilConfig {
        anchor: 0.5,
        ..DoubilConfig::default()
    };
    for (c, says) in [
        (with(bc_start, 2), "--stage2-init bc"),
        (with(anchored, 2), "--anchor"),
        (
            with(DoubilConfig::default(), 1),
            "dmliv-folds must be from 2 to 20, got 1",
        ),
    ] {
        let e = error(&data, &c);
        assert!(e.contains(says) && !e.contains("panicked"), "{e}");
    }
}

#[test]
fn deepiv_refuses_no_folds() {
    // One fold is Hartford et al.'s single model; none is no model of the states at all.
    use causil::learn::deepiv::DeepivConfig;
    let dir = tempfile::tempdir().unwrap();
    let data = sigma1_recording(dir.path(), 3);
    let none = TrainConfig {
        deepiv: DeepivConfig {
            folds: 0,
            ..DeepivConfig::default()
        },
        ..config(Algo::Deepiv)
    };
    let e = error(&data, &none);
    assert!(
        e.contains("deepiv-folds must be from 1 to 20, got 0"),
        "{e}"
    );
}
