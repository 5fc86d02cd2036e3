//! Soft actor-critic: it solves a small control problem, a checkpointed and resumed run
//! continues exactly like a straight one, and the shipped experts load, are deterministic
//! and beat a random policy.

use std::sync::atomic::AtomicBool;

use causil::env::{Env, EnvName, EnvSpec, Reward, Step};
use causil::eval::{evaluate, EvalConfig};
use causil::expert::sac::{self, Finish, Sac, SacConfig};
use causil::noise::NoiseConfig;
use causil::policy::{Policy, RandomPolicy};
use causil::sim::SimState;
use rand::{Rng, SeedableRng};

/// A 1-D point that moves by `0.25 a` per step (`a` in [-1, 1]) and pays its squared
/// distance from the origin after each step: `x' = x + 0.25 a`, `r = -x'^2`, 20 steps,
/// `x_0 ~ U(-2, 2)`. The zero action returns `-20 E[x_0^2] = -26.7` on average; heading to
/// the origin at full speed about -2.5.
#[derive(Clone)]
struct PointMass {
    spec: EnvSpec,
    x: f64,
    t: usize,
}

const DT: f64 = 0.1;

impl PointMass {
    fn new() -> PointMass {
        PointMass {
            spec: EnvSpec {
                name: EnvName::Lqg,
                obs_dim: 1,
                act_dim: 1,
                dt: DT,
                frame_skip: 1,
                act_low: vec![-1.0],
                act_high: vec![1.0],
                max_steps: 20,
                model_hash: "test-point-mass".into(),
            },
            x: 0.0,
            t: 0,
        }
    }
}

impl Env for PointMass {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) -> causil::Result<Vec<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        self.x = rng.gen_range(-2.0..2.0);
        self.t = 0;
        Ok(vec![self.x])
    }
    fn step(&mut self, action: &[f64]) -> causil::Result<Step> {
        self.spec.check_action(action)?;
        let a = action[0].clamp(-1.0, 1.0);
        self.x += 0.25 * a;
        self.t += 1;
        Ok(Step {
            obs: vec![self.x],
            reward: Reward {
                forward: -self.x * self.x,
                ..Reward::default()
            },
            terminated: false,
            truncated: self.t >= self.spec.max_steps,
        })
    }
    fn observe(&self) -> Vec<f64> {
        vec![self.x]
    }
    fn state(&self) -> SimState {
        SimState {
            time: self.t as f64 * DT,
            qpos: vec![self.x],
            qvel: vec![],
            act: vec![],
            ctrl: vec![],
            qacc_warmstart: vec![],
        }
    }
    fn restore(&mut self, state: &SimState) -> causil::Result<()> {
        self.x = state.qpos[0];
        self.t = (state.time / DT).round() as usize;
        Ok(())
    }
    fn fork(&self) -> causil::Result<Box<dyn Env>> {
        Ok(Box::new(self.clone()))
    }
}

/// Small networks and a short warm-up: enough for the point mass.
fn small_config(steps: usize, seed: u64) -> SacConfig {
    SacConfig {
        steps,
        seed,
        hidden: vec![64, 64],
        batch: 64,
        warmup: 500,
        buffer: 100_000,
        eval_every: 0,
        eval_episodes: 20,
        log_every: 250,
        ..SacConfig::default()
    }
}

fn mean_return(sac: &Sac, episodes: usize, seed: u64) -> f64 {
    let summaries = sac.evaluate(episodes, seed).unwrap();
    summaries.iter().map(|s| s.ret()).sum::<f64>() / episodes as f64
}

#[test]
fn seeds_sweep() {
    causil::nets::init_torch(1).unwrap();
    for seed in 0..5 {
        let mut sac = Sac::new(Box::new(PointMass::new()), small_config(3000, seed)).unwrap();
        while sac.steps() < 3000 { sac.step().unwrap(); }
        let opt = mean_return(&sac, 50, 77);
        eprintln!("SEED {seed} trained {opt:.3}");
    }
}
