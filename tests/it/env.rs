//! The simulator core and the robots: sizes, semantics, exact restore, bad inputs.

use causil::env::{Ant, Env, EnvName, HalfCheetah, MjEnv};
use causil::sim::{Data, Model, SimError};
use causil::Error;

fn rollout_actions(env: &mut dyn Env, steps: usize, seed: u64) -> Vec<Vec<f64>> {
    // A deterministic, state-independent action sequence that exercises the joints.
    let n = env.spec().act_dim;
    (0..steps)
        .map(|t| {
            (0..n)
                .map(|i| ((t as f64 * 0.37 + i as f64 * 1.3 + seed as f64).sin()) * 1.2)
                .collect()
        })
        .collect()
}

#[test]
fn half_cheetah_has_the_standard_layout() {
    let env = MjEnv::<HalfCheetah>::load(None).unwrap();
    let spec = env.spec();
    assert_eq!((spec.obs_dim, spec.act_dim), (17, 6));
    assert!((spec.dt - 0.05).abs() < 1e-15);
    assert_eq!(spec.act_low, vec![-1.0; 6]);
    assert_eq!(spec.act_high, vec![1.0; 6]);
    let model = env.data().model();
    assert_eq!(
        (model.nq(), model.nv(), model.nu(), model.nbody()),
        (9, 9, 6, 8)
    );
    assert_eq!(
        model.actuator_gear(),
        vec![120.0, 90.0, 60.0, 120.0, 60.0, 30.0]
    );
    let total: f64 = model.body_mass().iter().sum();
    assert!((total - 14.0).abs() < 1e-9, "total mass {total}");
    let torso = model.body_mass()[1];
    assert!((torso - 6.25).abs() < 0.01, "torso mass {torso}");
    assert_eq!(model.integrator_name(), "Euler");
}

#[test]
fn ant_has_the_standard_layout() {
    let mut env = MjEnv::<Ant>::load(None).unwrap();
    let spec = env.spec().clone();
    assert_eq!((spec.obs_dim, spec.act_dim), (105, 8));
    assert!((spec.dt - 0.05).abs() < 1e-15);
    let model = env.data().model().clone();
    assert_eq!(
        (model.nq(), model.nv(), model.nu(), model.nbody()),
        (15, 14, 8, 14)
    );
    assert_eq!(model.actuator_gear(), vec![150.0; 8]);
    let total: f64 = model.body_mass().iter().sum();
    assert!((total - 0.911).abs() < 0.005, "total mass {total}");
    assert_eq!(model.integrator_name(), "RK4");
    assert_eq!(&model.qpos0()[..7], &[0.0, 0.0, 0.75, 1.0, 0.0, 0.0, 0.0]);
    let obs = env.reset(0).unwrap();
    assert_eq!(obs.len(), 105);
}

#[test]
fn zero_action_half_cheetah_barely_moves() {
    let mut env = EnvName::HalfCheetah.make(None).unwrap();
    env.reset(3).unwrap();
    let mut total = 0.0;
    let zero = vec![0.0; 6];
    for t in 0..1000 {
        let step = env.step(&zero).unwrap();
        total += step.reward.total();
        assert_eq!(step.truncated, t == 999);
        assert!(!step.terminated);
    }
    assert!(total.abs() < 5.0, "zero-action return {total}");
}

#[test]
fn zero_action_ant_stays_healthy_for_a_whole_episode() {
    let mut env = EnvName::Ant.make(None).unwrap();
    env.reset(1).unwrap();
    let zero = vec![0.0; 8];
    for t in 0..1000 {
        let step = env.step(&zero).unwrap();
        assert!(!step.terminated, "terminated at step {t}");
        assert_eq!(step.reward.healthy, 1.0);
        assert_eq!(step.truncated, t == 999);
    }
}

