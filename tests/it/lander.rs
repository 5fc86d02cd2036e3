//! The lander: its engines, outcomes and observation scaling, against the physics they
//! stand for (Gymnasium's LunarLanderContinuous constants).

use causil::env::{Env, EnvName, Lander, MjEnv};

fn lander() -> MjEnv<Lander> {
    MjEnv::<Lander>::load(None).unwrap()
}

/// Steps with a fixed action until the episode ends (or `limit` steps); the last step.
fn run(env: &mut dyn Env, action: [f64; 2], limit: usize) -> (usize, causil::env::Step) {
    for t in 1..=limit {
        let step = env.step(&action).unwrap();
        if step.terminated || step.truncated || t == limit {
            return (t, step);
        }
    }
    unreachable!()
}

#[test]
fn the_start_is_ten_metres_above_the_pad_with_a_random_push() {
    let mut env = lander();
    let spec = env.spec().clone();
    assert_eq!((spec.obs_dim, spec.act_dim, spec.max_steps), (8, 2, 1000));
    assert!((spec.dt - 0.02).abs() < 1e-15, "50 steps per second");
    let total: f64 = env.data().model().body_mass().iter().sum();
    assert!((total - 4.96).abs() < 1e-9, "mass {total}");
    let mut pushes = Vec::new();
    for seed in 0..200 {
        let obs = env.reset(seed).unwrap();
        assert_eq!(obs[0], 0.0);
        assert!((obs[1] - 9.4 / (20.0 / 3.0)).abs() < 1e-12, "{}", obs[1]);
        assert_eq!(&obs[4..], &[0.0; 4]);
        pushes.push([env.data().qvel()[0], env.data().qvel()[1]]);
    }
    // Uniform in +-1000 N for 1/50 s on 4.96 kg: +-4.03 m/s, mean 0, sd 4.03 / sqrt(3).
    for axis in 0..2 {
        let v: Vec<f64> = pushes.iter().map(|p| p[axis]).collect();
        let max = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(
            max <= 1000.0 / 50.0 / 4.96 && max > 3.8,
            "axis {axis}: {max}"
        );
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        // 200 draws: the mean's sd is 2.33 / sqrt(200) = 0.16; 4 sd.
        assert!(mean.abs() < 0.66, "axis {axis}: mean {mean}");
    }
}

#[test]
fn a_free_fall_crashes_and_a_slow_descent_lands() {
    let mut env = lander();
    // Engines off: about 13.7 m/s at the ground, the sprung legs give way, the hull hits.
    for seed in 0..5 {
        env.reset(seed).unwrap();
        let (t, last) = run(&mut env, [0.0, 0.0], 1000);
        assert!(last.terminated && t < 120, "seed {seed}: {t} steps");
        assert_eq!(last.reward.healthy, -100.0);
        // The outcome is the crash step's whole reward.
        assert_eq!(last.reward.total(), -100.0);
    }
    // Main engine at 55% (a0 = 0.1) against a hover at 57%, without the initial push: it
    // sinks slowly and comes to rest on its legs.
    let mut landed = 0;
    for seed in 0..5 {
        env.reset(seed).unwrap();
        env.data_mut().qvel_mut().fill(0.0);
        env.data_mut().forward().unwrap();
        let (_, last) = run(&mut env, [0.1, 0.0], 1000);
        if last.terminated && last.reward.healthy == 100.0 {
            landed += 1;
            assert_eq!(&last.obs[6..], &[1.0, 1.0], "seed {seed}: both legs down");
            assert!(
                last.obs[1].abs() < 0.01,
                "seed {seed}: height {}",
                last.obs[1]
            );
        }
    }
    assert_eq!(landed, 5);
    // At a0 = 0.3 (65%) it climbs: no landing in 200 steps.
    env.reset(0).unwrap();
    env.data_mut().qvel_mut().fill(0.0);
    env.data_mut().forward().unwrap();
    let (t, _) = run(&mut env, [0.3, 0.0], 200);
    assert_eq!(t, 200);
    assert!(env.data().qpos()[1] > 10.0);
}

#[test]
fn the_engines_follow_gymnasiums_action_map_and_fuel() {
    let env = lander();
    // Main off at or below 0, 50-100% above; sides off within +-0.5.
    let fuel = |a: [f64; 2]| -env.control_reward(&a);
    assert_eq!(fuel([0.0, 0.5]), 0.0);
    assert_eq!(fuel([-1.0, -0.3]), 0.0);
    assert!((fuel([1.0, 0.0]) - 0.3).abs() < 1e-15);
    assert!((fuel([0.5, 0.0]) - 0.3 * 0.75).abs() < 1e-15);
    assert!((fuel([0.0, 0.7]) - 0.03 * 0.7).abs() < 1e-15);
    assert!(
        (fuel([0.0, -2.0]) - 0.03).abs() < 1e-15,
        "clamped to the box"
    );
    // Side engines turn it one way or the other; in the dead zone they do nothing.
    let pitch = |a1: f64| {
        let mut env = lander();
        env.reset(0).unwrap();
        for _ in 0..10 {
            env.step(&[0.0, a1]).unwrap();
        }
        env.data().qpos()[2]
    };
    let (left, none, right) = (pitch(-0.8), pitch(0.4), pitch(0.8));
    assert!(none.abs() < 1e-12, "{none}");
    assert!(left < -0.01 && right > 0.01, "{left} {right}");
    assert!((left + right).abs() < 1e-9, "symmetric: {left} {right}");
}

#[test]
fn leaving_the_area_ends_the_episode_as_a_crash() {
    let mut env = lander();
    env.reset(0).unwrap();
    env.data_mut().qpos_mut()[0] = 9.99;
    env.data_mut().qvel_mut()[0] = 5.0;
    env.data_mut().forward().unwrap();
    let step = env.step(&[0.2, 0.0]).unwrap();
    assert!(step.terminated);
    assert_eq!(step.reward.total(), -100.0);
    assert!(step.obs[0] >= 1.0);
}

#[test]
fn the_shaping_reward_is_the_change_of_its_potential() {
    // Over an episode that stays in the air, the forward terms add up to the potential's
    // change from the start: -100 |pos| - 100 |vel| - 100 |pitch| (+ 10 per leg down).
    let potential = |o: &[f64]| {
        -100.0 * o[0].hypot(o[1]) - 100.0 * o[2].hypot(o[3]) - 100.0 * o[4].abs()
            + 10.0 * (o[6] + o[7])
    };
    let mut env = EnvName::Lander.make(None).unwrap();
    let start = env.reset(4).unwrap();
    let mut sum = 0.0;
    let mut obs = start.clone();
    for t in 0..60 {
        let step = env
            .step(&[0.3, if t % 20 < 10 { 0.9 } else { -0.9 }])
            .unwrap();
        assert!(!step.terminated);
        sum += step.reward.forward;
        obs = step.obs;
    }
    let change = potential(&obs) - potential(&start);
    assert!((sum - change).abs() < 1e-9, "{sum} vs {change}");
}