#[test]
fn ant_flipped_or_launched_terminates() {
    // Launched: a large upward velocity carries the torso above z = 1.
    let mut env = MjEnv::<Ant>::load(None).unwrap();
    env.reset(0).unwrap();
    env.data_mut().qvel_mut()[2] = 8.0;
    env.data_mut().forward().unwrap();
    let zero = vec![0.0; 8];
    let launched = (0..20).any(|_| env.step(&zero).unwrap().terminated);
    assert!(launched, "the launched ant never left the healthy range");

    // Flipped: upside down, it falls onto its back. The health rule is the torso height
    // alone (as in Gymnasium), so termination follows z exactly at every step.
    let mut env = MjEnv::<Ant>::load(None).unwrap();
    env.reset(0).unwrap();
    env.data_mut().qpos_mut()[3..7].copy_from_slice(&[0.0, 1.0, 0.0, 0.0]); // 180 deg about x
    env.data_mut().qvel_mut()[2] = -3.0;
    env.data_mut().forward().unwrap();
    for _ in 0..100 {
        let step = env.step(&zero).unwrap();
        let z = env.data().qpos()[2];
        assert_eq!(step.terminated, !(0.2..=1.0).contains(&z), "z = {z}");
        assert_eq!(step.reward.healthy, if step.terminated { 0.0 } else { 1.0 });
        if step.terminated {
            break;
        }
    }
}

#[test]
fn reward_terms_add_up() {
    for name in [EnvName::HalfCheetah, EnvName::Ant] {
        let mut env = name.make(None).unwrap();
        env.reset(7).unwrap();
        for action in rollout_actions(env.as_mut(), 50, 1) {
            let step = env.step(&action).unwrap();
            let r = step.reward;
            assert_eq!(r.total(), r.forward + r.control + r.contact + r.healthy);
            // The control cost is charged on the clamped action.
            let clamped: f64 = action.iter().map(|a| a.clamp(-1.0, 1.0).powi(2)).sum();
            let weight = if name == EnvName::Ant { 0.5 } else { 0.1 };
            assert!((r.control + weight * clamped).abs() < 1e-12);
        }
    }
}

#[test]
fn same_seed_same_episode() {
    for name in [EnvName::HalfCheetah, EnvName::Ant, EnvName::Lander] {
        let run = || {
            let mut env = name.make(None).unwrap();
            let mut trace = env.reset(42).unwrap();
            for action in rollout_actions(env.as_mut(), 100, 2) {
                trace.extend(env.step(&action).unwrap().obs);
            }
            trace
        };
        let (a, b) = (run(), run());
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        let mut env = name.make(None).unwrap();
        assert_ne!(env.reset(42).unwrap(), env.reset(43).unwrap());
    }
}

#[test]
fn restore_then_step_is_bit_identical() {
    for name in [EnvName::HalfCheetah, EnvName::Ant, EnvName::Lander] {
        let mut env = name.make(None).unwrap();
        env.reset(5).unwrap();
        let actions = rollout_actions(env.as_mut(), 300, 3);
        let mut states = Vec::new();
        let mut observations = Vec::new();
        for action in &actions {
            states.push(env.state());
            observations.push(env.step(action).unwrap().obs);
        }
        for start in [10, 77, 150, 299] {
            // A fresh env, restored mid-episode, replays the rest exactly.
            let mut fresh = env.fork().unwrap();
            fresh.reset(999).unwrap();
            fresh.restore(&states[start]).unwrap();
            for t in start..actions.len() {
                assert_eq!(fresh.state(), states[t], "{name}: state at {t}");
                let obs = fresh.step(&actions[t]).unwrap().obs;
                let same = obs
                    .iter()
                    .zip(&observations[t])
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "{name}: observation after step {t} from {start}");
            }
        }
    }
}

#[test]
fn restored_steps_keep_the_episode_clock() {
    let mut env = EnvName::HalfCheetah.make(None).unwrap();
    env.reset(0).unwrap();
    let zero = vec![0.0; 6];
    for _ in 0..998 {
        env.step(&zero).unwrap();
    }
    let state = env.state();
    let mut fresh = env.fork().unwrap();
    fresh.restore(&state).unwrap();
    assert!(!fresh.step(&zero).unwrap().truncated);
    assert!(fresh.step(&zero).unwrap().truncated);
}

#[test]
fn bad_actions_are_errors() {
    let mut env = EnvName::HalfCheetah.make(None).unwrap();
    env.reset(0).unwrap();
    let err = env.step(&[0.0; 5]).unwrap_err().to_string();
    assert!(err.contains("length 6, got 5"), "{err}");
    let err = env.step(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
    assert!(err.to_string().contains("not finite"), "{err}");
    // The env is still usable afterwards.
    env.step(&[0.0; 6]).unwrap();
}

#[test]
fn bad_models_are_clear_errors_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    std::env::set_current_dir(dir.path()).unwrap();

    let err = Model::from_xml("<mujoco><worldbody><body></mujoco>")
        .err()
        .unwrap();
    assert!(matches!(err, SimError::Load { .. }), "{err}");
    assert!(err.to_string().contains("MJCF string"), "{err}");

    let err = Model::from_file(std::path::Path::new("/no/such/model.xml"))
        .err()
        .unwrap();
    assert!(err.to_string().contains("/no/such/model.xml"), "{err}");

    // A valid model with the wrong actuators for the robot.
    let xml = include_str!("../../models/half_cheetah.xml")
        .replace(r#"<motor name="ffoot" joint="ffoot" gear="30"/>"#, "");
    let path = dir.path().join("five_motors.xml");
    std::fs::write(&path, xml).unwrap();
    let err = MjEnv::<HalfCheetah>::load(Some(&path)).err().unwrap();
    assert!(matches!(err, Error::Layout { .. }), "{err}");
    assert!(err.to_string().contains("actuators drive"), "{err}");

    // The same file loads as a model, and the user's own half-cheetah loads as the env.
    let ours = dir.path().join("cheetah.xml");
    std::fs::write(&ours, include_str!("../../models/half_cheetah.xml")).unwrap();
    let env = EnvName::HalfCheetah.make(Some(&ours)).unwrap();
    assert_eq!(env.spec().obs_dim, 17);
    assert!(EnvName::Ant.make(Some(&ours)).is_err());

    // MuJoCo wrote no log file into the working directory.
    assert!(!dir.path().join("MUJOCO_LOG.TXT").exists());
}

#[test]
fn a_diverging_simulation_is_an_error() {
    let model = Model::from_xml(include_str!("../../models/half_cheetah.xml")).unwrap();
    let mut data = Data::new(&model).unwrap();
    data.qvel_mut()[3] = 1e300;
    let err = data.step(1).unwrap_err();
    assert!(matches!(err, SimError::Diverged { .. }), "{err}");
    // Through the env too: an enormous velocity makes the next step fail, not NaN.
    let mut env = MjEnv::<HalfCheetah>::load(None).unwrap();
    env.reset(0).unwrap();
    env.data_mut().qvel_mut()[4] = f64::INFINITY;
    let err = env.step(&[0.0; 6]).unwrap_err();
    assert!(err.to_string().contains("diverged"), "{err}");
}

#[test]
fn restore_rejects_a_state_of_another_model() {
    let mut cheetah = EnvName::HalfCheetah.make(None).unwrap();
    let ant = EnvName::Ant.make(None).unwrap();
    let err = cheetah.restore(&ant.state()).unwrap_err().to_string();
    assert!(
        err.contains("qpos has 15 numbers, the model needs 9"),
        "{err}"
    );
}

/// Every observation and action number has a name (env info, detect's report), one per
/// number, none empty or repeated.
#[test]
fn observations_and_actions_are_named() {
    for name in [
        EnvName::HalfCheetah,
        EnvName::Ant,
        EnvName::Lander,
        EnvName::Lqg,
    ] {
        let env = name.make(None).unwrap();
        let spec = env.spec();
        for (names, len) in [
            (&spec.obs_names, spec.obs_dim),
            (&spec.act_names, spec.act_dim),
        ] {
            assert_eq!(names.len(), len, "{name}: {names:?}");
            assert!(names.iter().all(|n| !n.is_empty()), "{name}: {names:?}");
            let unique: std::collections::BTreeSet<_> = names.iter().collect();
            assert_eq!(unique.len(), len, "{name}: repeated names in {names:?}");
        }
    }
    let ant = EnvName::Ant.make(None).unwrap();
    assert_eq!(ant.spec().obs_names[0], "torso z");
    assert_eq!(ant.spec().obs_names[27], "torso contact torque x");
}
